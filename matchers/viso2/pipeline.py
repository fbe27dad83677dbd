"""The whole two-image path: features of both images, flow matching, RANSAC inlier count.

This module (and the stage modules it imports) needs numba; ``matchers.viso2``
imports it only when a pair is matched.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from . import delaunay, features, filters, flow, outliers, ransac
from .features import MARGIN, descriptors, nms, sparse_nms_n
from .filters import blob_checker, half_resolution, sobel5
from .flow import match_pass, num_bins, refine_integer, search_prior
from .outliers import remove_outliers
from .ransac import ransac_inliers

CLASS_NAMES = ("blobmin", "blobmax", "cornermin", "cornermax")


#: The compiled kernels a pair goes through (their callees are compiled with them).
ENTRY_KERNELS = (filters._sobel5, filters._blob_checker, features._nms, features._descriptors,
                 flow._match_pass, flow._prior, flow._refine, delaunay._triangulate,
                 outliers._edge_support, ransac._ransac)


def kernels_cached() -> bool | None:
    """Whether numba's disk cache holds a current build of every entry kernel.

    Reads numba's cache index (a private numba API, hence None when it cannot tell);
    compiles nothing.
    """
    try:
        return all(bool(k._cache._cache_file._load_index()) for k in ENTRY_KERNELS)
    except Exception:  # noqa: BLE001 - numba internals moved: cannot tell
        return None


def kernel_cache_dir() -> str:
    """Where numba keeps the compiled kernels (``__pycache__`` here, or ``NUMBA_CACHE_DIR``)."""
    try:
        return str(ENTRY_KERNELS[0]._cache.cache_path)
    except Exception:  # noqa: BLE001
        return "numba's cache"


class _Timer:
    """Accumulates seconds per stage name (no-op when ``times`` is None)."""

    def __init__(self, times: dict[str, float] | None):
        self.times = times

    @contextmanager
    def __call__(self, name: str):
        if self.times is None:
            yield
            return
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t0


@dataclass
class ImageFeatures:
    """Features of one image.

    Attributes:
        sparse, dense: ``(pos (K, 3) int32 [u, v, class] full-res, desc (K, 32) uint8)``;
            ``sparse`` is empty without ``multi_stage``.
        sobel_full: ``(du, dv)`` full-resolution ``(H, W)`` uint8, or None when refinement is off.
        shape: ``(H, W)`` of the image.
    """

    sparse: tuple[np.ndarray, np.ndarray]
    dense: tuple[np.ndarray, np.ndarray]
    sobel_full: tuple[np.ndarray, np.ndarray] | None
    shape: tuple[int, int] = (0, 0)


def _empty_features() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, 3), np.int32), np.zeros((0, 32), np.uint8)


def _to_feature_list(grid_pts: np.ndarray, du: np.ndarray, dv: np.ndarray, step: int):
    desc = descriptors(du, dv, grid_pts)
    pos = grid_pts.copy()
    pos[:, :2] *= step  # stored coordinates are full resolution
    return pos, desc


def extract_features(img: np.ndarray, conf: dict, timer: _Timer | None = None) -> ImageFeatures:
    """Detect and describe the sparse and dense features of one ``(H, W)`` uint8 image."""
    timer = timer or _Timer(None)
    half = bool(conf["half_resolution"])
    with timer("half_resolution"):
        det = half_resolution(img) if half else img
    with timer("sobel"):
        du, dv = sobel5(det)
        sobel_full = None
        if conf["refinement"]:
            sobel_full = sobel5(img) if half else (du, dv)
    with timer("filters"):
        f1, f2 = blob_checker(det)
    step = 2 if half else 1
    with timer("nms"):
        dense_pts = nms(f1, f2, conf["nms_n"], conf["nms_tau"], MARGIN)
        sparse_pts = (nms(f1, f2, sparse_nms_n(conf["nms_n"]), conf["nms_tau"], MARGIN)
                      if conf["multi_stage"] else None)
    with timer("descriptors"):
        dense = _to_feature_list(dense_pts, du, dv, step)
        sparse = _to_feature_list(sparse_pts, du, dv, step) if sparse_pts is not None else _empty_features()
    return ImageFeatures(sparse, dense, sobel_full, (int(img.shape[0]), int(img.shape[1])))


@dataclass
class PipelineResult:
    """Outcome of :func:`run_pair`.

    Attributes:
        matches: ``(M, 6)`` int32 final match list ``[u_p, v_p, i_p, u_c, v_c, i_c]``.
        inliers: ``(M,)`` bool RANSAC inlier mask.
        model: ``(3, 3)`` float64 fundamental matrix (pixels, ``x_c^T F x_p = 0``) or None.
        counts: per-stage counts named as in the reference's ``stages.csv``.
        stages: intermediate match lists ``matches_stage0..4`` and ``prior_ranges``.
    """

    matches: np.ndarray
    inliers: np.ndarray
    model: np.ndarray | None
    counts: dict[str, int]
    stages: dict[str, np.ndarray] = field(default_factory=dict)


def _feature_counts(prefix: str, feats: ImageFeatures) -> dict[str, int]:
    out = {}
    for kind, (pos, _) in (("sparse", feats.sparse), ("dense", feats.dense)):
        out[f"{prefix}_{kind}_total"] = len(pos)
        hist = np.bincount(pos[:, 2], minlength=4) if len(pos) else np.zeros(4, int)
        for name, n in zip(CLASS_NAMES, hist):
            out[f"{prefix}_{kind}_{name}"] = int(n)
    return out


_MATCH_COUNTS = ("m_sparse_raw", "m_sparse_filtered", "prior_bins", "prior_bins_empty",
                 "m_dense_raw", "m_dense_refined", "refine_moved", "m_final")


def flow_matches(prev: ImageFeatures, cur: ImageFeatures, width: int, height: int, conf: dict,
                 timer: _Timer | None = None) -> tuple[np.ndarray, dict[str, int], dict[str, np.ndarray]]:
    """Multi-stage flow matching, refinement and outlier removal (spec §7-§9).

    Returns:
        ``(final (M, 6) int32, counts, stage arrays)``.
    """
    timer = timer or _Timer(None)
    # The reference halves the radius once at construction when working at half resolution.
    radius = conf["match_radius"] // 2 if conf["half_resolution"] else conf["match_radius"]
    binsize, tol = conf["match_binsize"], conf["outlier_flow_tolerance"]
    counts = dict.fromkeys(_MATCH_COUNTS, 0)
    stages: dict[str, np.ndarray] = {}
    prior = None
    if conf["multi_stage"]:
        with timer("sparse_pass"):
            m0 = match_pass(prev.sparse, cur.sparse, width, height, binsize, radius)
        with timer("outliers"):
            m1 = remove_outliers(m0, tol)
        with timer("prior"):
            prior, empty = search_prior(m1, width, height, binsize, radius)
        bu, bv = num_bins(width, height, binsize)
        counts.update(m_sparse_raw=len(m0), m_sparse_filtered=len(m1),
                      prior_bins=bu * bv, prior_bins_empty=empty)
        stages.update(matches_stage0=m0, matches_stage1=m1, prior_ranges=prior)
    with timer("dense_pass"):
        m2 = match_pass(prev.dense, cur.dense, width, height, binsize, radius, prior)
    with timer("refinement"):
        if conf["refinement"]:
            m3, moved = refine_integer(m2, prev.sobel_full, cur.sobel_full, MARGIN)
        else:
            m3, moved = m2, 0
    with timer("outliers"):
        m4 = remove_outliers(m3, tol)
    counts.update(m_dense_raw=len(m2), m_dense_refined=len(m3), refine_moved=moved, m_final=len(m4))
    stages.update(matches_stage2=m2, matches_stage3=m3, matches_stage4=m4)
    return m4, counts, stages


def can_match(prev: ImageFeatures, cur: ImageFeatures, multi_stage: bool) -> bool:
    """The reference's precondition: dense (and, multi-stage, sparse) features in both images."""
    lists = [prev.dense, cur.dense] + ([prev.sparse, cur.sparse] if multi_stage else [])
    return all(len(pos) > 0 for pos, _ in lists)


def run_pair(img1: np.ndarray, img2: np.ndarray, conf: dict, rng="reference",
             times: dict[str, float] | None = None) -> PipelineResult:
    """Match ``img1`` ("prev") to ``img2`` ("cur") and count RANSAC inliers.

    Args:
        img1, img2: ``(H, W)`` uint8, same size.
        conf: the matcher options (see ``Viso2.default_conf``).
        rng: ``"reference"`` or a numpy Generator for the RANSAC samples.
        times: if given, seconds per stage are added to it.
    """
    timer = _Timer(times)
    prev = extract_features(img1, conf, timer)
    cur = extract_features(img2, conf, timer)
    return match_features(prev, cur, conf, rng, times)


def match_features(prev: ImageFeatures, cur: ImageFeatures, conf: dict, rng="reference",
                   times: dict[str, float] | None = None) -> PipelineResult:
    """The per-pair part of :func:`run_pair` on two :func:`extract_features` results
    (of images of one size); reads them only."""
    timer = _Timer(times)
    height, width = prev.shape
    counts = {**_feature_counts("img1", prev), **_feature_counts("img2", cur)}
    ran = can_match(prev, cur, conf["multi_stage"])
    counts["matching_ran"] = int(ran)
    if ran:
        final, mcounts, stages = flow_matches(prev, cur, width, height, conf, timer)
    else:
        # The reference would keep a stale match list here (spec §13.1); the correct answer is 0.
        final, mcounts, stages = np.zeros((0, 6), np.int32), dict.fromkeys(_MATCH_COUNTS, 0), {}
    counts.update(mcounts)
    with timer("ransac"):
        pts_p = final[:, 0:2].astype(np.float32)
        pts_c = final[:, 3:5].astype(np.float32)
        mask, model = ransac_inliers(pts_p, pts_c, conf["ransac_iters"], conf["inlier_threshold"], rng)
    counts.update(matches=len(final), inliers=int(mask.sum()))
    return PipelineResult(final, mask, model, counts, stages)
