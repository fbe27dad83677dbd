"""Two-view geometry from ground-truth camera poses: the true epipolar geometry of a pair,
the error of each match against it, and the relative pose a front end's inliers imply.

Conventions, used everywhere in the project:

* A camera pose ``T_wc`` ``(4, 4)`` is **camera-to-world**: ``X_world = T_wc @ X_camera``,
  camera axes as in OpenCV (x right, y down, z forward). Every routes dataset hands its
  poses over in this form (:meth:`bench.datasets.RoutesDataset.camera_poses`), whatever its
  files store.
* The relative pose of a pair maps image-1 camera coordinates into image-2's:
  ``X2 = R X1 + t``, ``T21 = inv(T_wc2) @ T_wc1`` (what ``cv2.recoverPose`` returns).
* Intrinsics ``K`` ``(3, 3)`` are in the pixels of an image of a stated size; pixel
  ``(0, 0)`` is the centre of the top-left pixel.

The errors of a pose estimate follow the LightGlue / glue-factory relative-pose
evaluations, so figures can be set beside theirs: the rotation error is the angle of
``R_est^T R_true``; the translation error is the angle between the two translation
directions, folded to ``min(e, 180 - e)``; a pair's pose error is the larger of the two,
and the AUC of the cumulative pose-error curve is reported at 5, 10 and 20 degrees.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.config import ConfigError

#: A route pair's inlier is verified when its Sampson distance to the true fundamental matrix is at
#: most this (pixels of the images as matched). Tighter than the 3 px transfer threshold of the
#: homography pairs (``bench.metrics.GT_THRESHOLD_PX``): a match on a distant point moves only
#: a few pixels between consecutive route frames, so a 3 px band would pass almost any match near
#: its true position, wrong ones included; true matches on the synthetic routes have a median of
#: about 0.2 px.
SAMPSON_THRESHOLD_PX = 1.0
#: Pose AUC thresholds (degrees), as in the LightGlue and glue-factory evaluations.
POSE_AUC_THRESHOLDS = (5, 10, 20)
#: A pair is localised when its pose error (max of rotation and translation-direction error) is within this.
LOCALISED_DEG = 10.0
#: Fewest inliers a relative pose is estimated from (the five-point solver's minimum).
MIN_POSE_INLIERS = 5
#: Below this baseline (metres) the translation direction is undefined and only rotation is scored.
MIN_BASELINE_M = 1e-3
#: RANSAC threshold of the essential-matrix fit on the front end's inliers (pixels).
POSE_RANSAC_PX = 1.0


@dataclass(frozen=True)
class Geometry:
    """Ground-truth two-view geometry of a pair, in the pixels of the images used.

    ``kind`` ``"fundamental"`` (``x2^T F x1 = 0``) or ``"homography"`` (``x2 ~ H x1``);
    ``matrix`` ``(3, 3)``.
    """

    kind: str
    matrix: np.ndarray

    @classmethod
    def identity(cls) -> Geometry:
        return cls("homography", np.eye(3))

    def swapped(self) -> Geometry:
        """The geometry of the pair in the other order (image 2 first)."""
        m = self.matrix.T if self.kind == "fundamental" else np.linalg.inv(self.matrix)
        return Geometry(self.kind, m)


def relative_pose(T_wc1: np.ndarray, T_wc2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(R (3, 3), t (3,))`` with ``X2 = R X1 + t`` for camera-to-world poses ``(4, 4)``."""
    T21 = np.linalg.inv(np.asarray(T_wc2, float)) @ np.asarray(T_wc1, float)
    return T21[:3, :3], T21[:3, 3]


def skew(t: np.ndarray) -> np.ndarray:
    """``(3, 3)`` cross-product matrix ``[t]_x``."""
    return np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]], float)


def geometry_from_poses(T_wc1: np.ndarray, T_wc2: np.ndarray, K1: np.ndarray, K2: np.ndarray | None = None,
                        min_baseline: float = MIN_BASELINE_M) -> Geometry:
    """Geometry of two pinhole views at camera-to-world poses ``T_wc1``, ``T_wc2`` ``(4, 4)``
    with intrinsics ``K1`` and ``K2`` ``(3, 3)`` (``K2`` defaults to ``K1``).

    ``F = K2^-T [t]_x R K1^-1`` with ``X2 = R X1 + t``, scaled to unit norm; below
    ``min_baseline`` metres the epipolar geometry degenerates and the rotation homography
    ``K2 R K1^-1`` is returned.
    """
    K2 = K1 if K2 is None else K2
    R, t = relative_pose(T_wc1, T_wc2)
    if np.linalg.norm(t) < min_baseline:
        return Geometry("homography", K2 @ R @ np.linalg.inv(K1))
    F = np.linalg.inv(K2).T @ skew(t) @ R @ np.linalg.inv(K1)
    return Geometry("fundamental", F / np.linalg.norm(F))


#: How far a pose file's rotation part may be from a rotation: the largest entry of
#: ``R^T R - I`` and ``|det R - 1|``. Poses written with 6 significant digits are within
#: 1e-5; a scaled, sheared or reflected matrix (which gives wrong verified inliers and a
#: wrong pose AUC, not an error) is far outside.
ROTATION_TOLERANCE = 1e-3


def rotation_problem(R: np.ndarray, tol: float = ROTATION_TOLERANCE) -> str | None:
    """None when ``R`` ``(3, 3)`` is a proper rotation (orthonormal, determinant 1, within
    ``tol``); else what is wrong with it, for an error that names the file and line."""
    R = np.asarray(R, float)
    if not np.isfinite(R).all():
        return "its rotation part holds NaN or infinity"
    off = float(np.abs(R.T @ R - np.eye(3)).max())
    if off > tol:
        return (f"its rotation part is not orthonormal (R^T R differs from the identity by up to {off:.3g}; at most "
                f"{tol:g}): a scaled or sheared matrix, or another layout than row-major 3x4?")
    det = float(np.linalg.det(R))
    if abs(det - 1) > tol:
        return f"its rotation part has determinant {det:.3g}, a reflection; a rotation has determinant 1"
    return None


def read_intrinsics(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """``(K (3, 3), (height, width))`` from ``fx fy cx cy width height`` (the routes layout)."""
    try:
        v = np.array(Path(path).read_text().split(), float)
    except FileNotFoundError:
        raise ConfigError(f"{path}: intrinsics file not found; expected 'fx fy cx cy width height'") from None
    except (ValueError, UnicodeDecodeError):
        raise ConfigError(f"{path}: cannot parse; expected 6 numbers 'fx fy cx cy width height'") from None
    if v.size != 6:
        raise ConfigError(f"{path}: {v.size} numbers; expected 6 'fx fy cx cy width height'")
    if not np.isfinite(v).all() or v[0] <= 0 or v[1] <= 0 or v[4] < 1 or v[5] < 1:
        raise ConfigError(f"{path}: {' '.join(f'{x:g}' for x in v)}: expected positive focal lengths and image size "
                          "('fx fy cx cy width height', pixels)")
    return intrinsics_matrix(v[0], v[1], v[2], v[3]), (int(v[5]), int(v[4]))


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def scaled_intrinsics(K: np.ndarray, from_hw: tuple[int, int], to_hw: tuple[int, int]) -> np.ndarray:
    """``K`` of an image of size ``from_hw`` for the same image resized to ``to_hw`` (``(H, W)``).

    Pixel centres are kept (``x' = (x + 0.5) s - 0.5``, as OpenCV's and Pillow's resizers
    sample), so a principal point stays on the same scene ray after a resize.
    """
    sx, sy = to_hw[1] / from_hw[1], to_hw[0] / from_hw[0]
    S = np.array([[sx, 0, 0.5 * sx - 0.5], [0, sy, 0.5 * sy - 0.5], [0, 0, 1.0]])
    return S @ np.asarray(K, float)


def homogeneous(pts: np.ndarray) -> np.ndarray:
    """``(N, 3)`` float64 ``[x, y, 1]`` rows of ``(N, 2)`` points (np.c_ costs ~40 us a call, a
    noticeable share of a pair's ground-truth checks)."""
    pts = np.asarray(pts, np.float64)
    return np.concatenate([pts, np.ones((len(pts), 1))], axis=1)


def sampson_errors(F: np.ndarray, pts1: np.ndarray, pts2: np.ndarray) -> np.ndarray:
    """``(K,)`` Sampson distance (pixels) of each match ``(pts1_k, pts2_k)`` to ``F``.

    The first-order geometric error ``|x2^T F x1| / sqrt((F x1)_1^2 + (F x1)_2^2 +
    (F^T x2)_1^2 + (F^T x2)_2^2)``: about the distance the two points must move together
    to satisfy the epipolar constraint. It cannot see an error along the epipolar line.
    """
    if len(pts1) == 0:
        return np.zeros(0)
    x1, x2 = homogeneous(pts1), homogeneous(pts2)
    Fx1 = x1 @ F.T
    Ftx2 = x2 @ F
    algebraic = np.abs(np.sum(x2 * Fx1, axis=1))
    denom = Fx1[:, 0] ** 2 + Fx1[:, 1] ** 2 + Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2
    return algebraic / np.sqrt(np.maximum(denom, 1e-24))


def transfer_errors(H: np.ndarray, pts1: np.ndarray, pts2: np.ndarray) -> np.ndarray:
    """``(K,)`` pixel distance between ``H pts1`` and ``pts2``."""
    if len(pts1) == 0:
        return np.zeros(0)
    p = homogeneous(pts1) @ np.asarray(H, float).T
    return np.linalg.norm(p[:, :2] / p[:, 2:3] - pts2, axis=1)


def geometry_errors(geometry: Geometry, pts1: np.ndarray, pts2: np.ndarray) -> np.ndarray:
    """``(K,)`` pixel error of each match: Sampson for a fundamental matrix, transfer for a homography."""
    if geometry.kind == "fundamental":
        return sampson_errors(geometry.matrix, pts1, pts2)
    return transfer_errors(geometry.matrix, pts1, pts2)


def angle_deg(R: np.ndarray) -> float:
    """Rotation angle of ``R`` ``(3, 3)`` in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def pose_errors(R_est: np.ndarray, t_est: np.ndarray, R_true: np.ndarray, t_true: np.ndarray,
                min_baseline: float = MIN_BASELINE_M) -> tuple[float, float]:
    """``(rotation error, translation-direction error)`` in degrees (see the module docstring).

    The translation error is NaN when the true baseline is below ``min_baseline`` (a
    direction of nothing), and folded to ``min(e, 180 - e)`` as the LightGlue evaluation does.
    """
    r_err = angle_deg(np.asarray(R_est).T @ np.asarray(R_true))
    n_true, n_est = np.linalg.norm(t_true), np.linalg.norm(t_est)
    if n_true < min_baseline or n_est == 0:
        return r_err, float("nan")
    # atan2 of |cross| and dot keeps small angles exact, where arccos loses them to rounding
    t_err = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(t_est, t_true)), np.dot(t_est, t_true))))
    return r_err, min(t_err, 180.0 - t_err)


def estimate_relative_pose(pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                           ransac_px: float = POSE_RANSAC_PX) -> tuple[np.ndarray, np.ndarray] | None:
    """``(R, t)`` (``X2 = R X1 + t``, ``|t| = 1``) from matches ``(K, 2)`` in pixels, or None
    when fewer than :data:`MIN_POSE_INLIERS` or the fit fails.

    The points are normalised by each image's intrinsics, an essential matrix is fitted by
    OpenCV's USAC (five-point minimal solver with local optimisation; threshold
    ``ransac_px`` over the mean focal length) and the cheirality check on its inliers
    (:func:`points_in_front`) picks among its decompositions. USAC runs from a
    fixed random state, so a pair gives the same pose in every run and worker. On the
    synthetic routes it was both faster and closer to the truth than plain RANSAC at the
    same confidence (ORB, 24 test pairs: 1.9 vs 3.8 ms a pair, AUC@5 0.46 vs 0.32).
    """
    import cv2

    if len(pts1) < MIN_POSE_INLIERS:
        return None
    n1 = cv2.undistortPoints(np.asarray(pts1, np.float64).reshape(-1, 1, 2), np.asarray(K1, float), None).reshape(-1, 2)
    n2 = cv2.undistortPoints(np.asarray(pts2, np.float64).reshape(-1, 1, 2), np.asarray(K2, float), None).reshape(-1, 2)
    focal = np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]])
    try:
        E, mask = cv2.findEssentialMat(n1, n2, np.eye(3), method=cv2.USAC_DEFAULT, prob=0.99999,
                                       threshold=ransac_px / focal)
        if E is None or mask is None or E.shape[1] != 3 or not np.isfinite(E).all():
            return None
        keep = mask.ravel() > 0
        if keep.sum() < MIN_POSE_INLIERS:
            return None
        candidates = []
        for k in range(E.shape[0] // 3):
            R1, R2, t = cv2.decomposeEssentialMat(E[3 * k:3 * k + 3])
            candidates += [(R, s * t.ravel()) for R in (R1, R2) for s in (1.0, -1.0)]
    except cv2.error:
        # Degenerate samples (repeated points, zero flow: the five-point polynomial loses its
        # leading coefficient) are a failed pose, not a failed pair.
        return None
    in_front = points_in_front(np.stack([R for R, _ in candidates]), np.stack([t for _, t in candidates]),
                               n1[keep], n2[keep])
    return candidates[int(np.argmax(in_front))]


def points_in_front(R: np.ndarray, t: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """``(K,)``: for each candidate pose ``X2 = R[k] X1 + t[k]`` (``R`` ``(K, 3, 3)``, ``t``
    ``(K, 3)``), how many of the normalised matches ``x1``, ``x2`` ``(N, 2)`` triangulate in
    front of both cameras: the cheirality vote that picks one of an essential matrix's
    decompositions, as ``cv2.recoverPose`` does, at a fraction of its per-call cost (which
    was most of a pair's ground-truth time).

    Depths ``d1``, ``d2`` solve ``d1 R x1 - d2 x2 = -t`` in least squares, per point.
    """
    a = homogeneous(x1) @ R.transpose(0, 2, 1)  # (K, N, 3): R x1
    c = -homogeneous(x2)
    aa, ac, cc = (a * a).sum(-1), (a * c).sum(-1), (c * c).sum(-1)
    at, ct = -(a @ t[:, :, None])[..., 0], -(t @ c.T)
    det = aa * cc - ac * ac
    det = np.where(np.abs(det) > 1e-12, det, np.nan)  # parallel rays: no depth, no vote
    d1, d2 = (cc * at - ac * ct) / det, (aa * ct - ac * at) / det
    return np.sum((d1 > 0) & (d2 > 0), axis=1)


def pose_auc(errors: np.ndarray, thresholds=POSE_AUC_THRESHOLDS) -> list[float]:
    """Area under the cumulative error curve up to each threshold, over the threshold.

    ``errors`` ``(N,)`` degrees per pair, ``inf`` (or NaN) for a pair whose pose failed.
    The curve runs through ``(0, 0)`` and ``(e_i, i / N)`` for the sorted errors, linear
    between them, and stays at its last value up to the threshold (the LightGlue and
    glue-factory definition): every error 0 gives 1, every failure 0. Empty input: NaN.
    """
    e = np.asarray(errors, float)
    if e.size == 0:
        return [float("nan")] * len(thresholds)
    e = np.sort(np.where(np.isfinite(e), e, np.inf))
    recall = np.r_[0.0, np.arange(1, len(e) + 1) / len(e)]
    e = np.r_[0.0, e]
    out = []
    for t in thresholds:
        k = int(np.searchsorted(e, t))
        x = np.r_[e[:k], t]
        y = np.r_[recall[:k], recall[k - 1]]
        out.append(float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2) / t))
    return out


# ----------------------------------------------------------------------------- per-pair metrics


def pose_ground_truth(T_wc1: np.ndarray, T_wc2: np.ndarray, K1: np.ndarray, hw1: tuple[int, int],
                      K2: np.ndarray, hw2: tuple[int, int]) -> dict:
    """A pair's ``gt`` entry (:class:`bench.datasets.Pair`) for views with known poses and
    intrinsics: plain lists, so it hashes into the run identity and pickles to workers."""
    return {"type": "pose", "T_wc1": np.asarray(T_wc1, float).tolist(), "T_wc2": np.asarray(T_wc2, float).tolist(),
            "K1": np.asarray(K1, float).tolist(), "size1": [int(hw1[0]), int(hw1[1])],
            "K2": np.asarray(K2, float).tolist(), "size2": [int(hw2[0]), int(hw2[1])]}


def pose_match_errors(gt: dict, pts1: np.ndarray, pts2: np.ndarray, used1: tuple[int, int],
                      used2: tuple[int, int]) -> np.ndarray:
    """``(K,)`` pixel error of each match ``(pts1_k, pts2_k)`` of a route pair (``gt["type"] ==
    "pose"``, pixels of the images as matched, sizes ``used``) against its true geometry: the
    Sampson distance to the true fundamental matrix, or the transfer distance under the
    rotation homography for a pair without baseline (what :func:`pose_metrics` counts
    within its threshold as verified)."""
    K1 = scaled_intrinsics(np.array(gt["K1"]), tuple(gt["size1"]), used1)
    K2 = scaled_intrinsics(np.array(gt["K2"]), tuple(gt["size2"]), used2)
    return geometry_errors(geometry_from_poses(np.array(gt["T_wc1"]), np.array(gt["T_wc2"]), K1, K2), pts1, pts2)


def pose_metrics(gt: dict, pts1: np.ndarray, pts2: np.ndarray, used1: tuple[int, int], used2: tuple[int, int],
                 threshold_px: float = SAMPSON_THRESHOLD_PX) -> dict:
    """The ground-truth columns of one route pair (``gt["type"] == "pose"``) from its inliers
    ``pts1``, ``pts2`` ``(K, 2)`` in the pixels of the images as matched (sizes ``used``):

    ``gt_consistent`` (fraction of inliers within ``threshold_px`` Sampson distance of the
    true fundamental matrix, or transfer distance of the rotation homography for a pair
    without baseline), ``gt_error_px`` and ``gt_median_error_px`` (mean and median),
    ``verified_inliers`` (the count within the threshold); the relative pose recovered from
    the inliers: ``rot_error_deg``, ``trans_error_deg``, ``pose_error_deg`` and
    ``pose_failed`` (too few inliers, or no essential matrix: the errors are NaN and the
    pair counts as a failure in the AUC). A pair without baseline (the same camera
    centre: VKITTI's identical-index pairs) has no essential matrix and gets no pose
    columns.
    """
    K1 = scaled_intrinsics(np.array(gt["K1"]), tuple(gt["size1"]), used1)
    K2 = scaled_intrinsics(np.array(gt["K2"]), tuple(gt["size2"]), used2)
    T1, T2 = np.array(gt["T_wc1"]), np.array(gt["T_wc2"])
    err = pose_match_errors(gt, pts1, pts2, used1, used2)
    nan = float("nan")
    out = {"verified_inliers": int(np.sum(err <= threshold_px)),
           "gt_consistent": float(np.mean(err <= threshold_px)) if len(err) else nan,
           "gt_error_px": float(err.mean()) if len(err) else nan,
           "gt_median_error_px": float(np.median(err)) if len(err) else nan}
    R_true, t_true = relative_pose(T1, T2)
    if np.linalg.norm(t_true) < MIN_BASELINE_M:
        return out  # no baseline: an essential matrix is undefined, so no pose is scored
    estimate = estimate_relative_pose(pts1, pts2, K1, K2)
    if estimate is None:
        return {**out, "rot_error_deg": nan, "trans_error_deg": nan, "pose_error_deg": nan, "pose_failed": True}
    r_err, t_err = pose_errors(*estimate, R_true, t_true)
    return {**out, "rot_error_deg": r_err, "trans_error_deg": t_err,
            "pose_error_deg": r_err if np.isnan(t_err) else max(r_err, t_err), "pose_failed": False}
