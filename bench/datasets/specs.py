"""Finding and reading dataset specs: named specs (``datasets_spec/`` and
``$BENCH_SPEC_PATH``), ``${VAR}`` expansion in roots, and typed field access whose
errors name the file and the field."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from bench.config import ConfigError
from bench.datasets.cache import cache_dir

SPEC_DIR = Path(__file__).resolve().parents[2] / "datasets_spec"


def spec_paths() -> dict[str, Path]:
    """Named specs: ``datasets_spec/*.toml`` plus folders listed in ``$BENCH_SPEC_PATH``."""
    dirs = [SPEC_DIR] + [Path(p) for p in os.environ.get("BENCH_SPEC_PATH", "").split(os.pathsep) if p]
    found: dict[str, Path] = {}
    for d in dirs:
        for path in sorted(d.glob("*.toml")):
            found.setdefault(path.stem, path)
    return found


def resolve_spec(name_or_path: str | os.PathLike) -> Path:
    text = str(name_or_path)
    if text.endswith(".toml") or os.sep in text:
        path = Path(text)
        if not path.is_file():
            raise ConfigError(f"dataset spec {path} not found")
        return path
    known = spec_paths()
    if text not in known:
        import difflib

        close = difflib.get_close_matches(text, known, n=3, cutoff=0.4)
        hint = f" Did you mean: {', '.join(close)}?" if close else ""
        raise ConfigError(
            f"unknown dataset {text!r}.{hint} Known: {', '.join(sorted(known))}; or pass a path to a .toml spec"
        )
    return known[text]


_ENV = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


def expand_env(text: str) -> str:
    def sub(m: re.Match) -> str:
        name, default = m.group(1), m.group(2)
        if name == "BENCH_CACHE":
            return str(cache_dir())
        value = os.environ.get(name)
        if value is None:
            if default is None:
                raise ConfigError(f"environment variable {name} is not set (used in a dataset root)")
            return str(default)
        return value

    return _ENV.sub(sub, text)


class SpecReader:
    """Typed access to a spec's fields; every error names the file and the field."""

    def __init__(self, data: dict, path: Path) -> None:
        self.data = data
        self.path = path

    def get(self, dotted: str, typ: type | tuple[type, ...], default: Any = ..., table: dict | None = None) -> Any:
        cur: Any = self.data if table is None else table
        parts = dotted.split(".")
        for i, part in enumerate(parts):
            if not isinstance(cur, dict) or part not in cur:
                if default is not ...:
                    return default
                raise ConfigError(f"{self.path}: missing field '{dotted}' (expected {_type_name(typ)})")
            cur = cur[part]
        if not isinstance(cur, typ) or (isinstance(cur, bool) and bool not in _as_tuple(typ)):
            raise ConfigError(
                f"{self.path}: field '{dotted}' must be {_type_name(typ)}, got {type(cur).__name__} {cur!r}"
            )
        return cur

    def check_known(self, allowed: set[str], table: dict | None = None, prefix: str = "") -> None:
        for key in (self.data if table is None else table):
            if key not in allowed:
                import difflib

                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f" (did you mean '{prefix}{close[0]}'?)" if close else ""
                raise ConfigError(
                    f"{self.path}: unknown field '{prefix}{key}'{hint}; allowed: {', '.join(sorted(allowed))}"
                )


def _as_tuple(t: type | tuple[type, ...]) -> tuple[type, ...]:
    return t if isinstance(t, tuple) else (t,)


def _type_name(t: type | tuple[type, ...]) -> str:
    names = {str: "a string", int: "an integer", float: "a number", list: "a list", dict: "a table", bool: "true/false"}
    return " or ".join(names.get(x, x.__name__) for x in _as_tuple(t))
