"""Tiny fixtures for the proxy / learned-transform / training tests.

A cheap deterministic matcher (OpenCV ORB + cross-checked brute force + RANSAC
fundamental matrix) registered under a test-only name, so these tests do not
depend on the real matcher plugins, and a handful of small RGB pairs: a
textured scene and a shifted copy of it under a different illuminant colour.
"""

from __future__ import annotations

import cv2
import numpy as np

from bench.matching import Matcher, MatchResult
from bench.registry import register

H, W = 48, 64


@register("matcher", "test-orb-tiny")
class TinyORB(Matcher):
    description = "test-only ORB"
    default_conf = {"features": 150}

    def _match(self, img1, img2):
        cv2.setRNGSeed(self.seed)
        orb = cv2.ORB_create(self.conf["features"], edgeThreshold=8, patchSize=15, fastThreshold=5)
        k1, d1 = orb.detectAndCompute(img1, None)
        k2, d2 = orb.detectAndCompute(img2, None)
        if d1 is None or d2 is None or len(k1) < 8 or len(k2) < 8:
            return MatchResult.empty("too few features")
        m = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(d1, d2)
        if len(m) < 8:
            return MatchResult.empty("too few matches")
        p1 = np.float32([k1[x.queryIdx].pt for x in m])
        p2 = np.float32([k2[x.trainIdx].pt for x in m])
        _, mask = cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, 1.0, 0.99)
        mask = np.zeros(len(m), bool) if mask is None else mask.ravel().astype(bool)
        return MatchResult.from_point_matches(p1, p2, mask)


def scene(seed: int, h: int = H, w: int = W) -> np.ndarray:
    """``(h, w + 8, 3)`` float reflectance-like texture in (0, 1]."""
    rng = np.random.default_rng(seed)
    base = rng.random((h // 4, (w + 8) // 4, 3)).astype(np.float32)
    img = cv2.resize(base, (w + 8, h), interpolation=cv2.INTER_CUBIC)
    img += 0.15 * rng.random((h, w + 8, 3)).astype(np.float32)
    return np.clip(img, 0.02, 1.0)


def rgb_pairs(n: int = 6, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` uint8 RGB pairs ``(H, W, 3)``: shifted views under two illuminants."""
    out = []
    for i in range(n):
        s = scene(seed + i)
        a = s[:, :W] * np.array([1.0, 0.95, 0.9], np.float32)
        b = s[:, 3 : W + 3] * np.array([0.9, 0.6, 0.35], np.float32) * (0.5 + 0.1 * i)
        out.append(tuple((np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8) for x in (a, b)))
    return out
