"""Configuration helpers: merging ``default_conf`` with user options, parsing
``key=value`` options from the command line, stable hashing of resolved configs."""

from __future__ import annotations

import ast
import hashlib
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# The one place TOML is imported: tomllib from Python 3.11, the tomli backport on 3.10.
if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

TOMLDecodeError = tomllib.TOMLDecodeError


class ConfigError(ValueError):
    """A configuration value or field is wrong; the message says where and what to do."""


@dataclass(frozen=True)
class Range:
    """Allowed values of a numeric option: ``low <= v <= high`` (``<`` where open); None
    means unbounded. ``note`` says what a special value means (``"0 disables it"``)."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    note: str = ""

    def describe(self) -> str:
        lo = "" if self.low is None else f"{'>' if self.low_open else '>='} {self.low:g}"
        hi = "" if self.high is None else f"{'<' if self.high_open else '<='} {self.high:g}"
        text = " and ".join(x for x in (lo, hi) if x) or "any number"
        return text + (f" ({self.note})" if self.note else "")

    def contains(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return not (self.high is not None and (value > self.high or self.high_open and value == self.high))


def merge_conf(default: Mapping[str, Any], user: Mapping[str, Any] | None, owner: str,
               ranges: Mapping[str, Range] | None = None, choices: Mapping[str, Sequence[Any]] | None = None) -> dict:
    """``default`` updated with ``user``; an unknown key is an error listing the valid keys.

    Values are coerced to the type of the default when that is unambiguous
    (``"500"`` -> 500 for an int default), so CLI strings and TOML values behave alike.
    A key with a :class:`Range` in ``ranges`` must fall inside it (a plugin's
    ``conf_ranges``), so ``max_features=-10`` is an error naming the option and its range
    rather than a traceback from inside OpenCV. A key with a list in ``choices`` (a
    plugin's ``conf_choices``) must be one of them, so ``ransac_method=FOO`` fails once,
    here, instead of in every pair.
    """
    conf = dict(default)
    for key, value in (user or {}).items():
        if key not in default:
            if not default:
                raise ConfigError(f"{owner}: unknown option {key!r}; it takes no options")
            raise ConfigError(
                f"{owner}: unknown option {key!r}. Valid options: "
                + ", ".join(f"{k} (default {default[k]!r})" for k in default)
            )
        conf[key] = _coerce(value, default[key], f"{owner} option {key!r}")
    for key, allowed in (ranges or {}).items():
        value = conf.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and not allowed.contains(value):
            raise ConfigError(f"{owner} option {key!r}: {value!r} is out of range; expected {allowed.describe()}")
    for key, valid in (choices or {}).items():
        if key in conf and conf[key] not in valid:
            raise ConfigError(f"{owner} option {key!r}: {conf[key]!r} is not one of {', '.join(map(str, valid))}")
    return conf


#: Seeds reach OpenCV's RNG (a 32-bit int), numpy and torch: one range fits them all.
MAX_SEED = 2**31 - 1


def check_seed(seed: Any, where: str = "--seed") -> int:
    """``seed`` as an int if every library seeded from it accepts it, else a
    :class:`ConfigError` before any pair runs (a seed out of range would fail every pair)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"{where} {seed!r}: expected an integer from 0 to {MAX_SEED} (2**31 - 1)")
    return seed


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


def loads_toml(text: str) -> dict[str, Any]:
    """Parse TOML text (raises :data:`TOMLDecodeError`)."""
    data: dict[str, Any] = tomllib.loads(text)
    return data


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
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}); a TOML file must be UTF-8") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder; expected a TOML file") from None


def dump_toml(data: Mapping[str, Any]) -> str:
    """Write a nested dict of scalars/lists/dicts as TOML (enough for resolved configs).

    TOML has no null: a key whose value is None is left out, so a reader's
    ``.get(key)`` gives None back (inside an array, where it cannot be left out, None
    is written as ``"none"``)."""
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
        return _toml_string(str(v))

    def table(prefix: str, d: Mapping[str, Any]) -> None:
        plain = {k: v for k, v in d.items() if not isinstance(v, Mapping) and v is not None}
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
    return k if k.isascii() and k.replace("_", "").replace("-", "").isalnum() else _toml_string(k)


def _toml_string(s: str) -> str:
    """A TOML basic string. JSON's escapes are TOML's, except that JSON writes a
    character beyond U+FFFF as a surrogate pair, which TOML rejects: keep those
    characters as they are (UTF-8) and escape only the controls TOML forbids raw."""
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")
