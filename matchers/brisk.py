"""BRISK (Leutenegger et al. 2011) through OpenCV (cv2 in 4.x, cv2.xfeatures2d in 5.x)."""

import cv2

from bench.config import Range
from bench.registry import register
from matchers._opencv import VERIFY_CONF, VERIFY_RANGES, OpenCVMatcher, xfeatures_factory


@register("matcher", "brisk")
class BRISK(OpenCVMatcher):
    description = "OpenCV BRISK, Hamming ratio test, fundamental-matrix RANSAC"
    default_conf = {"threshold": 30, "octaves": 3, **VERIFY_CONF}
    conf_ranges = {"threshold": Range(0), "octaves": Range(0), **VERIFY_RANGES}
    memory_per_pixel = 20.0
    norm = cv2.NORM_HAMMING

    def create(self):
        return xfeatures_factory("BRISK")(thresh=int(self.conf["threshold"]), octaves=int(self.conf["octaves"]))
