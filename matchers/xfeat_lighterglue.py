"""XFeat keypoints and descriptors matched by LighterGlue, the smaller LightGlue the XFeat
authors trained for them (6 layers, one head, 96-D), both kornia's modules with their
published weights, then the shared seeded F-RANSAC.

LighterGlue's own settings are kornia's preset for ``"xfeat"``: no early stopping
(``depth_confidence`` -1) and point pruning at 0.95. Weights: ``bench weights fetch``.
"""

from __future__ import annotations

from typing import Any, ClassVar

from bench.config import Range
from bench.registry import register
from bench.weights import WeightFile
from matchers._lightglue import LIGHTGLUE_CONF, LIGHTGLUE_RANGES, LightGlueMatcher
from matchers.xfeat import (
    XFEAT_DETECTOR_CONF,
    XFEAT_DETECTOR_RANGES,
    XFEAT_LICENCE,
    XFEAT_MEMBER,
    XFEAT_WEIGHTS,
    XFEAT_WHEEL,
    build_xfeat,
    detect_xfeat,
)

LIGHTERGLUE_WEIGHTS = WeightFile(
    name="xfeat-lighterglue.pt", sha256="766102df37f11189efe5b0811d1f47c72b22629b79bfabfcfff9d2a2f84654b8",
    size=10820795, what="LighterGlue for XFeat", licence=XFEAT_LICENCE, package=XFEAT_WHEEL,
    member=XFEAT_MEMBER + "xfeat-lighterglue.pt")


@register("matcher", "xfeat-lighterglue")
class XFeatLighterGlue(LightGlueMatcher):
    description = "XFeat (learned detector-descriptor) + LighterGlue (learned matcher), F-RANSAC; pretrained weights"
    default_conf = {**LIGHTGLUE_CONF, **XFEAT_DETECTOR_CONF, "depth_confidence": -1.0, "width_confidence": 0.95}
    conf_ranges = {**LIGHTGLUE_RANGES, **XFEAT_DETECTOR_RANGES,
                   "depth_confidence": Range(-1, 1, note="-1 disables early stopping, LighterGlue's setting")}
    features_kind = "xfeat"
    kornia_modules: ClassVar[tuple[str, ...]] = ("XFeat", "LightGlue")
    weights = (XFEAT_WEIGHTS, LIGHTERGLUE_WEIGHTS)
    # one worker's peak at 192x640 was 532 MiB (bench perf, 2026-12-25): this, over the pool's base
    memory_per_pixel = 1100.0

    def build_detector(self, state: dict[str, Any]) -> Any:
        return build_xfeat(state, self.conf)

    def detect(self, batch: Any) -> list[tuple[Any, Any, Any]]:
        return detect_xfeat(self.detector, batch, self.conf)
