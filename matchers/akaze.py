"""AKAZE (Alcantarilla et al. 2013) through OpenCV (cv2 in 4.x, cv2.xfeatures2d in 5.x)."""

import cv2

from bench.registry import register
from matchers._opencv import VERIFY_CONF, OpenCVMatcher, xfeatures_factory


@register("matcher", "akaze")
class AKAZE(OpenCVMatcher):
    description = "OpenCV AKAZE (binary MLDB descriptor), Hamming ratio test, fundamental-matrix RANSAC"
    default_conf = {"threshold": 0.001, **VERIFY_CONF}
    norm = cv2.NORM_HAMMING

    def create(self):
        return xfeatures_factory("AKAZE")(threshold=float(self.conf["threshold"]))
