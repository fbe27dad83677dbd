"""Configuration helpers: merging ``default_conf`` with user options, the command
line's ``KEY=VALUE`` grammar, TOML reading and writing, stable hashing of resolved configs."""

from __future__ import annotations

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

    Booleans are not numbers: ``true`` for a numeric option and a number for a boolean
    one are errors (Python's ``True == 1`` would otherwise run ``ratio=true`` as 1.0), and
    a numeric option is a finite number (``nan`` and ``inf`` are refused), ranged or not.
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
        if value is None:  # an option whose default None means "unset"
            continue
        if _is_bool(value) or not isinstance(value, (int, float)):
            raise ConfigError(f"{owner} option {key!r}: {_shown(value)} is not a number; expected a number "
                              f"{allowed.describe()}")
        if not allowed.contains(value):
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


def _is_bool(value: Any) -> bool:
    """``value`` is a boolean, Python's or numpy's (both also pass as the numbers 0 and 1)."""
    import numpy as np

    return isinstance(value, (bool, np.bool_))


def _shown(value: Any) -> str:
    """``value`` as the user wrote it: ``true`` / ``false`` for a boolean (TOML's and the
    command line's spelling), else its repr."""
    return str(bool(value)).lower() if _is_bool(value) else repr(value)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _coerce(value: Any, default: Any, where: str) -> Any:
    if default is None or value is None:
        return value
    if isinstance(default, bool):
        if _is_bool(value):
            return bool(value)
        if isinstance(value, str) and value.lower() in ("true", "yes", "on", "false", "no", "off"):
            return value.lower() in ("true", "yes", "on")
        number = isinstance(value, (int, float)) or (isinstance(value, str) and _is_number(value))
        raise ConfigError(f"{where}: expected true or false, got {value!r}"
                          + ("; a number is not a boolean" if number else ""))
    if isinstance(default, (int, float)):
        kind = type(default).__name__
        if _is_bool(value):
            raise ConfigError(f"{where}: expected {kind}, got {_shown(value)}; true/false is not a number "
                              f"(the default is {default!r})")
        try:
            coerced = type(default)(value)
        except (TypeError, ValueError, OverflowError):
            raise ConfigError(f"{where}: expected {kind}, got {value!r}") from None
        if isinstance(default, int) and isinstance(value, float) and coerced != value:
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        if not math.isfinite(coerced):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return coerced
    if isinstance(default, (list, tuple)) and isinstance(value, (list, tuple)):
        # Items take the type of the default's items (``1,0,0`` from the command line is text).
        item = default[0] if default else None
        return type(default)(_coerce(v, item, f"{where} item {i}") for i, v in enumerate(value))
    if isinstance(default, str) and not isinstance(value, str):
        raise ConfigError(f"{where}: expected a string, got {_shown(value)}")
    return value


def parse_value(raw: str) -> Any:
    """A command-line value: a TOML value when it is one (``0.5``, ``true``, ``"text"``,
    ``[1, 2]``, ``[["clone", "night"]]``), else a comma-separated list of strings
    (``0001,0002``), else the text itself. Dates stay text (``2014-12-10-18-10-50`` is a
    folder name). A string reaching an option is coerced to the option's type by
    :func:`merge_conf` (``500`` for an int option, each item of ``1,0,0`` for a list)."""
    import datetime

    raw = raw.strip()
    try:
        value = loads_toml(f"v = {raw}")["v"]
        if not isinstance(value, (datetime.date, datetime.time)):
            return value
    except TOMLDecodeError:
        pass
    if "," in raw:
        return [x.strip() for x in raw.split(",") if x.strip()]
    return raw


def parse_key_values(items: Sequence[str] | None, flag: str, example: str) -> dict[str, Any]:
    """The one ``KEY=VALUE`` grammar of the command line (``--matcher-opt``, ``--set``,
    ``--surrogate-grid``, ...): ``["key=value", ...]`` -> ``{key: parse_value(value)}``, a
    later key replacing an earlier one. A token without ``=`` or with an empty key is a
    :class:`ConfigError` naming ``flag`` and the token, with ``example`` (``KEY=VALUE``
    as the flag takes it)."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{flag} {item!r}: expected KEY=VALUE, e.g. {flag} {example}")
        out[key.strip()] = parse_value(raw)
    return out


def parse_options(items: Sequence[str] | None, flag: str) -> dict[str, Any]:
    """Plugin options (``--matcher-opt``, ``--transform-opt``, ...) in the grammar of
    :func:`parse_key_values`."""
    return parse_key_values(items, flag, "max_features=500")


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
    """``data`` as TOML text, written by tomli-w (the one TOML writer; files go through
    :func:`bench.store.write_toml`). Mappings become tables and lists of mappings arrays
    of tables. TOML has no null: a None value is left out, so it reads back as a missing
    key (readers take a missing key as unset). numpy scalars and arrays, tuples and
    paths are written as the numbers, arrays and strings they hold."""
    import tomli_w

    return tomli_w.dumps(_toml_ready(data, ""))


def _toml_ready(value: Any, where: str) -> Any:
    import numpy as np

    if isinstance(value, Mapping):
        return {str(k): _toml_ready(v, f"{where}.{k}" if where else str(k)) for k, v in value.items()
                if v is not None}
    if isinstance(value, (list, tuple, np.ndarray)):
        items = value.tolist() if isinstance(value, np.ndarray) else value
        if any(v is None for v in items):
            raise ValueError(f"{where}: a TOML array cannot hold None ({list(items)!r})")
        return [_toml_ready(v, where) for v in items]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value
