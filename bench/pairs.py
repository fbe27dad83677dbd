"""Pair listing by split: thin functions over the :class:`~bench.datasets.Dataset` contract.

The public way to list pairs is the dataset's own method, ``ds.pairs(split)`` (evaluation
pairs) and ``ds.training_pairs(split)`` (what a learned transform trains on); every kind
declares its splits in ``ds.split_names()`` and an unknown split is a ConfigError listing
them. These functions are kept for callers that take a dataset and a split name.
"""

from __future__ import annotations

from bench.datasets import Dataset, Pair


def test_pairs(ds: Dataset, split: str = "test", condition_pairs=None, query_offset: int | None = None) -> list[Pair]:
    """Evaluation pairs of ``split`` (``condition_pairs``: list of ``(map, query)``); see :meth:`Dataset.pairs`."""
    return ds.pairs(split, condition_pairs, query_offset)


# Not a pytest test, despite the name the public API has long used.
test_pairs.__test__ = False


def training_pairs(ds: Dataset, split: str = "train", window: int | None = None, condition_pairs=None) -> list[Pair]:
    """Training pairs of ``split``; see :meth:`Dataset.training_pairs` (routes: every query frame
    with each map frame within ``+/- window``)."""
    return ds.training_pairs(split, window, condition_pairs)
