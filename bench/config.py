"""Configuration helpers: merging ``default_conf`` with user options, parsing
``key=value`` options from the command line, stable hashing of resolved configs."""

from __future__ import annotations

import ast
import hashlib
import json
import sys
from pathlib import Path
from typing import Any, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ConfigError(ValueError):
    """A configuration value or field is wrong; the message says where and what to do."""


def merge_conf(default: Mapping[str, Any], user: Mapping[str, Any] | None, owner: str) -> dict:
    """``default`` updated with ``user``; an unknown key is an error listing the valid keys.

    Values are coerced to the type of the default when that is unambiguous
    (``"500"`` -> 500 for an int default), so CLI strings and TOML values behave alike.
    """
    conf = dict(default)
    for key, value in (user or {}).items():
        if key not in default:
            raise ConfigError(
                f"{owner}: unknown option {key!r}. Valid options: "
                + ", ".join(f"{k} (default {default[k]!r})" for k in default)
            )
        conf[key] = _coerce(value, default[key], f"{owner} option {key!r}")
    return conf


def _coerce(value: Any, default: Any, where: str) -> Any:
    if default is None or value is None:
        return value
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on", "0", "false", "no", "off"):
            return value.lower() in ("1", "true", "yes", "on")
        raise ConfigError(f"{where}: expected true/false, got {value!r}")
    if isinstance(default, (int, float)) and not isinstance(value, bool):
        try:
            coerced = type(default)(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected {type(default).__name__}, got {value!r}") from None
        if isinstance(default, int) and isinstance(value, float) and coerced != value:
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return coerced
    if isinstance(default, (list, tuple)) and isinstance(value, (list, tuple)):
        return type(default)(value)
    if isinstance(default, str) and not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    return value


def parse_options(items: list[str] | None, flag: str) -> dict[str, Any]:
    """Parse ``["key=value", ...]``; values are Python/TOML-like literals when they parse."""
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"{flag} {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        key = key.strip()
        raw = raw.strip()
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            low = raw.lower()
            value = {"true": True, "false": False}.get(low, raw)
        out[key] = value
    return out


def stable_hash(obj: Any, length: int = 8) -> str:
    """Hex digest of a JSON-serialisable object, independent of dict order."""
    text = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha1(text.encode()).hexdigest()[:length]


def load_toml(path: str | Path) -> dict:
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data: dict[str, Any] = tomllib.load(fh)
            return data
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def dump_toml(data: Mapping[str, Any]) -> str:
    """Write a nested dict of scalars/lists/dicts as TOML (enough for resolved configs)."""
    lines: list[str] = []

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if v is None:
            return '"none"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        return json.dumps(str(v))

    def table(prefix: str, d: Mapping[str, Any]) -> None:
        plain = {k: v for k, v in d.items() if not isinstance(v, Mapping)}
        nested = {k: v for k, v in d.items() if isinstance(v, Mapping)}
        if prefix and (plain or not nested):
            lines.append(f"\n[{prefix}]")
        for k, v in plain.items():
            lines.append(f"{_key(k)} = {scalar(v)}")
        for k, v in nested.items():
            table(f"{prefix}.{_key(k)}" if prefix else _key(k), v)

    table("", data)
    return "\n".join(lines).lstrip("\n") + "\n"


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)
