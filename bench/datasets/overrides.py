"""The ``--set`` overrides of spec fields: their parsing (the command line's one
``KEY=VALUE`` grammar) and their application to a spec, checked against the kind's fields."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bench.config import ConfigError
from bench.datasets.base import Dataset


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["routes=0001,0002", ...]`` -> ``{"routes": ["0001", "0002"], ...}``: ``--set`` in the
    command line's one grammar (:func:`bench.config.parse_key_values`)."""
    from bench.config import parse_key_values

    return parse_key_values(items, "--set", "routes=0001,0002")


def apply_overrides(spec: dict, overrides: dict[str, Any], cls: type[Dataset], path: Path) -> dict:
    """``spec`` with overrides applied (``{"routes": [...], "protocol.max_distance_m": 10}``).
    A dotted key sets a field of a table; a single value given for a field that holds a
    list (in the spec or the kind's defaults) becomes a one-element list."""
    import copy

    out = copy.deepcopy(spec)
    defaults = getattr(cls, "defaults", {})
    for key, value in overrides.items():
        parts = key.split(".")
        if parts[0] not in cls.allowed_fields:
            import difflib

            close = difflib.get_close_matches(parts[0], cls.allowed_fields, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"--set {key}: {path} (kind {cls.kind!r}) has no field '{parts[0]}'{hint}; fields: "
                              f"{', '.join(sorted(cls.allowed_fields))}")
        table, current = out, defaults
        for part in parts[:-1]:
            if not isinstance(table.get(part, {}), dict):
                raise ConfigError(f"--set {key}: field '{part}' of {path} is not a table")
            table = table.setdefault(part, {})
            current = current.get(part, {}) if isinstance(current, dict) else {}
        old = table.get(parts[-1], current.get(parts[-1]) if isinstance(current, dict) else None)
        if isinstance(old, list) and not isinstance(value, list):
            value = [value]
        table[parts[-1]] = value
    return out
