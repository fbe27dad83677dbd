"""Shared machinery of the OpenCV front ends: detect + describe, brute-force match with a
ratio test or cross-check, then fundamental-matrix RANSAC through ``cv2.findFundamentalMat``.

Each concrete matcher (``orb.py``, ``sift.py``, ...) only says how to build its feature
object and which descriptor norm it uses.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from bench.config import Range
from bench.matching import Matcher, MatchResult

FM_METHODS = {
    "RANSAC": cv2.FM_RANSAC,
    "LMEDS": cv2.FM_LMEDS,
    **{name: getattr(cv2, name) for name in dir(cv2) if name.startswith("USAC_")},
}

VERIFY_CONF: dict[str, Any] = {
    "ratio": 0.8,  # Lowe ratio test; 0 disables it
    "cross_check": False,  # mutual nearest neighbours (used when ratio == 0)
    "ransac_method": "RANSAC",  # or USAC_MAGSAC, USAC_DEFAULT, LMEDS, ...
    "ransac_threshold": 1.0,  # pixels, point-to-epipolar-line distance
    "confidence": 0.999,
    "max_iters": 2000,
}
#: Checked when a matcher is built: an unknown method would otherwise fail every pair.
VERIFY_CHOICES: dict[str, tuple] = {"ransac_method": tuple(sorted(FM_METHODS))}
VERIFY_RANGES: dict[str, Range] = {
    "ratio": Range(0, 1, high_open=True, note="0 disables the ratio test"),
    "ransac_threshold": Range(0, low_open=True),
    "confidence": Range(0, 1, low_open=True, high_open=True),
    "max_iters": Range(1),
}


def xfeatures_factory(name: str) -> Callable[..., Any]:
    """``cv2.<name>_create``; OpenCV 5 moved some (AKAZE, BRISK) to ``cv2.xfeatures2d``."""
    for module in (cv2, getattr(cv2, "xfeatures2d", None)):
        fn = getattr(module, f"{name}_create", None) if module is not None else None
        if fn is not None:
            return fn
    raise RuntimeError(
        f"this OpenCV build ({cv2.__version__}) has no {name}_create in cv2 or cv2.xfeatures2d; "
        "install opencv-contrib-python-headless"
    )


def match_descriptors(d1: np.ndarray, d2: np.ndarray, norm: int, ratio: float, cross_check: bool) -> np.ndarray:
    """``(M, 2)`` index pairs of descriptor matches, sorted by query index."""
    if d1 is None or d2 is None or len(d1) < 2 or len(d2) < 2:
        return np.zeros((0, 2), np.int64)
    if ratio and ratio > 0:
        knn = cv2.BFMatcher(norm).knnMatch(d1, d2, k=2)
        pairs = [(m.queryIdx, m.trainIdx) for m, n in (p for p in knn if len(p) == 2) if m.distance < ratio * n.distance]
    else:
        pairs = [(m.queryIdx, m.trainIdx) for m in cv2.BFMatcher(norm, crossCheck=bool(cross_check)).match(d1, d2)]
    return np.array(sorted(pairs), np.int64).reshape(-1, 2)


def fundamental_inliers(pts1: np.ndarray, pts2: np.ndarray, conf: dict, seed: int) -> tuple[np.ndarray, np.ndarray | None]:
    """RANSAC inlier mask ``(M,)`` and F ``(3, 3)`` (None when fewer than 8 matches or no model)."""
    n = len(pts1)
    if n < 8:
        return np.zeros(n, bool), None
    method = conf["ransac_method"]
    if method not in FM_METHODS:
        raise ValueError(f"ransac_method {method!r} unknown; choose one of {sorted(FM_METHODS)}")
    cv2.setRNGSeed(int(seed))  # OpenCV's RANSAC draws from its global RNG
    F, mask = cv2.findFundamentalMat(
        pts1, pts2, FM_METHODS[method], float(conf["ransac_threshold"]), float(conf["confidence"]), int(conf["max_iters"])
    )
    if F is None or mask is None:
        return np.zeros(n, bool), None
    return mask.ravel().astype(bool), F[:3]


class OpenCVMatcher(Matcher):
    """Base of the OpenCV front ends; subclasses implement :meth:`create` and set ``norm``."""

    norm: int = cv2.NORM_L2
    min_size = (32, 32)
    conf_choices = VERIFY_CHOICES

    def __init__(self, seed: int = 0, **conf: Any) -> None:
        super().__init__(seed=seed, **conf)
        self._features = self.create()

    def create(self) -> Any:
        raise NotImplementedError

    def bare_match(self, gray1: np.ndarray, gray2: np.ndarray) -> int:
        """Perf hook (``bench perf``): the inlier count from bare OpenCV calls (detect,
        brute-force ratio test, ``findFundamentalMat``), no harness and no MatchResult:
        the baseline the harness overhead is measured against."""
        kp1, d1 = self._features.detectAndCompute(gray1, None)
        kp2, d2 = self._features.detectAndCompute(gray2, None)
        if d1 is None or d2 is None or len(d1) < 2 or len(d2) < 2:
            return 0
        knn = cv2.BFMatcher(self.norm).knnMatch(d1, d2, k=2)
        good = [m for m, n in (p for p in knn if len(p) == 2) if m.distance < self.conf["ratio"] * n.distance]
        if len(good) < 8:
            return 0
        p1 = np.float32([kp1[m.queryIdx].pt for m in good])
        p2 = np.float32([kp2[m.trainIdx].pt for m in good])
        cv2.setRNGSeed(0)
        _, mask = cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, self.conf["ransac_threshold"],
                                         self.conf["confidence"], self.conf["max_iters"])
        return int(mask.sum()) if mask is not None else 0

    def _extract(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Keypoints ``(N, 2)`` float32 ``(x, y)`` and descriptors ``(N, D)`` (None if none)."""
        kps, desc = self._features.detectAndCompute(img, None)
        return np.array([k.pt for k in kps], np.float32).reshape(-1, 2), desc

    def _match_features(self, features1, features2) -> MatchResult:
        (xy1, d1), (xy2, d2) = features1, features2
        matches = match_descriptors(d1, d2, self.norm, self.conf["ratio"], self.conf["cross_check"])
        mask, F = fundamental_inliers(xy1[matches[:, 0]], xy2[matches[:, 1]], self.conf, self.seed)
        return MatchResult(xy1, xy2, matches, mask, F, {"keypoints": (len(xy1), len(xy2))})
