"""matchbench: which RGB-to-gray transform and which front end keep a robot localized
from day to night, and by how much.

Python API (the CLI is a thin layer over it)::

    import bench
    df = bench.run(matcher="orb", transform="gray", dataset="robotcar-pairs")
    orb = bench.matcher("orb", max_features=1000)
    gray = bench.transform("gray")
    ds = bench.dataset("hpatches-pairs")          # or a path to a spec .toml
    bench.list_plugins("matcher", "s*")           # ['sift', 'surf']

Importing ``bench`` is cheap: torch, OpenCV and plugins load on first use.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.2.0"  # the one place the version is written (pyproject.toml reads it); see CHANGELOG.md


def run(matcher: str = "orb", transform: str = "gray", dataset=None, **kwargs: Any):
    """Evaluate a transform x matcher on a dataset; returns the per-pair DataFrame.

    See :func:`bench.evaluate.run` for the keyword arguments.
    """
    from bench.evaluate import run as _run

    return _run(matcher, transform, dataset, **kwargs)


def matcher(name: str, seed: int = 0, **conf: Any):
    """A ready matcher from the registry, ``conf`` merged over its ``default_conf``."""
    from bench.evaluate import make_matcher

    return make_matcher(name, seed, conf)


def transform(name: str, checkpoint: str | None = None, **conf: Any):
    """A ready transform from the registry (trainable ones loaded from ``checkpoint``)."""
    from bench.evaluate import make_transform

    return make_transform(name, conf, checkpoint)


def dataset(name_or_spec: str, data_root: str | None = None, resize: str | None = None, height: int | None = None):
    """A dataset from a named spec in ``datasets_spec/`` or a path to a ``.toml`` spec."""
    from bench.datasets import load_dataset
    from bench.images import ResizePolicy

    return load_dataset(name_or_spec, data_root, ResizePolicy.parse(resize, height))


def list_plugins(kind: str, pattern: str = "*") -> list[str]:
    """Registered names of ``kind`` ("matcher", "transform", "dataset") matching ``pattern``."""
    from bench.registry import names

    return names(kind, pattern)
