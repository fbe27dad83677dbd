"""A fast differentiable front end: single-scale keypoints and an upright SIFT-like
descriptor sampled from dense gradient histograms, batched, no weights.

Why it exists: training a transform through ``kornia-sift`` costs seconds per pair on a
CPU, and its time goes to per-keypoint work. ``python -m bench perf --differentiable
--matcher kornia-sift --pairs 2 --repeat 1 --threads 1`` (192x640 synth pairs, about 1,100
keypoints per image, a loaded 2-core machine) gave 6.9 s forward and 21.1 s forward +
backward per pair; of the forward, the 41x41 ``SIFTDescriptor`` on every patch took 50 %,
cutting the patches out (``LAFDescriptor``) 23 %, the orientation patches 11 %, the
pyramid's non-maximum suppression 9 %, the DoG of every level 4 %, matching and RANSAC
1 %. kornia's own ``DenseSIFTDescriptor`` (128 channels at every pixel) is no way out:
3 s forward and 7 s backward on one such pair.

What this front end does instead, all as whole-image tensor operations:

* **detection**: the square root of the scale-normalised determinant of the Hessian of
  the image blurred at ``sigma``, ``nms_size`` non-maximum suppression by max pooling, a
  border that keeps every descriptor inside the image, the ``max_features`` strongest
  per image above ``score_threshold``; positions get a quadratic sub-pixel step (no
  gradient).
* **description**: the gradient of the same blurred image is split into 8 orientation
  channels (its magnitude times the 4th power of the cosine to each of 8 directions, 0
  beyond 90 degrees), pooled at half resolution by a Gaussian of half a cell's width; a
  keypoint's descriptor samples these 8 maps at a 4x4 grid of ``cell_size``-pixel cells
  around it (``grid_sample``, bilinear), Gaussian-weighted over the window like SIFT's,
  then normalised, clipped at 0.2 and made RootSIFT. The cost is one pass over the image
  whatever the number of keypoints, plus 16 samples per keypoint.

It is upright (no orientation) and single-scale: made for street sequences without
in-plane rotation or large scale change (the synthetic routes, HPatches viewpoint pairs
of moderate change), not as a general SIFT. Matching (``match_snn``) and the OpenCV
F-RANSAC are the shared ones of :mod:`matchers._kornia`. Responses and descriptors are
differentiable in the image; keypoint positions are not (as for the other kornia
front ends). README ("A front end fast enough to train through on a CPU") has its
measured speed, inliers and surrogate fidelity.
"""

from __future__ import annotations

import math

from bench.config import Range
from bench.registry import register
from matchers._kornia import KORNIA_CONF, KorniaMatcher
from matchers._opencv import VERIFY_CHOICES


def build_dense_sift(max_features: int, sigma: float, nms_size: int, cell_size: float, score_threshold: float):
    """The detector + descriptor module (``LocalFeature`` contract of :class:`KorniaMatcher`)."""
    import torch
    import torch.nn.functional as F
    from kornia.feature import laf_from_center_scale_ori
    from kornia.filters import get_gaussian_kernel1d

    def band(n: int, s: float, like):
        """``(n, n)`` matrix of a 1-D Gaussian blur with zero padding: ``x @ band`` blurs rows."""
        radius = max(1, math.ceil(3 * s))
        k = get_gaussian_kernel1d(2 * radius + 1, s).to(like).flatten()
        offset = torch.arange(n, device=like.device)[:, None] - torch.arange(n, device=like.device)[None, :]
        return torch.where(offset.abs() <= radius, k[(offset + radius).clamp(0, 2 * radius)], torch.zeros((), dtype=like.dtype, device=like.device))

    def blur(x, s: float):
        """Separable Gaussian of each channel as two matrix products with banded matrices:
        on a CPU these (and their backward) are several times faster than a one-channel
        convolution, kornia's ``filter2d`` included."""
        H, W = x.shape[-2:]
        return band(H, s, x) @ (x @ band(W, s, x))

    def central(x):
        """``d/dx``, ``d/dy`` by central differences (zero at the border)."""
        dx = F.pad((x[..., :, 2:] - x[..., :, :-2]) * 0.5, (1, 1, 0, 0))
        dy = F.pad((x[..., 2:, :] - x[..., :-2, :]) * 0.5, (0, 0, 1, 1))
        return dx, dy

    border = math.ceil(2.5 * cell_size) + 2  # keeps every descriptor cell inside the image

    class ImageGradient(torch.nn.Module):
        """``(dx, dy)`` of the image blurred at ``sigma``, each ``(B, 1, H, W)``: the
        detector's Hessian is taken from it and the descriptor's histograms made of it."""

        def forward(self, gray):
            return central(blur(gray, sigma))

    class HessianKeypoints(torch.nn.Module):
        """``(B, N, 2)`` keypoints (detached) and ``(B, N)`` responses (0 = empty slot)."""

        def forward(self, gradient):
            dx, dy = gradient
            dxx, dxy = central(dx)
            dyy = central(dy)[1]
            # square root of the scale-normalised determinant of the Hessian: the geometric
            # mean of the two principal curvatures, in intensity units like a DoG (the
            # surrogate's score_half is on that scale); saddles (det < 0) are no blobs
            resp = ((dxx * dyy - dxy * dxy).clamp(min=0) + 1e-12).sqrt() * sigma ** 2
            H, W = resp.shape[-2:]
            r = resp.detach()
            peak = F.max_pool2d(r, nms_size, stride=1, padding=nms_size // 2) == r
            b = border
            inside = torch.zeros_like(peak)
            inside[..., b:H - b, b:W - b] = True
            masked = torch.where(peak & inside & (r > score_threshold), r, torch.zeros_like(r)).flatten(1)
            top, idx = masked.topk(min(max_features, H * W), dim=1)
            ys, xs = (idx // W), (idx % W)
            # quadratic sub-pixel step on the 3x3 neighbourhood (positions carry no gradient)
            flat = r.flatten(1)

            def at(oy: int, ox: int):
                return flat.gather(1, ((ys + oy).clamp(0, H - 1) * W + (xs + ox).clamp(0, W - 1)))

            c = at(0, 0)
            cxx, cyy = at(0, 1) - 2 * c + at(0, -1), at(1, 0) - 2 * c + at(-1, 0)
            sx = torch.where(cxx < 0, -0.5 * (at(0, 1) - at(0, -1)) / cxx.clamp(max=-1e-12), torch.zeros_like(c))
            sy = torch.where(cyy < 0, -0.5 * (at(1, 0) - at(-1, 0)) / cyy.clamp(max=-1e-12), torch.zeros_like(c))
            xy = torch.stack([xs + sx.clamp(-0.5, 0.5), ys + sy.clamp(-0.5, 0.5)], -1).to(dx.dtype)
            scores = resp.flatten(1).gather(1, idx) * (top > 0)
            return xy, scores

    class OrientationHistograms(torch.nn.Module):
        """``(B, 8, H/2, W/2)``: gradient magnitude in 8 orientation channels, pooled over a cell."""

        def __init__(self) -> None:
            super().__init__()
            angles = torch.arange(8, dtype=torch.float32) * (2 * math.pi / 8)
            self.register_buffer("directions", torch.stack([angles.cos(), angles.sin()], 1))  # (8, 2)

        def forward(self, gradient):
            dx, dy = gradient
            squared = dx * dx + dy * dy + 1e-10
            projection = torch.einsum("bchw,kc->bkhw", torch.cat([dx, dy], 1), self.directions).clamp(min=0)
            # magnitude * cos^4 of the angle to each direction: an angular bin about 65 degrees
            # wide at half height, SIFT's 45-degree bins with linear interpolation being 45
            p2 = projection * projection
            hist = p2 * p2 / (squared * squared.sqrt())  # (B, 8, H, W)
            # Each cell pools its orientation channels with a Gaussian of half a cell's width
            # (SIFT's bilinear spatial bins have that spread). The blur is done at half
            # resolution: it is four times cheaper there and removes what the halving aliases.
            pooled = blur(F.avg_pool2d(hist, 2), 0.25 * cell_size)  # (B, 8, H/2, W/2)
            return pooled

    class CellSampler(torch.nn.Module):
        """``(B, N, 128)`` RootSIFT-like descriptors: the pooled histograms at a 4x4 grid of
        cells around each keypoint ``xy`` ``(B, N, 2)``."""

        def __init__(self) -> None:
            super().__init__()
            centres = (torch.arange(4, dtype=torch.float32) - 1.5) * cell_size
            oy, ox = torch.meshgrid(centres, centres, indexing="ij")
            self.register_buffer("offsets", torch.stack([ox.flatten(), oy.flatten()], 1))  # (16, 2), x fastest
            centres = torch.arange(4, dtype=torch.float32) - 1.5
            cy, cx = torch.meshgrid(centres, centres, indexing="ij")
            # SIFT's window: a Gaussian of half the descriptor's width
            self.register_buffer("window", torch.exp(-(cx ** 2 + cy ** 2) / 8).view(1, 1, 1, 16))

        def forward(self, pooled, xy):
            h, w = pooled.shape[-2:]
            points = (xy[:, :, None, :] + self.offsets + 0.5) / 2 - 0.5  # (B, N, 16, 2), half-resolution pixels
            scale = torch.tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=pooled.dtype, device=pooled.device)
            cells = F.grid_sample(pooled, points * scale - 1, mode="bilinear", align_corners=True)  # (B, 8, N, 16)
            d = (cells * self.window).permute(0, 2, 3, 1).flatten(2)  # (B, N, 128): cell-major, 8 orientations each
            d = F.normalize(d, dim=2, eps=1e-8).clamp(max=0.2)
            d = F.normalize(d, p=1, dim=2, eps=1e-8)
            return d.clamp(min=0).add(1e-12).sqrt()

    class DenseSIFT(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.border = border
            self.image_gradient = ImageGradient()
            self.detect = HessianKeypoints()
            self.histograms = OrientationHistograms()
            self.sample = CellSampler()

        def describe(self, gradient, xy):
            """``(B, N, 128)`` descriptors at ``xy`` from the image gradient ``(dx, dy)``."""
            return self.sample(self.histograms(gradient), xy)

        def forward(self, gray):
            gradient = self.image_gradient(gray)
            xy, scores = self.detect(gradient)
            descriptors = self.describe(gradient, xy)
            scale = torch.full(xy.shape[:2] + (1, 1), 4.0 * cell_size, dtype=gray.dtype, device=gray.device)
            lafs = laf_from_center_scale_ori(xy, scale, torch.zeros_like(scale[..., 0]))
            # empty slots: zero frame, zero response (laf_is_filled drops them)
            lafs = lafs * (scores.detach() != 0)[..., None, None]
            return lafs, scores, descriptors

    return DenseSIFT()


@register("matcher", "kornia-dense-sift")
class KorniaDenseSIFT(KorniaMatcher):
    description = ("fast differentiable: single-scale Hessian keypoints + upright RootSIFT-like descriptor from dense "
                   "gradient histograms (no weights), ratio matching, F-RANSAC")
    default_conf = {"max_features": 2000, "sigma": 1.6, "nms_size": 5, "cell_size": 5.0, "score_threshold": 1e-3,
                    **KORNIA_CONF}
    conf_ranges = {"max_features": Range(1), "sigma": Range(0.5, 8), "nms_size": Range(3, 31),
                   "cell_size": Range(1, 16), "score_threshold": Range(0)}
    conf_choices = VERIFY_CHOICES

    def __init__(self, seed: int = 0, **conf) -> None:
        super().__init__(seed=seed, **conf)
        if int(self.conf["nms_size"]) % 2 == 0:
            raise ValueError(f"matcher 'kornia-dense-sift': nms_size must be odd, got {self.conf['nms_size']}")

    def build(self):
        c = self.conf
        return build_dense_sift(int(c["max_features"]), float(c["sigma"]), int(c["nms_size"]), float(c["cell_size"]),
                                float(c["score_threshold"]))
