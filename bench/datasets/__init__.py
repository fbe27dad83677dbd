"""Datasets built from declarative TOML specs (schema: ``datasets_spec/README.md``).

Two built-in kinds: :class:`RoutesDataset` (traversals of one place under several
conditions, frame-indexed, with poses) and :class:`PairsDataset` (explicit pairs with
optional ground truth). Adapters for published layouts subclass these and are
registered as further kinds in the ``bench.datasets`` entry-point group.

This package's public API is what it exports here (``from bench.datasets import
load_dataset, Pair, ...``); each concern has one module:

- :mod:`~bench.datasets.cache`: the cache folder and the content digests of files;
- :mod:`~bench.datasets.specs`: finding specs by name, ``${VAR}`` expansion, typed field access;
- :mod:`~bench.datasets.base`: the :class:`Pair` record, the distractor rule, the
  ``pairs.csv`` text columns and the :class:`Dataset` contract;
- :mod:`~bench.datasets.overrides`: the ``--set`` overrides of spec fields;
- :mod:`~bench.datasets.loader`: :func:`load_dataset`, a spec to its registered kind;
- :mod:`~bench.datasets.routes`, :mod:`~bench.datasets.pairs`: the two built-in kinds.
"""

from bench.datasets.base import DISTRACTOR, PAIR_TEXT_COLUMNS, Dataset, Pair, condition_kind, is_distractor
from bench.datasets.cache import DIGEST_CACHE, cache_dir, file_digests
from bench.datasets.loader import load_dataset
from bench.datasets.overrides import apply_overrides, parse_overrides
from bench.datasets.pairs import PairsDataset
from bench.datasets.routes import GEOMETRY_NOTE, RoutesDataset, TraversalGeometry, read_poses
from bench.datasets.specs import SPEC_DIR, SpecReader, expand_env, resolve_spec, spec_paths

__all__ = [
    "DIGEST_CACHE",
    "DISTRACTOR",
    "GEOMETRY_NOTE",
    "PAIR_TEXT_COLUMNS",
    "SPEC_DIR",
    "Dataset",
    "Pair",
    "PairsDataset",
    "RoutesDataset",
    "SpecReader",
    "TraversalGeometry",
    "apply_overrides",
    "cache_dir",
    "condition_kind",
    "expand_env",
    "file_digests",
    "is_distractor",
    "load_dataset",
    "parse_overrides",
    "read_poses",
    "resolve_spec",
    "spec_paths",
]
