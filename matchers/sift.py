"""SIFT (Lowe 2004) through OpenCV."""

import cv2

from bench.config import Range
from bench.registry import register
from matchers._opencv import VERIFY_CONF, VERIFY_RANGES, OpenCVMatcher


@register("matcher", "sift")
class SIFT(OpenCVMatcher):
    description = "OpenCV SIFT, L2 ratio test, fundamental-matrix RANSAC"
    default_conf = {"max_features": 2000, "contrast_threshold": 0.04, "edge_threshold": 10.0, **VERIFY_CONF}
    conf_ranges = {"max_features": Range(0, note="0 keeps every feature"), "contrast_threshold": Range(0),
                   "edge_threshold": Range(0, low_open=True), **VERIFY_RANGES}
    memory_per_pixel = 240.0  # the scale-space pyramid: about 15 GB at 8000x8000

    def create(self):
        c = self.conf
        return cv2.SIFT_create(
            nfeatures=int(c["max_features"]), contrastThreshold=float(c["contrast_threshold"]),
            edgeThreshold=float(c["edge_threshold"]),
        )
