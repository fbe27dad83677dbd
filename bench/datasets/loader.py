"""Building a dataset from a spec: the spec's ``kind`` names a registered
:class:`~bench.datasets.base.Dataset` subclass, ``--set`` overrides replace fields."""

from __future__ import annotations

import os
from typing import Any

from bench.config import ConfigError, load_toml
from bench.datasets.base import Dataset
from bench.datasets.overrides import apply_overrides, parse_overrides
from bench.datasets.specs import SpecReader, resolve_spec
from bench.images import ResizePolicy


def load_dataset(name_or_path: str | os.PathLike, data_root: str | os.PathLike | None = None,
                 resize: ResizePolicy | None = None, overrides: dict[str, Any] | list[str] | None = None) -> Dataset:
    """Build the dataset a spec describes (``bench.dataset`` is this).

    ``overrides`` replace spec fields without copying the spec (the CLI's ``--set``):
    ``{"routes": ["0001", "0002"]}`` or ``["routes=0001,0002", "protocol.max_distance_m=10"]``.
    """
    from bench import registry

    path = resolve_spec(name_or_path)
    spec = load_toml(path)
    kind = SpecReader(spec, path).get("kind", str)
    try:
        cls = registry.get("dataset", kind)
    except registry.UnknownNameError as exc:
        raise ConfigError(f"{path}: field 'kind': {exc}") from None
    if not overrides:
        dataset: Dataset = cls(spec, path, data_root=data_root, resize=resize)
        return dataset
    parsed = parse_overrides(list(overrides)) if isinstance(overrides, (list, tuple)) else dict(overrides)
    ds: Dataset = cls(apply_overrides(spec, parsed, cls, path), path, data_root=data_root, resize=resize)
    ds.overrides = parsed
    return ds
