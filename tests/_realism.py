"""Matching measurements of the synthetic routes' realism checks (tests/test_synth.py).

Independent of the harness's matchers on purpose: OpenCV ORB (or SIFT), brute-force
matching with Lowe's ratio test, and a RANSAC fundamental matrix, on 8-bit images.
"""

from __future__ import annotations

import numpy as np

from bench.headroom import weight_grid

GRAY_WEIGHTS = np.array([0.299, 0.587, 0.114])


def gray(rgb: np.ndarray) -> np.ndarray:
    """ITU-R 601 luma of an (H, W, 3) uint8 image -> (H, W) uint8."""
    return np.clip(np.round(rgb.astype(np.float64) @ GRAY_WEIGHTS), 0, 255).astype(np.uint8)


def sumlog_pair(rgb1: np.ndarray, rgb2: np.ndarray, w) -> tuple[np.ndarray, np.ndarray]:
    """SumLog gray pair: y = sum_c w_c log(max(rgb_c, 1e-3)) on [0, 1] images, rescaled by
    the pair's joint mean / std with the 3-sigma clamp (seed Eq. 6). uint8 (H, W) each."""
    w = np.asarray(w, np.float64)
    y1 = np.log(np.maximum(rgb1.astype(np.float64) / 255.0, 1e-3)) @ w
    y2 = np.log(np.maximum(rgb2.astype(np.float64) / 255.0, 1e-3)) @ w
    both = np.concatenate([y1.ravel(), y2.ravel()])
    mu, sd = both.mean(), both.std() + 1e-12

    def q(y):
        return np.round((0.5 * np.clip((y - mu) / (3 * sd), -1, 1) + 0.5) * 255).astype(np.uint8)

    return q(y1), q(y2)


class Inliers:
    """Inlier count of a gray pair: detector 'orb' (nfeatures 2000) or 'sift'."""

    def __init__(self, detector: str = "orb", ransac_px: float = 1.0):
        import cv2

        self.cv2 = cv2
        if detector == "orb":
            self.det = cv2.ORB_create(nfeatures=2000)
            self.bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        elif detector == "sift":
            self.det = cv2.SIFT_create(nfeatures=2000)
            self.bf = cv2.BFMatcher(cv2.NORM_L2)
        else:
            raise ValueError(detector)
        self.ransac_px = ransac_px

    def __call__(self, g1: np.ndarray, g2: np.ndarray) -> int:
        cv2 = self.cv2
        k1, d1 = self.det.detectAndCompute(g1, None)
        k2, d2 = self.det.detectAndCompute(g2, None)
        if d1 is None or d2 is None or len(k1) < 8 or len(k2) < 8:
            return 0
        good = [m[0] for m in self.bf.knnMatch(d1, d2, k=2) if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
        if len(good) < 8:
            return 0
        p1 = np.float32([k1[m.queryIdx].pt for m in good])
        p2 = np.float32([k2[m.trainIdx].pt for m in good])
        cv2.setRNGSeed(0)
        _F, mask = cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, self.ransac_px, 0.999)
        return 0 if mask is None else int(mask.sum())


def mean_inliers(pairs, counter: Inliers, transform: str = "gray", w=None) -> float:
    """Mean inliers over ``pairs`` [(rgb_map, rgb_query), ...] for 'gray' or 'sumlog' (with w)."""
    vals = []
    for a, b in pairs:
        if transform == "gray":
            g1, g2 = gray(a), gray(b)
        else:
            g1, g2 = sumlog_pair(a, b, w)
        vals.append(counter(g1, g2))
    return float(np.mean(vals)) if vals else 0.0


def best_weights(pairs, counter: Inliers, grid: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Grid-search the constant SumLog weights maximising mean inliers over ``pairs``."""
    grid = weight_grid() if grid is None else grid
    scores = [mean_inliers(pairs, counter, "sumlog", w) for w in grid]
    i = int(np.argmax(scores))
    return grid[i], float(scores[i])
