"""Hessian (or GFTT / Harris) scale-space blobs with kornia's SIFT descriptor: weight-free,
differentiable, batched, CUDA when present.

kornia's ``ScaleSpaceDetector`` evaluates ``response`` on a Gaussian scale pyramid
(``ScalePyramid(3, 1.6, 15)``), keeps 3-D maxima with quadratic sub-pixel refinement,
frames of ``mr_size`` times the blob scale, one dominant orientation (``LAFOrienter``),
then ``SIFTDescriptor`` on 41x41 patches (RootSIFT by default).
"""

from __future__ import annotations

from bench.registry import register
from matchers._kornia import KORNIA_CONF, KorniaMatcher

RESPONSES = ("hessian", "gftt", "harris")


@register("matcher", "kornia-hessian")
class KorniaHessian(KorniaMatcher):
    description = "kornia Hessian scale-space blobs + SIFT descriptor (no weights), ratio matching, F-RANSAC; CUDA when present"
    default_conf = {"max_features": 2000, "response": "hessian", "mr_size": 6.0, "rootsift": True,
                    "upright": False, **KORNIA_CONF}

    def build(self):
        import kornia.feature as KF

        c = self.conf
        responses = {"hessian": KF.BlobHessian, "gftt": KF.CornerGFTT, "harris": lambda: KF.CornerHarris(0.04)}
        if c["response"] not in responses:
            raise ValueError(f"matcher 'kornia-hessian': response {c['response']!r} unknown; choose one of {RESPONSES}")
        detector = KF.ScaleSpaceDetector(
            int(c["max_features"]), mr_size=float(c["mr_size"]), resp_module=responses[c["response"]](),
            ori_module=KF.PassLAF() if c["upright"] else KF.LAFOrienter(19),
        )
        descriptor = KF.LAFDescriptor(KF.SIFTDescriptor(41, rootsift=bool(c["rootsift"])), patch_size=41)
        return KF.LocalFeature(detector, descriptor)
