"""The checks at the boundary where a plugin's output enters the harness: a transform's
grays (:func:`check_transform_output`) and a matcher's :class:`~bench.matching.MatchResult`
(:func:`check_match_result`), each failing with what was returned and what is expected."""

from __future__ import annotations

from typing import Any

import numpy as np

from bench.matching import MatchResult


class MatchResultError(ValueError):
    """A matcher returned something the harness cannot count (checked at the boundary)."""


class TransformOutputError(ValueError):
    """A transform returned grays the harness cannot use (checked at the boundary)."""


#: How far a float output may stray outside [0, 1]: float rounding (a luma whose
#: weights sum to 1 in float32), well below half a gray level, so clipping it moves no byte.
OUTPUT_RANGE_SLACK = 1e-4


def check_transform_output(out: Any, img1: np.ndarray, img2: np.ndarray, transform: str) -> tuple:
    """``out`` if it is a pair of grays the harness can use, else :class:`TransformOutputError`.

    ``(gray1, gray2)``, each either float ``(1, 1, H, W)`` (what ``forward`` returns for
    one pair), finite and in ``[0, 1]``, or ``(H, W)`` uint8 (what ``apply_uint8``
    returns), ``H, W`` those of the input images. Without this a NaN output became 0
    inliers, an out-of-range one was clipped, and a ``(1, 3, H, W)`` one was reduced to
    its first (red) channel, all silently.
    """
    import torch

    where = f"transform {transform!r} returned"
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise TransformOutputError(f"{where} {type(out).__name__}; a transform returns a pair (gray1, gray2)")
    for which, gray, rgb in ((1, out[0], img1), (2, out[1], img2)):
        h, w = rgb.shape[:2]
        if torch.is_tensor(gray) and gray.is_floating_point():
            if tuple(gray.shape) != (1, 1, h, w):
                raise TransformOutputError(f"{where} gray{which} of shape {tuple(gray.shape)} for a {w}x{h} image; "
                                           f"expected (1, 1, {h}, {w}): one gray channel per image (B, 1, H, W)")
            bad = int((~torch.isfinite(gray)).sum())
            if bad:
                raise TransformOutputError(f"{where} {bad} non-finite value(s) (NaN or inf) of {gray.numel()} in "
                                           f"gray{which}; its output must be finite, in [0, 1]")
            lo, hi = float(gray.min()), float(gray.max())
            if lo < -OUTPUT_RANGE_SLACK or hi > 1 + OUTPUT_RANGE_SLACK:
                raise TransformOutputError(f"{where} gray{which} with values in [{lo:.4g}, {hi:.4g}]; expected [0, 1] "
                                           "(rescale it, e.g. with bench.transform_base.rescale_pair)")
        elif isinstance(gray, np.ndarray):
            if gray.dtype != np.uint8 or gray.shape != (h, w):
                raise TransformOutputError(f"{where} gray{which} of shape {gray.shape} dtype {gray.dtype} from "
                                           f"apply_uint8 for a {w}x{h} image; expected ({h}, {w}) uint8")
        else:
            kind = f"{type(gray).__name__} {getattr(gray, 'dtype', '')}".strip()
            raise TransformOutputError(f"{where} gray{which} as {kind}; expected a float tensor (B, 1, H, W) in "
                                       "[0, 1] from forward, or an (H, W) uint8 array from apply_uint8")
    return tuple(out)


def check_match_result(result: Any, shape1: tuple[int, int], shape2: tuple[int, int], matcher: str) -> MatchResult:
    """``result`` if it is a :class:`MatchResult` the harness can count, else :class:`MatchResultError`.

    Keypoints ``(N, 2)`` finite and inside their image (``0 <= x <= W``, ``0 <= y <= H``
    with one pixel of slack for sub-pixel refinement at the border), matches ``(M, 2)``
    integer indices in range, inlier mask ``(M,)`` boolean: a NaN keypoint, an integer
    mask or an index past the end would otherwise turn into a wrong count silently.
    """
    where = f"matcher {matcher!r} returned"
    if not isinstance(result, MatchResult):
        raise MatchResultError(f"{where} {type(result).__name__}; match() must return a bench.matching.MatchResult")
    for name, shape in (("keypoints1", shape1), ("keypoints2", shape2)):
        kp = getattr(result, name)
        if not isinstance(kp, np.ndarray) or kp.ndim != 2 or kp.shape[1] != 2 or not np.issubdtype(kp.dtype, np.number):
            raise MatchResultError(f"{where} {name} of shape {getattr(kp, 'shape', type(kp).__name__)}; expected an "
                                   "(N, 2) numeric array of (x, y) pixel coordinates")
        bad = ~np.isfinite(kp).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise MatchResultError(f"{where} {bad.sum()} non-finite {name} (first: row {i}, {kp[i].tolist()})")
        h, w = shape[:2]
        outside = (kp[:, 0] < -1) | (kp[:, 0] > w + 1) | (kp[:, 1] < -1) | (kp[:, 1] > h + 1)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            raise MatchResultError(f"{where} {outside.sum()} {name} outside the {w}x{h} image (first: row {i}, "
                                   f"{kp[i].tolist()}); keypoints are (x, y) pixel coordinates")
    m, mask = result.matches, result.inlier_mask
    if not isinstance(m, np.ndarray) or m.ndim != 2 or m.shape[1] != 2 or not np.issubdtype(m.dtype, np.integer):
        raise MatchResultError(f"{where} matches of shape {getattr(m, 'shape', type(m).__name__)} dtype "
                               f"{getattr(m, 'dtype', '?')}; expected an (M, 2) integer array of keypoint indices")
    for col, name in ((0, "keypoints1"), (1, "keypoints2")):
        n = len(getattr(result, name))
        bad = (m[:, col] < 0) | (m[:, col] >= n)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise MatchResultError(f"{where} match {i} index {int(m[i, col])} out of range for {n} {name}")
    if not isinstance(mask, np.ndarray) or mask.dtype != bool or mask.shape != (len(m),):
        raise MatchResultError(f"{where} inlier_mask of dtype {getattr(mask, 'dtype', type(mask).__name__)} and shape "
                               f"{getattr(mask, 'shape', '?')}; expected a boolean array of shape ({len(m)},), one "
                               "entry per match (an integer mask would count its nonzero entries, not the inliers)")
    return result
