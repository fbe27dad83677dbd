"""Interest points (block NMS, spec §5) and their descriptors (spec §6)."""

from __future__ import annotations

import numba as nb
import numpy as np

from .params import MARGIN, sparse_nms_n  # noqa: F401  (re-exported)

# (du, dv) offsets of the 16 main-descriptor samples; each gives a du then a dv byte.
DESC_OFFSETS = np.array(
    [(-3, -1), (-3, 1), (-1, -1), (-1, 1), (3, -1), (3, 1), (1, -1), (1, 1),
     (-1, -5), (-1, 5), (1, -5), (1, 5), (-5, -3), (-5, 3), (5, -3), (5, 3)],
    np.int32,
)


@nb.njit(cache=True)
def _is_extremum(f, cu, cv, val, i, j, n, umax, vmax, is_max):
    # Only pixels of the neighbourhood outside the block [i, i+n] x [j, j+n] are checked.
    for u2 in range(cu - n, min(cu + n, umax) + 1):
        for v2 in range(cv - n, min(cv + n, vmax) + 1):
            if i <= u2 <= i + n and j <= v2 <= j + n:
                continue
            x = f[v2, u2]
            if is_max:
                if x > val:
                    return False
            elif x < val:
                return False
    return True


@nb.njit(cache=True)
def _nms(f1, f2, n, tau, margin):
    rows, width = f1.shape
    umax = width - 1 - margin
    vmax = rows - 1 - margin
    nbu = max(0, (width - 2 * (n + margin) - 1) // (n + 1) + 1)
    nbv = max(0, (rows - 2 * (n + margin) - 1) // (n + 1) + 1)
    out = np.empty((4 * nbu * nbv, 3), np.int32)
    count = 0
    i = n + margin
    while i < width - n - margin:
        j = n + margin
        while j < rows - n - margin:
            # Block extrema, u-major scan; the first occurrence wins ties. Classes:
            # 0 F1 min, 1 F1 max, 2 F2 min, 3 F2 max; (u, v, value) each, in scalars.
            u0 = u1 = u2 = u3 = i
            v0 = v1 = v2 = v3 = j
            a0 = a1 = f1[j, i]
            b2 = b3 = f2[j, i]
            for u in range(i, i + n + 1):
                for v in range(j, j + n + 1):
                    a = f1[v, u]
                    b = f2[v, u]
                    if a < a0:
                        u0 = u; v0 = v; a0 = a
                    if a > a1:
                        u1 = u; v1 = v; a1 = a
                    if b < b2:
                        u2 = u; v2 = v; b2 = b
                    if b > b3:
                        u3 = u; v3 = v; b3 = b
            for c in range(4):
                if c == 0:
                    f = f1; cu = u0; cv = v0; val = a0
                elif c == 1:
                    f = f1; cu = u1; cv = v1; val = a1
                elif c == 2:
                    f = f2; cu = u2; cv = v2; val = b2
                else:
                    f = f2; cu = u3; cv = v3; val = b3
                is_max = c % 2 == 1
                if is_max:
                    if val < tau:
                        continue
                elif val > -tau:
                    continue
                if _is_extremum(f, cu, cv, val, i, j, n, umax, vmax, is_max):
                    out[count, 0] = cu
                    out[count, 1] = cv
                    out[count, 2] = c
                    count += 1
            j += n + 1
        i += n + 1
    return out[:count]


def nms(f1: np.ndarray, f2: np.ndarray, n: int, tau: int, margin: int = MARGIN) -> np.ndarray:
    """Block non-maximum suppression over F1 and F2 together.

    Args:
        f1, f2: ``(H', W')`` int16 filter responses.
        n: block parameter (blocks are ``(n+1) x (n+1)``).
        tau: response threshold.
    Returns:
        ``(K, 3)`` int32 rows ``[cu, cv, class]`` in the detection grid, in block
        order (column-major over blocks), classes 0..3 within a block.
    """
    return _nms(np.ascontiguousarray(f1), np.ascontiguousarray(f2), int(n), int(tau), int(margin))


@nb.njit(cache=True)
def _descriptors(du, dv, pts, offsets):
    out = np.empty((pts.shape[0], 2 * offsets.shape[0]), np.uint8)
    for k in range(pts.shape[0]):
        u = pts[k, 0]
        v = pts[k, 1]
        for o in range(offsets.shape[0]):
            out[k, 2 * o] = du[v + offsets[o, 1], u + offsets[o, 0]]
            out[k, 2 * o + 1] = dv[v + offsets[o, 1], u + offsets[o, 0]]
    return out


def descriptors(du: np.ndarray, dv: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """32-byte descriptors sampled from the detection-grid Sobel images.

    Args:
        du, dv: ``(H', W')`` uint8 Sobel images.
        pts: ``(K, >=2)`` int ``[cu, cv, ...]`` detection-grid positions.
    Returns:
        ``(K, 32)`` uint8, interleaved ``du, dv`` per offset of :data:`DESC_OFFSETS`.
    """
    return _descriptors(du, dv, np.ascontiguousarray(pts, np.int32), DESC_OFFSETS)
