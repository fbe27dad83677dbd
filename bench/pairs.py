"""Pair sampling: a dataset + split + protocol -> the list of :class:`~bench.datasets.Pair`.

Test pairs follow the dataset's protocol (map condition vs query condition, frame index
plus ``query_offset`` or nearest position). Training pairs associate each query frame
with the map frames within ``+/- train_window`` frames, as the paper's ``max_interval``
does for VKITTI, so a proxy learns viewpoint change as well as appearance change.
"""

from __future__ import annotations

import itertools

import numpy as np

from bench.config import ConfigError
from bench.datasets import Dataset, Pair, PairsDataset, RoutesDataset


def _condition_pairs(ds: RoutesDataset, condition_pairs) -> list[tuple[str, str]]:
    if condition_pairs is None:
        return ds.condition_pairs()
    out = []
    for mc, qc in condition_pairs:
        for c in (mc, qc):
            if c not in ds.condition_names:
                raise ConfigError(f"{ds.spec_path}: unknown condition {c!r}; conditions are {ds.condition_names}")
        out.append((mc, qc))
    return out


def _traversals(ds: RoutesDataset, split: str, cps: list[tuple[str, str]]):
    """Yield ``(route, map condition, query condition, map_xyz, query_xyz)`` of ``split``."""
    routes = ds.routes(split)
    ds.ensure_metadata(routes, sorted({c for cp in cps for c in cp}))
    for route in routes:
        for mc, qc in cps:
            yield route, mc, qc, ds.positions(route, mc), ds.positions(route, qc)


def _nearest(map_xyz: np.ndarray, query_xyz: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(map_xyz).query(query_xyz)[1]


def test_pairs(ds: Dataset, split: str = "test", condition_pairs=None, query_offset: int | None = None) -> list[Pair]:
    """Evaluation pairs of ``split`` (``condition_pairs``: list of ``(map, query)``)."""
    if isinstance(ds, PairsDataset):
        return ds.pairs(split)
    if not isinstance(ds, RoutesDataset):
        return ds.pairs(split)  # adapter kinds provide their own
    offset = ds.protocol["query_offset"] if query_offset is None else int(query_offset)
    step = max(1, int(ds.protocol["frame_step"]))
    out: list[Pair] = []
    for route, mc, qc, map_xyz, query_xyz in _traversals(ds, split, _condition_pairs(ds, condition_pairs)):
        # An adapter whose data names its own correspondences (spatial links, a
        # distance gate) supplies them: (q_idx, m_idx) int arrays of equal length.
        if hasattr(ds, "correspondences"):
            q_idx, m_idx = (np.asarray(a, int) for a in ds.correspondences(route, mc, qc, offset, step))
        elif ds.protocol["correspondence"] == "nearest":
            q_idx = np.arange(0, len(query_xyz), step)
            m_idx = _nearest(map_xyz, query_xyz[q_idx])
        else:
            q_idx = np.arange(max(0, offset), min(len(query_xyz), len(map_xyz) + offset), step)
            m_idx = q_idx - offset
            keep = (m_idx >= 0) & (m_idx < len(map_xyz))
            q_idx, m_idx = q_idx[keep], m_idx[keep]
        for q, m in zip(q_idx.tolist(), m_idx.tolist()):
            out.append(Pair(
                f"{route}/{mc}-{qc}/{q:06d}", route, f"{mc}-{qc}",
                str(ds.image_path(route, mc, m)), str(ds.image_path(route, qc, q)),
                q, m, tuple(float(x) for x in query_xyz[q]), map_condition=mc, query_condition=qc,
            ))
    return out


def training_pairs(ds: Dataset, split: str = "train", window: int | None = None, condition_pairs=None) -> list[Pair]:
    """Training pairs: every query frame with each map frame within ``+/- window``.

    ``condition_pairs`` defaults to every unordered pair of conditions, same-condition
    included, so the proxy sees the whole range of counts.
    """
    if not isinstance(ds, RoutesDataset):
        return test_pairs(ds, split)
    w = ds.protocol["train_window"] if window is None else int(window)
    if condition_pairs is None:
        condition_pairs = list(itertools.combinations_with_replacement(ds.condition_names, 2))
    out: list[Pair] = []
    for route, mc, qc, map_xyz, query_xyz in _traversals(ds, split, _condition_pairs(ds, condition_pairs)):
        for q in range(len(query_xyz)):
            for m in range(max(0, q - w), min(len(map_xyz), q + w + 1)):
                out.append(Pair(
                    f"{route}/{mc}-{qc}/{q:06d}/{m:06d}", route, f"{mc}-{qc}",
                    str(ds.image_path(route, mc, m)), str(ds.image_path(route, qc, q)),
                    q, m, tuple(float(x) for x in query_xyz[q]), map_condition=mc, query_condition=qc,
                ))
    return out
