"""Delaunay flow-consistency outlier removal (spec §9)."""

from __future__ import annotations

import numpy as np


def delaunay_triangles(points: np.ndarray) -> np.ndarray:
    """Delaunay triangulation of distinct integer 2-D points.

    Args:
        points: ``(M, 2)`` integer-valued ``(u, v)``.
    Returns:
        ``(T, 3)`` int vertex indices; empty when the points are collinear.
    """
    from .delaunay import triangulate

    return triangulate(points)


def flow_support(matches: np.ndarray, triangles: np.ndarray, tolerance: float) -> np.ndarray:
    """Per-match support: +1 for each triangle edge whose endpoint flows agree.

    Args:
        matches: ``(M, 6)`` ``[u_p, v_p, i_p, u_c, v_c, i_c]``.
        triangles: ``(T, 3)`` int indices into ``matches``.
        tolerance: an edge supports its endpoints when the L1 flow difference is below it.
    Returns:
        ``(M,)`` int64 support counts (interior edges count once per triangle).
    """
    flow = (matches[:, 3:5] - matches[:, 0:2]).astype(np.float64)
    a = triangles[:, [0, 1, 2]].ravel()
    b = triangles[:, [1, 2, 0]].ravel()
    ok = np.abs(flow[a] - flow[b]).sum(axis=1) < tolerance
    n = len(matches)
    return np.bincount(a[ok], minlength=n) + np.bincount(b[ok], minlength=n)


def remove_outliers(matches: np.ndarray, tolerance: float = 5, min_support: int = 4) -> np.ndarray:
    """Keep matches whose flow agrees with enough Delaunay neighbours (in order).

    Args:
        matches: ``(M, 6)`` int32 match list; triangulated on the cur positions.
    Returns:
        ``(M', 6)`` int32, the kept rows in their original order. Lists of 3 or fewer
        matches are returned unchanged, as in the reference.
    """
    if len(matches) <= 3:
        return matches
    tri = delaunay_triangles(matches[:, 3:5])
    support = flow_support(matches, tri, tolerance)
    return matches[support >= min_support]
