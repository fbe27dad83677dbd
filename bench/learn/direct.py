"""Training through a differentiable front end: a smooth surrogate of its inlier count.

The real count of a front end is ``#{RANSAC inliers among ratio-test matches}``: a
step function of the image. The surrogate keeps its three parts and makes each smooth:

* **matching**: soft mutual nearest neighbours, the dual softmax
  ``P = softmax_rows(S / tau) * softmax_cols(S / tau)`` of descriptor similarities
  ``S = d1 d2^T`` (unit-norm descriptors). ``P_ij`` is near 1 only when ``j`` is ``i``'s
  clear nearest neighbour and the other way round (a mutual, ratio-passing match);
  rows and columns sum to at most 1, so the count cannot exceed ``min(N1, N2)``.
* **detection**: each match is weighted by ``w1_i w2_j`` with ``w = s / (s + s_half)``
  of the detection response ``s``: a keypoint near the detector's noise floor counts
  less, as it would be the first to disappear from the real front end.
* **verification**: instead of a RANSAC estimate, the ground-truth geometry scores
  each candidate with ``exp(-e_ij^2 / (2 sigma^2))``, ``e_ij`` the Sampson distance of
  ``(x1_i, x2_j)`` to the true fundamental matrix (pixels), or the transfer error under
  the true homography when the two views share their centre (a self pair, an identity
  ground truth).

``count = sum_ij P_ij w1_i w2_j g_ij``. Keypoint positions come from a non-maximum
suppression and carry no gradient; descriptors and responses do, and through them
the transform's parameters. Datasets with exact poses and intrinsics (the synthetic
routes) or homographies give the geometry; others cannot be trained this way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bench.config import ConfigError

#: Options of the surrogate (``bench train --objective direct``), with defaults.
SURROGATE_CONF: dict[str, Any] = {
    "temperature": 0.01,  # dual-softmax temperature on cosine similarity (RootSIFT cosines crowd near 1)
    "score_half": 0.005,  # detection response at which a keypoint counts half
    "sigma_px": 1.0,  # width of the geometric kernel, pixels (the RANSAC threshold's scale)
}


@dataclass(frozen=True)
class Geometry:
    """Ground-truth two-view geometry of a pair, in the pixels of the images used.

    ``kind`` ``"fundamental"`` (``x2^T F x1 = 0``) or ``"homography"`` (``x2 ~ H x1``);
    ``matrix`` ``(3, 3)``.
    """

    kind: str
    matrix: np.ndarray

    @classmethod
    def identity(cls) -> "Geometry":
        return cls("homography", np.eye(3))

    def swapped(self) -> "Geometry":
        """The geometry of the pair in the other order (image 2 first)."""
        m = self.matrix.T if self.kind == "fundamental" else np.linalg.inv(self.matrix)
        return Geometry(self.kind, m)


def geometry_from_poses(T_wc1: np.ndarray, T_wc2: np.ndarray, K: np.ndarray, min_baseline: float = 1e-3) -> Geometry:
    """Geometry of two views of one pinhole camera ``K`` ``(3, 3)`` at camera-to-world poses
    ``T_wc1``, ``T_wc2`` ``(4, 4)`` (OpenCV axes: x right, y down, z forward).

    ``F = K^-T [t]_x R K^-1`` with ``X2 = R X1 + t``; below ``min_baseline`` metres the
    epipolar geometry degenerates and the rotation homography ``K R K^-1`` is returned.
    """
    T21 = np.linalg.inv(T_wc2) @ T_wc1
    R, t = T21[:3, :3], T21[:3, 3]
    Kinv = np.linalg.inv(K)
    if np.linalg.norm(t) < min_baseline:
        return Geometry("homography", K @ R @ Kinv)
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    F = Kinv.T @ tx @ R @ Kinv
    return Geometry("fundamental", F / np.linalg.norm(F))


def pairwise_errors(xy1, xy2, geometry: Geometry):
    """``(N1, N2)`` pixel errors of every candidate match ``(xy1_i, xy2_j)``.

    Args:
        xy1: ``(N1, 2)``, xy2: ``(N2, 2)`` pixel coordinates (tensors).
        geometry: Sampson distance for a fundamental matrix, transfer error ``|H x1 - x2|``
            for a homography.
    """
    import torch

    M = torch.as_tensor(geometry.matrix, dtype=xy1.dtype, device=xy1.device)
    h1 = torch.cat([xy1, torch.ones_like(xy1[:, :1])], 1)  # (N1, 3)
    h2 = torch.cat([xy2, torch.ones_like(xy2[:, :1])], 1)  # (N2, 3)
    if geometry.kind == "homography":
        p = h1 @ M.T
        p = p[:, :2] / p[:, 2:3].clamp_min(1e-12)
        return torch.cdist(p, xy2)
    Fx1 = h1 @ M.T  # (N1, 3): epipolar lines in image 2
    Ftx2 = h2 @ M  # (N2, 3): epipolar lines in image 1
    algebraic = Fx1 @ h2.T  # (N1, N2): x2^T F x1
    denom = (Fx1[:, 0:1] ** 2 + Fx1[:, 1:2] ** 2) + (Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)[None, :]
    return algebraic.abs() / denom.clamp_min(1e-12).sqrt()


def soft_inlier_count(xy1, scores1, desc1, xy2, scores2, desc2, geometry: Geometry,
                      conf: dict[str, Any] | None = None):
    """Smooth surrogate of a front end's inlier count for one pair (see the module docstring).

    Args:
        xy1, xy2: ``(N1, 2)``, ``(N2, 2)`` keypoint pixels (no gradient needed).
        scores1, scores2: ``(N1,)``, ``(N2,)`` detection responses (>= 0).
        desc1, desc2: ``(N1, D)``, ``(N2, D)`` descriptors (normalised here).
        geometry: the pair's ground truth.
        conf: :data:`SURROGATE_CONF` overrides.

    Returns:
        A 0-d tensor in ``[0, min(N1, N2)]``; 0 (still part of the graph) when either
        image has no keypoint.
    """
    import torch
    import torch.nn.functional as F

    c = {**SURROGATE_CONF, **(conf or {})}
    if len(xy1) == 0 or len(xy2) == 0:
        return (desc1.sum() + desc2.sum() + scores1.sum() + scores2.sum()) * 0.0
    sim = F.normalize(desc1, dim=1) @ F.normalize(desc2, dim=1).T
    logits = sim / float(c["temperature"])
    P = torch.softmax(logits, dim=1) * torch.softmax(logits, dim=0)
    w1 = scores1.abs() / (scores1.abs() + float(c["score_half"]))
    w2 = scores2.abs() / (scores2.abs() + float(c["score_half"]))
    err = pairwise_errors(xy1.detach().to(sim.dtype), xy2.detach().to(sim.dtype), geometry)
    g = torch.exp(-0.5 * (err / float(c["sigma_px"])) ** 2)
    return (P * g * w1[:, None] * w2[None, :]).sum()


def soft_counts(matcher, gray1, gray2, geometries: list[Geometry], conf: dict[str, Any] | None = None):
    """``(B,)`` surrogate counts of a differentiable ``matcher`` on gray batches.

    Args:
        matcher: a front end with ``features(gray (B, 1, H, W)) -> [Features]`` (the kornia
            matchers); gradients flow from the counts to ``gray1`` and ``gray2``.
        gray1, gray2: ``(B, 1, H, W)`` in [0, 1].
        geometries: one :class:`Geometry` per pair (image 1 -> image 2).
    """
    import torch

    if not hasattr(matcher, "features"):
        raise ConfigError(f"matcher {matcher.name!r} has no differentiable features(); "
                          "--objective direct needs a differentiable front end (bench list shows which)")
    feats = matcher.features(torch.cat([gray1, gray2]))
    n = gray1.shape[0]
    return torch.stack([
        soft_inlier_count(f1.xy, f1.scores, f1.descriptors, f2.xy, f2.scores, f2.descriptors, geo, conf)
        for f1, f2, geo in zip(feats[:n], feats[n:], geometries)
    ])


# ----------------------------------------------------------------------------- ground truth of pairs


def read_intrinsics(path: Path) -> tuple[np.ndarray, tuple[int, int]]:
    """``(K (3, 3), (height, width))`` from ``fx fy cx cy width height`` (the routes layout)."""
    try:
        v = np.array(Path(path).read_text().split(), float)
    except FileNotFoundError:
        raise ConfigError(f"{path}: intrinsics file not found; expected 'fx fy cx cy width height'") from None
    except ValueError:
        raise ConfigError(f"{path}: cannot parse; expected 6 numbers 'fx fy cx cy width height'") from None
    if v.size != 6:
        raise ConfigError(f"{path}: {v.size} numbers; expected 6 'fx fy cx cy width height'")
    return np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]]), (int(v[5]), int(v[4]))


def pair_geometry(ds, pair, used_hw: tuple[int, int]) -> Geometry:
    """Ground truth of a :class:`~bench.datasets.Pair` in the pixels of images resized to ``used_hw``.

    Routes datasets: from the two frames' poses and the route's intrinsics. Pairs
    datasets: an ``identity`` or ``homography`` ground truth. Anything else is refused,
    naming what the dataset lacks.
    """
    from bench.metrics import read_homography, scaled_homography

    if getattr(pair, "map_condition", "") and getattr(ds, "intrinsics_pattern", None):
        route = pair.sequence
        K, native = read_intrinsics(ds.root / ds.intrinsics_pattern.format(route=route))
        S = np.diag([used_hw[1] / native[1], used_hw[0] / native[0], 1.0])
        T1 = ds.poses(route, pair.map_condition)[pair.map_index]
        T2 = ds.poses(route, pair.query_condition)[pair.query_index]
        return geometry_from_poses(T1, T2, S @ K)
    gt = pair.gt or {}
    if gt.get("type") == "identity":
        return Geometry.identity()
    if gt.get("type") == "homography":
        from bench.images import read_rgb

        # ground truth is in native pixels; the images are used at used_hw
        n1, n2 = read_rgb(pair.image1).shape[:2], read_rgb(pair.image2).shape[:2]
        return Geometry("homography", scaled_homography(read_homography(Path(gt["file"])), n1, used_hw, n2, used_hw))
    raise ConfigError(
        f"dataset {getattr(ds, 'name', '?')!r}, pair {pair.pair_id}: no ground-truth geometry for the direct objective "
        "(needs poses and [layout] intrinsics of a routes dataset, or an identity/homography gt); "
        "train with --objective proxy instead")
