"""ORB (Rublee et al. 2011) through OpenCV."""

import cv2

from bench.registry import register
from matchers._opencv import VERIFY_CONF, OpenCVMatcher


@register("matcher", "orb")
class ORB(OpenCVMatcher):
    description = "OpenCV ORB, Hamming ratio test, fundamental-matrix RANSAC"
    default_conf = {"max_features": 2000, "scale_factor": 1.2, "n_levels": 8, "fast_threshold": 20, **VERIFY_CONF}
    norm = cv2.NORM_HAMMING

    def create(self):
        c = self.conf
        return cv2.ORB_create(
            nfeatures=int(c["max_features"]), scaleFactor=float(c["scale_factor"]),
            nlevels=int(c["n_levels"]), fastThreshold=int(c["fast_threshold"]),
        )
