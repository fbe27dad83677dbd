"""SIFT (Lowe 2004) through OpenCV."""

import cv2

from bench.registry import register
from matchers._opencv import VERIFY_CONF, OpenCVMatcher


@register("matcher", "sift")
class SIFT(OpenCVMatcher):
    description = "OpenCV SIFT, L2 ratio test, fundamental-matrix RANSAC"
    default_conf = {"max_features": 2000, "contrast_threshold": 0.04, "edge_threshold": 10.0, **VERIFY_CONF}

    def create(self):
        c = self.conf
        return cv2.SIFT_create(
            nfeatures=int(c["max_features"]), contrastThreshold=float(c["contrast_threshold"]),
            edgeThreshold=float(c["edge_threshold"]),
        )
