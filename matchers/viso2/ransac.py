"""Normalised 8-point fundamental-matrix RANSAC with the Sampson error (spec §11-§12)."""

from __future__ import annotations

import functools
import math

import numba as nb
import numpy as np

SAMPLE = 8


@functools.lru_cache(maxsize=8)
def glibc_rand(count: int, seed: int = 0) -> np.ndarray:
    """The first ``count`` outputs of glibc's ``rand()`` after ``srand(seed)`` (TYPE_3).

    Returns:
        ``(count,)`` int64, read-only (cached).
    """
    seed = seed or 1  # glibc treats seed 0 as 1
    r = [0] * (344 + count)
    r[0] = seed
    for i in range(1, 31):
        r[i] = (16807 * r[i - 1]) % 2147483647
    for i in range(31, 34):
        r[i] = r[i - 31]
    for i in range(34, 344 + count):
        r[i] = (r[i - 3] + r[i - 31]) & 0xFFFFFFFF
    out = np.array(r[344:], np.int64) >> 1
    out.flags.writeable = False
    return out


def pool_positions(n: int, iters: int, rng: str | np.random.Generator = "reference") -> np.ndarray:
    """Positions drawn from a shrinking pool (draw k picks among ``n - k`` remaining).

    Args:
        n: number of matches.
        iters: RANSAC iterations.
        rng: ``"reference"`` for glibc ``rand() mod len(pool)`` restarted from
            ``srand(0)``, or a numpy Generator.
    Returns:
        ``(iters, 8)`` int64 pool positions.
    """
    sizes = n - np.arange(SAMPLE, dtype=np.int64)
    if isinstance(rng, str):
        if rng != "reference":
            raise ValueError(f"unknown rng {rng!r}")
        raw = glibc_rand(SAMPLE * iters).reshape(iters, SAMPLE)
        return raw % sizes
    return rng.integers(0, sizes, size=(iters, SAMPLE))


@nb.njit(cache=True, inline="always")
def _sampson(f, up, vp, uc, vc):
    # Sampson distance (squared, in px^2) of the match (up, vp) -> (uc, vc) under f (3, 3).
    a0 = f[0, 0] * up + f[0, 1] * vp + f[0, 2]
    a1 = f[1, 0] * up + f[1, 1] * vp + f[1, 2]
    a2 = f[2, 0] * up + f[2, 1] * vp + f[2, 2]
    b0 = f[0, 0] * uc + f[1, 0] * vc + f[2, 0]
    b1 = f[0, 1] * uc + f[1, 1] * vc + f[2, 1]
    e = uc * a0 + vc * a1 + a2
    return e * e / (a0 * a0 + a1 * a1 + b0 * b0 + b1 * b1)


@nb.njit(cache=True)
def pool_to_indices(positions, n):
    """Map pool positions to match indices: take ``pool[j]`` and delete it, order kept.

    Args:
        positions: ``(iters, 8)`` int64 pool positions.
    Returns:
        ``(iters, 8)`` int64 indices into the match list.
    """
    iters, k = positions.shape
    out = np.empty((iters, k), np.int64)
    for it in range(iters):
        for s in range(k):
            # The j-th unused index: j plus the earlier picks at or below it.
            idx = positions[it, s]
            taken = np.sort(out[it, :s])
            for t in taken:
                if t <= idx:
                    idx += 1
            out[it, s] = idx
    return out


def normalize(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Hartley normalisation with the reference's float32/float64 mix (spec §11.2).

    Args:
        pts: ``(N, 2)`` float32.
    Returns:
        ``(normalised (N, 2) float32, T (3, 3) float64)`` with ``x_n = T x``, or None
        when the mean distance to the centroid is degenerate.
    """
    p = np.asarray(pts, np.float32)
    centroid = p.astype(np.float64).mean(axis=0)
    centred = (p.astype(np.float64) - centroid).astype(np.float32)
    norms = np.sqrt((centred * centred).sum(axis=1, dtype=np.float32), dtype=np.float32)
    total = float(norms.astype(np.float64).sum())
    if total < 1e-10:
        return None
    scale = math.sqrt(2.0) * len(p) / total
    out = (centred.astype(np.float64) * scale).astype(np.float32)
    t = np.array([[scale, 0, -scale * centroid[0]], [0, scale, -scale * centroid[1]], [0, 0, 1]])
    return out, t


def design_matrices(xp: np.ndarray, xc: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """8x9 linear systems ``x_c^T F x_p = 0``, products in float32.

    Args:
        xp, xc: ``(N, 2)`` float32 normalised points.
        samples: ``(iters, 8)`` int indices.
    Returns:
        ``(iters, 8, 9)`` float64.
    """
    up, vp = xp[samples, 0], xp[samples, 1]
    uc, vc = xc[samples, 0], xc[samples, 1]
    one = np.ones_like(up)
    a = np.stack([uc * up, uc * vp, uc, vc * up, vc * vp, vc, up, vp, one], axis=-1)
    return a.astype(np.float64)


def fundamental_from_samples(a: np.ndarray) -> np.ndarray:
    """Null vector of each system, reshaped row-major and forced to rank 2.

    Args:
        a: ``(iters, 8, 9)`` float64.
    Returns:
        ``(iters, 3, 3)`` float64.
    """
    _, _, vh = np.linalg.svd(a, full_matrices=True)
    f = vh[:, -1, :].reshape(-1, 3, 3)
    u, s, vh3 = np.linalg.svd(f)
    s[:, 2] = 0.0
    return u @ (s[:, :, None] * vh3)


@nb.njit(cache=True)
def _sampson_counts(fs, xp, xc, threshold):
    iters = fs.shape[0]
    n = xp.shape[0]
    counts = np.zeros(iters, np.int64)
    for it in range(iters):
        f = fs[it]
        c = 0
        for k in range(n):
            up = np.float64(xp[k, 0]); vp = np.float64(xp[k, 1])
            uc = np.float64(xc[k, 0]); vc = np.float64(xc[k, 1])
            d = _sampson(f, up, vp, uc, vc)
            if abs(d) < threshold:  # NaN compares False: not an inlier
                c += 1
        counts[it] = c
    return counts


@nb.njit(cache=True)
def _sampson_counts_mask(f, xp, xc, threshold):
    # (N,) bool: Sampson error under f (3, 3) below threshold.
    n = xp.shape[0]
    mask = np.zeros(n, np.bool_)
    for k in range(n):
        up = np.float64(xp[k, 0]); vp = np.float64(xp[k, 1])
        uc = np.float64(xc[k, 0]); vc = np.float64(xc[k, 1])
        d = _sampson(f, up, vp, uc, vc)
        mask[k] = abs(d) < threshold
    return mask


def ransac_inliers(pts_p: np.ndarray, pts_c: np.ndarray, iters: int, threshold: float,
                   rng: str | np.random.Generator = "reference"):
    """Best inlier set of the normalised 8-point RANSAC (no final refit).

    Args:
        pts_p, pts_c: ``(N, 2)`` float32 prev / cur pixel coordinates.
        iters: number of RANSAC iterations.
        threshold: Sampson-error threshold in normalised units (squared).
        rng: ``"reference"`` or a numpy Generator (see :func:`pool_positions`).
    Returns:
        ``(mask (N,) bool, F (3, 3) float64 in pixel coordinates or None)``.
    """
    n = len(pts_p)
    none = np.zeros(n, bool), None
    if n < 10 or iters <= 0:
        return none
    norm_p, norm_c = normalize(pts_p), normalize(pts_c)
    if norm_p is None or norm_c is None:
        return none
    (xp, tp), (xc, tc) = norm_p, norm_c
    samples = pool_to_indices(pool_positions(n, iters, rng), n)
    fs = np.ascontiguousarray(fundamental_from_samples(design_matrices(xp, xc, samples)))
    counts = _sampson_counts(fs, xp, xc, float(threshold))
    best = int(np.argmax(counts))  # first maximum == first strictly better
    mask = _sampson_counts_mask(fs[best], xp, xc, float(threshold))
    return mask, tc.T @ fs[best] @ tp
