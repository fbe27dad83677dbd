"""Interest points (block NMS, spec §5) and their descriptors (spec §6)."""

from __future__ import annotations

import numba as nb
import numpy as np

from .params import MARGIN, sparse_nms_n  # noqa: F401  (re-exported)

# (du, dv) offsets of the 16 main-descriptor samples; each gives a du then a dv byte.
DESC_OFFSETS = np.array(
    [(-3, -1), (-3, 1), (-1, -1), (-1, 1), (3, -1), (3, 1), (1, -1), (1, 1),
     (-1, -5), (-1, 5), (1, -5), (1, 5), (-5, -3), (-5, 3), (5, -3), (5, 3)],
    np.int64,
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
            # Block extrema, u-major scan; the first occurrence wins ties.
            cand = np.empty((4, 3), np.int32)  # (u, v, value) for the 4 classes
            for c in range(4):
                f = f1 if c < 2 else f2
                cand[c, 0] = i
                cand[c, 1] = j
                cand[c, 2] = f[j, i]
            for u in range(i, i + n + 1):
                for v in range(j, j + n + 1):
                    a = f1[v, u]
                    b = f2[v, u]
                    if a < cand[0, 2]:
                        cand[0, 0] = u; cand[0, 1] = v; cand[0, 2] = a
                    if a > cand[1, 2]:
                        cand[1, 0] = u; cand[1, 1] = v; cand[1, 2] = a
                    if b < cand[2, 2]:
                        cand[2, 0] = u; cand[2, 1] = v; cand[2, 2] = b
                    if b > cand[3, 2]:
                        cand[3, 0] = u; cand[3, 1] = v; cand[3, 2] = b
            for c in range(4):
                f = f1 if c < 2 else f2
                is_max = c % 2 == 1
                val = cand[c, 2]
                if is_max:
                    if val < tau:
                        continue
                elif val > -tau:
                    continue
                if _is_extremum(f, cand[c, 0], cand[c, 1], val, i, j, n, umax, vmax, is_max):
                    out[count, 0] = cand[c, 0]
                    out[count, 1] = cand[c, 1]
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


def descriptors(du: np.ndarray, dv: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """32-byte descriptors sampled from the detection-grid Sobel images.

    Args:
        du, dv: ``(H', W')`` uint8 Sobel images.
        pts: ``(K, >=2)`` int ``[cu, cv, ...]`` detection-grid positions.
    Returns:
        ``(K, 32)`` uint8, interleaved ``du, dv`` per offset of :data:`DESC_OFFSETS`.
    """
    uu = pts[:, 0:1].astype(np.int64) + DESC_OFFSETS[None, :, 0]
    vv = pts[:, 1:2].astype(np.int64) + DESC_OFFSETS[None, :, 1]
    out = np.empty((len(pts), 16, 2), np.uint8)
    out[:, :, 0] = du[vv, uu]
    out[:, :, 1] = dv[vv, uu]
    return out.reshape(len(pts), 32)
