"""AKAZE (Alcantarilla et al. 2013) through OpenCV (cv2 in 4.x, cv2.xfeatures2d in 5.x)."""

import cv2

from bench.config import Range
from bench.registry import register
from matchers._opencv import VERIFY_CONF, VERIFY_RANGES, OpenCVMatcher, xfeatures_factory


@register("matcher", "akaze")
class AKAZE(OpenCVMatcher):
    description = "OpenCV AKAZE (binary MLDB descriptor), Hamming ratio test, fundamental-matrix RANSAC"
    default_conf = {"threshold": 0.001, **VERIFY_CONF}
    conf_ranges = {"threshold": Range(0, low_open=True), **VERIFY_RANGES}
    memory_per_pixel = 110.0
    norm = cv2.NORM_HAMMING

    def create(self):
        return xfeatures_factory("AKAZE")(threshold=float(self.conf["threshold"]))
