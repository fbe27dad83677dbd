"""BRISK (Leutenegger et al. 2011) through OpenCV (cv2 in 4.x, cv2.xfeatures2d in 5.x)."""

import cv2

from bench.registry import register
from matchers._opencv import VERIFY_CONF, OpenCVMatcher, xfeatures_factory


@register("matcher", "brisk")
class BRISK(OpenCVMatcher):
    description = "OpenCV BRISK, Hamming ratio test, fundamental-matrix RANSAC"
    default_conf = {"threshold": 30, "octaves": 3, **VERIFY_CONF}
    norm = cv2.NORM_HAMMING

    def create(self):
        return xfeatures_factory("BRISK")(thresh=int(self.conf["threshold"]), octaves=int(self.conf["octaves"]))
