"""Normalised 8-point fundamental-matrix RANSAC with the Sampson error (spec §11-§12).

One compiled loop does the whole RANSAC: per iteration it maps the pool positions
to match indices, builds the 8x9 system (float32 products, as the reference),
takes its null vector from a Householder QR of the transposed system, forces rank 2
with a one-sided Jacobi SVD of the 3x3 matrix, and counts inliers, stopping as soon
as the hypothesis can no longer beat the best one. Both factorisations are
backward stable, so each F equals LAPACK's SVD answer to about 1e-15 (see
``tests/test_viso2.py``); the sampling sequence is the reference's, unchanged.
"""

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


@nb.njit(cache=True)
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
def _draw(positions, it, out, picked):
    # Pool positions -> match indices, in draw order (take pool[j] and delete it, order
    # kept): the j-th unused index is j plus the earlier picks at or below it.
    # ``picked`` holds the picks so far, sorted (insertion), so no sort per draw.
    for s in range(positions.shape[1]):
        idx = positions[it, s]
        for t in range(s):
            if picked[t] > idx:
                break
            idx += 1
        t = s
        while t > 0 and picked[t - 1] > idx:
            picked[t] = picked[t - 1]
            t -= 1
        picked[t] = idx
        out[s] = idx


@nb.njit(cache=True)
def pool_to_indices(positions, n):
    """Map pool positions to match indices: take ``pool[j]`` and delete it, order kept.

    Args:
        positions: ``(iters, 8)`` int64 pool positions.
        n: number of matches (the pool's initial size).
    Returns:
        ``(iters, 8)`` int64 indices into the match list, in draw order.
    """
    iters, k = positions.shape
    out = np.empty((iters, k), np.int64)
    picked = np.empty(k, np.int64)
    for it in range(iters):
        _draw(positions, it, out[it], picked)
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


@nb.njit(cache=True)
def _null_vector(m, v, q):
    # Unit null vector of the 8x9 system A, given as m = A^T (9, 8), overwritten:
    # Householder QR of A^T; the last column of Q is orthogonal to A's rows.
    # v (8, 9) holds the reflectors (v[k, k:]), q (9,) receives the vector.
    rows, cols = m.shape
    for k in range(cols):
        norm = 0.0
        for r in range(k, rows):
            norm += m[r, k] * m[r, k]
        norm = math.sqrt(norm)
        alpha = -norm if m[k, k] >= 0 else norm  # opposite sign: no cancellation
        vv = 0.0
        for r in range(k, rows):
            v[k, r] = m[r, k]
        v[k, k] -= alpha
        for r in range(k, rows):
            vv += v[k, r] * v[k, r]
        if vv == 0.0:  # column already zero below the diagonal: no reflection
            for r in range(k, rows):
                v[k, r] = 0.0
            continue
        beta = 2.0 / vv
        for r in range(k, rows):
            v[k, r] *= math.sqrt(beta)  # now H = I - v v^T
        for j in range(k + 1, cols):
            dot = 0.0
            for r in range(k, rows):
                dot += v[k, r] * m[r, j]
            for r in range(k, rows):
                m[r, j] -= dot * v[k, r]
    for r in range(rows):
        q[r] = 0.0
    q[rows - 1] = 1.0
    for k in range(cols - 1, -1, -1):
        dot = 0.0
        for r in range(k, rows):
            dot += v[k, r] * q[r]
        for r in range(k, rows):
            q[r] -= dot * v[k, r]


@nb.njit(cache=True)
def _rank2(f, w, vr):
    # Sets the smallest singular value of f (3, 3) to zero in place: one-sided Jacobi
    # (Hestenes) SVD, f V = W with orthogonal columns, then f = W' V^T with W's
    # smallest column zeroed. w, vr: (3, 3) scratch.
    for i in range(3):
        for j in range(3):
            w[i, j] = f[i, j]
            vr[i, j] = 1.0 if i == j else 0.0
    for _sweep in range(30):
        rotated = False
        for p in range(2):
            for r in range(p + 1, 3):
                alpha = w[0, p] * w[0, p] + w[1, p] * w[1, p] + w[2, p] * w[2, p]
                beta = w[0, r] * w[0, r] + w[1, r] * w[1, r] + w[2, r] * w[2, r]
                gamma = w[0, p] * w[0, r] + w[1, p] * w[1, r] + w[2, p] * w[2, r]
                if abs(gamma) <= 1e-16 * math.sqrt(alpha * beta) or gamma == 0.0:
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = 1.0 / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                if zeta < 0:
                    t = -t
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = c * t
                for i in range(3):
                    a = w[i, p]; b = w[i, r]
                    w[i, p] = c * a - s * b; w[i, r] = s * a + c * b
                    a = vr[i, p]; b = vr[i, r]
                    vr[i, p] = c * a - s * b; vr[i, r] = s * a + c * b
        if not rotated:
            break
    smallest = 0
    least = np.inf
    for j in range(3):
        sq = w[0, j] * w[0, j] + w[1, j] * w[1, j] + w[2, j] * w[2, j]
        if sq < least:
            least = sq
            smallest = j
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                if k != smallest:
                    acc += w[i, k] * vr[j, k]
            f[i, j] = acc


@nb.njit(cache=True)
def _hypothesis(xp, xc, idx, m, v, q, f, w, vr):
    # F (3, 3) of the sampled matches idx (8,): the 8x9 system x_c^T F x_p = 0 with
    # float32 products (the reference's), its null vector read row-major, rank 2.
    for s in range(idx.shape[0]):
        k = idx[s]
        up = xp[k, 0]; vp = xp[k, 1]; uc = xc[k, 0]; vc = xc[k, 1]  # float32
        m[0, s] = uc * up; m[1, s] = uc * vp; m[2, s] = uc
        m[3, s] = vc * up; m[4, s] = vc * vp; m[5, s] = vc
        m[6, s] = up; m[7, s] = vp; m[8, s] = 1.0
    _null_vector(m, v, q)
    for i in range(3):
        for j in range(3):
            f[i, j] = q[3 * i + j]
    _rank2(f, w, vr)


@nb.njit(cache=True)
def fundamental_matrices(xp, xc, samples):
    """The RANSAC hypotheses: rank-2 F of each 8-sample (what :func:`ransac_inliers` scores).

    Args:
        xp, xc: ``(N, 2)`` float32 normalised points.
        samples: ``(iters, 8)`` int64 match indices.
    Returns:
        ``(iters, 3, 3)`` float64, unit Frobenius norm before the rank-2 step.
    """
    k = samples.shape[1]
    out = np.empty((samples.shape[0], 3, 3))
    m = np.empty((9, k)); v = np.empty((k, 9)); q = np.empty(9)
    w = np.empty((3, 3)); vr = np.empty((3, 3))
    for it in range(samples.shape[0]):
        _hypothesis(xp, xc, samples[it], m, v, q, out[it], w, vr)
    return out


@nb.njit(cache=True)
def _inlier_count(f, up, vp, uc, vc, threshold, limit):
    # Inliers of f among the N matches; gives up (returning a count <= N - limit) once
    # ``limit`` matches have failed, i.e. once f can no longer beat the best so far.
    # Blocks of 64 without a branch keep the loop vectorisable.
    n = up.shape[0]
    count = 0
    misses = 0
    start = 0
    while start < n:
        end = min(start + 64, n)
        c = 0
        for k in range(start, end):
            if abs(_sampson(f, up[k], vp[k], uc[k], vc[k])) < threshold:  # NaN: not an inlier
                c += 1
        count += c
        misses += end - start - c
        if misses >= limit:
            break
        start = end
    return count


@nb.njit(cache=True)
def _ransac(xp, xc, positions, threshold):
    n = xp.shape[0]
    k = positions.shape[1]
    up = xp[:, 0].astype(np.float64); vp = xp[:, 1].astype(np.float64)
    uc = xc[:, 0].astype(np.float64); vc = xc[:, 1].astype(np.float64)
    idx = np.empty(k, np.int64); picked = np.empty(k, np.int64)
    m = np.empty((9, k)); v = np.empty((k, 9)); q = np.empty(9)
    f = np.empty((3, 3)); w = np.empty((3, 3)); vr = np.empty((3, 3))
    best_f = np.zeros((3, 3))
    best = -1
    for it in range(positions.shape[0]):
        _draw(positions, it, idx, picked)
        _hypothesis(xp, xc, idx, m, v, q, f, w, vr)
        # Only a strictly larger set replaces the best: the first maximum wins.
        count = _inlier_count(f, up, vp, uc, vc, threshold, n - best)
        if count > best:
            best = count
            for i in range(3):
                for j in range(3):
                    best_f[i, j] = f[i, j]
    mask = np.empty(n, np.bool_)
    for j in range(n):
        mask[j] = abs(_sampson(best_f, up[j], vp[j], uc[j], vc[j])) < threshold
    return mask, best_f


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
    positions = np.ascontiguousarray(pool_positions(n, iters, rng), np.int64)
    mask, f = _ransac(xp, xc, positions, float(threshold))
    return mask, tc.T @ f @ tp


def design_matrices(xp: np.ndarray, xc: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """8x9 linear systems ``x_c^T F x_p = 0``, products in float32 (LAPACK cross-check).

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
    """Batched LAPACK form of :func:`fundamental_matrices`: SVD null vectors, rank 2.

    Slower; kept as the independent check of the compiled hypotheses.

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
