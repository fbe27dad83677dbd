"""ORB (Rublee et al. 2011) through OpenCV."""

import cv2

from bench.config import Range
from bench.registry import register
from matchers._opencv import VERIFY_CONF, VERIFY_RANGES, OpenCVMatcher


@register("matcher", "orb")
class ORB(OpenCVMatcher):
    description = "OpenCV ORB, Hamming ratio test, fundamental-matrix RANSAC"
    default_conf = {"max_features": 2000, "scale_factor": 1.2, "n_levels": 8, "fast_threshold": 20, **VERIFY_CONF}
    conf_ranges = {"max_features": Range(1), "scale_factor": Range(1, low_open=True), "n_levels": Range(1),
                   "fast_threshold": Range(0), **VERIFY_RANGES}
    memory_per_pixel = 16.0
    norm = cv2.NORM_HAMMING

    def create(self):
        c = self.conf
        return cv2.ORB_create(
            nfeatures=int(c["max_features"]), scaleFactor=float(c["scale_factor"]),
            nlevels=int(c["n_levels"]), fastThreshold=int(c["fast_threshold"]),
        )
