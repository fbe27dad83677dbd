"""SIFT through kornia (``kornia.feature.SIFTFeature``): differentiable, CUDA when present.

``detector = "multi-resolution"`` (default) is kornia's ``SIFTFeature``: the magnitude
of one DoG per level of an image pyramid, 15-pixel non-maximum suppression, one
orientation, RootSIFT on 41x41 patches; it takes one image per call.
``"scale-space"`` is ``SIFTFeatureScaleSpace``: Lowe's DoG scale-space extrema with
sub-pixel refinement and 6-sigma frames, batched. Neither applies OpenCV's contrast and
edge rejection, so the two detectors and OpenCV's pick different blobs.
"""

from __future__ import annotations

from bench.registry import register
from matchers._kornia import KORNIA_CONF, KorniaMatcher

DETECTORS = ("multi-resolution", "scale-space")


@register("matcher", "kornia-sift")
class KorniaSIFT(KorniaMatcher):
    description = "kornia SIFTFeature (DoG, orientation, RootSIFT), kornia ratio matching, F-RANSAC; CUDA when present"
    default_conf = {
        "max_features": 2000, "detector": "multi-resolution", "rootsift": True, "upright": False,
        "descriptor_backend": "patch", "score_threshold": 0.0, **KORNIA_CONF,
    }

    def build(self):
        import kornia.feature as KF

        c = self.conf
        if c["detector"] not in DETECTORS:
            raise ValueError(f"matcher 'kornia-sift': detector {c['detector']!r} unknown; choose one of {DETECTORS}")
        common = {"num_features": int(c["max_features"]), "upright": bool(c["upright"]), "rootsift": bool(c["rootsift"]),
                  "device": self.device, "descriptor_backend": str(c["descriptor_backend"])}
        if c["detector"] == "scale-space":
            if float(c["score_threshold"]):
                raise ValueError("matcher 'kornia-sift': score_threshold applies to detector='multi-resolution' only")
            return KF.SIFTFeatureScaleSpace(**common)
        self.batched_extract = False  # SIFTFeature takes one image per call
        return KF.SIFTFeature(score_threshold=float(c["score_threshold"]), **common)
