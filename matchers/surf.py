"""SURF (Bay et al. 2008), only where OpenCV was built with the nonfree module.

PyPI's opencv-contrib wheels exclude SURF (it is patented), so on most machines this
matcher reports itself unavailable with the reason and the fix.
"""

import cv2

from bench.config import Range
from bench.registry import register
from matchers._opencv import VERIFY_CONF, VERIFY_RANGES, OpenCVMatcher

NONFREE_HELP = (
    "SURF is not in this OpenCV build ({version}): PyPI's opencv-contrib-python(-headless) wheels "
    "exclude the patented nonfree module. Build OpenCV with -DOPENCV_ENABLE_NONFREE=ON and "
    "opencv_contrib (e.g. `CMAKE_ARGS='-DOPENCV_ENABLE_NONFREE=ON' pip install --no-binary "
    "opencv-contrib-python opencv-contrib-python`), or use sift/orb/akaze/brisk."
)


@register("matcher", "surf")
class SURF(OpenCVMatcher):
    description = "OpenCV SURF (needs an OpenCV build with OPENCV_ENABLE_NONFREE)"
    default_conf = {"hessian_threshold": 100.0, "extended": False, **VERIFY_CONF}
    conf_ranges = {"hessian_threshold": Range(0), **VERIFY_RANGES}

    @classmethod
    def availability(cls):
        try:
            cv2.xfeatures2d.SURF_create()
        except (cv2.error, AttributeError):
            return NONFREE_HELP.format(version=cv2.__version__)
        return None

    def create(self):
        reason = self.availability()
        if reason:
            raise RuntimeError(reason)
        return cv2.xfeatures2d.SURF_create(
            hessianThreshold=float(self.conf["hessian_threshold"]), extended=bool(self.conf["extended"])
        )
