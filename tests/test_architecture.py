"""The import-linter contracts in pyproject.toml (checked by `make imports` in CI) only
constrain the modules they name: a new module of bench/ left out of the layers would
escape every rule. These tests keep the lists complete."""

from __future__ import annotations

import pkgutil
import re
import sys
from pathlib import Path

import pytest

import bench

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    tomllib = pytest.importorskip("tomli")

ROOT = Path(__file__).resolve().parents[1]


def _contracts() -> list[dict]:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["tool"]["importlinter"]["contracts"]


def _layers() -> list[list[str]]:
    (layers,) = [c for c in _contracts() if c["type"] == "layers"]
    return [[name for name in re.split(r"[\s:|]+", layer) if name] for layer in layers["layers"]]


def _top_level_modules() -> set[str]:
    return {m.name for m in pkgutil.iter_modules(bench.__path__)}


def test_every_bench_module_sits_in_one_layer():
    listed = [name for layer in _layers() for name in layer]
    assert len(listed) == len(set(listed)), "a module is in two layers"
    missing = _top_level_modules() - set(listed)
    assert not missing, f"bench modules in no layer of [tool.importlinter] (add them to pyproject.toml): {missing}"
    unknown = set(listed) - _top_level_modules()
    assert not unknown, f"layers name modules that do not exist: {unknown}"


def test_plugins_may_not_import_any_harness_module():
    harness = set(_layers()[0])
    (rule,) = [c for c in _contracts() if c["type"] == "forbidden" and c["source_modules"] == ["matchers", "transforms"]]
    forbidden = {m.removeprefix("bench.") for m in rule["forbidden_modules"]}
    assert harness - forbidden == set(), f"harness modules plugins could import: {harness - forbidden}"
