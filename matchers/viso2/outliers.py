"""Delaunay flow-consistency outlier removal (spec §9)."""

from __future__ import annotations

import numba as nb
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


@nb.njit(cache=True)
def _edge_support(matches, triangles, tolerance):
    support = np.zeros(matches.shape[0], np.int64)
    for t in range(triangles.shape[0]):
        for e in range(3):
            a = triangles[t, e]
            b = triangles[t, (e + 1) % 3]
            du = (matches[a, 3] - matches[a, 0]) - (matches[b, 3] - matches[b, 0])
            dv = (matches[a, 4] - matches[a, 1]) - (matches[b, 4] - matches[b, 1])
            if abs(du) + abs(dv) < tolerance:
                support[a] += 1
                support[b] += 1
    return support


def flow_support(matches: np.ndarray, triangles: np.ndarray, tolerance: float) -> np.ndarray:
    """Per-match support: +1 for each triangle edge whose endpoint flows agree.

    Args:
        matches: ``(M, 6)`` ``[u_p, v_p, i_p, u_c, v_c, i_c]``.
        triangles: ``(T, 3)`` int indices into ``matches``.
        tolerance: an edge supports its endpoints when the L1 flow difference is below it.
    Returns:
        ``(M,)`` int64 support counts (interior edges count once per triangle).
    """
    m = np.ascontiguousarray(matches, np.int64).reshape(-1, 6)
    return _edge_support(m, np.ascontiguousarray(triangles, np.int64).reshape(-1, 3), float(tolerance))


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
