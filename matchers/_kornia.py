"""Shared machinery of the kornia front ends: a kornia ``LocalFeature`` module on gray
tensors, kornia descriptor matching (``match_snn`` / ``match_smnn``), then the shared
OpenCV fundamental-matrix RANSAC of :mod:`matchers._opencv`.

Why the OpenCV verifier and not ``kornia.geometry.RANSAC``: every other front end is
verified by ``cv2.findFundamentalMat`` with the same threshold, confidence, iteration
cap and seeded RNG, so two front ends' inlier counts differ only by what they detect,
describe and match. kornia's RANSAC scores a different error (its own sampler, MSAC
scoring and local optimisation), which changes the counts for the same matches, and it
estimates one model per call, so it would not batch over pairs either.

Detection, description and matching run on ``device`` (CUDA when torch sees one and
``device = "auto"``), :meth:`KorniaMatcher.match_batch` stacks several pairs into one
batch; RANSAC runs on the CPU (a few hundred matches per pair).

:meth:`KorniaMatcher.features` is differentiable: descriptors and detection responses
carry gradients back to the input image (keypoint positions come out of a non-maximum
suppression and do not). That is what training a transform through the front end uses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from bench.matching import DifferentiableMatcher, MatchResult
from bench.plugins import resolve_device
from matchers._opencv import VERIFY_CHOICES, VERIFY_CONF, fundamental_inliers

KORNIA_CONF: dict[str, Any] = {
    "device": "auto",  # "auto" (CUDA when present, else CPU), "cpu", "cuda", "cuda:1", ...
    "batch_size": 8,  # pairs per batch in match_batch
    "ratio": 0.8,  # second-nearest-neighbour ratio (kornia match_snn); 1 keeps every nearest neighbour
    "mutual": False,  # also require mutual nearest neighbours (kornia match_smnn)
    **{k: v for k, v in VERIFY_CONF.items() if k.startswith("ransac_") or k in ("confidence", "max_iters")},
}


@dataclass
class Features:
    """Features of one image, as tensors on the matcher's device.

    Attributes:
        xy: ``(N, 2)`` keypoint centres ``(x, y)`` in pixels (no gradient).
        scores: ``(N,)`` detection responses (differentiable in the image).
        descriptors: ``(N, D)`` descriptors (differentiable in the image).
    """

    xy: Any
    scores: Any
    descriptors: Any

    def __len__(self) -> int:
        return int(self.xy.shape[0])


def gray_tensor(images: Sequence[np.ndarray], device) -> Any:
    """Stack ``(H, W)`` uint8 images into a ``(B, 1, H, W)`` float tensor in [0, 1] on ``device``."""
    import torch

    batch = torch.from_numpy(np.stack(images)).to(device)
    return batch.unsqueeze(1).float().div_(255.0)


class KorniaMatcher(DifferentiableMatcher):
    """Base of the kornia front ends; subclasses implement :meth:`build`.

    ``build`` returns a kornia ``LocalFeature``-like module: ``module(gray)`` with
    ``gray`` ``(B, 1, H, W)`` returns ``(lafs (B, N, 2, 3), responses (B, N),
    descriptors (B, N, D))`` with unfilled slots zero. ``batched_extract = False`` for a
    module that takes one image per call (kornia's ``SIFTFeature``).
    """

    input_kind = "gray uint8 (H, W); gray float (B, 1, H, W) in [0, 1] through features()"
    min_size = (32, 32)
    memory_per_pixel = 350.0  # peak of a pair at 192x640 on the CPU, both kornia front ends
    conf_choices = VERIFY_CHOICES
    batched_extract: ClassVar[bool] = True

    @classmethod
    def availability(cls) -> str | None:
        try:
            import kornia.feature  # noqa: F401
        except ImportError as exc:
            return f"kornia cannot be imported ({exc}); pip install 'kornia>=0.7'"
        return None

    def __init__(self, seed: int = 0, **conf: Any) -> None:
        super().__init__(seed=seed, **conf)
        if not 0 < float(self.conf["ratio"]) <= 1:
            raise ValueError(f"matcher {self.name!r}: ratio must be in (0, 1], got {self.conf['ratio']}")
        if int(self.conf["batch_size"]) < 1:
            raise ValueError(f"matcher {self.name!r}: batch_size must be >= 1, got {self.conf['batch_size']}")
        self.device = resolve_device(str(self.conf["device"]))
        self.module = self.build().to(self.device).eval()
        # The front end is fixed; gradients are wanted only with respect to its input.
        for p in self.module.parameters():
            p.requires_grad_(False)

    def build(self) -> Any:
        raise NotImplementedError

    # -- differentiable part --------------------------------------------------------

    def features(self, gray) -> list[Features]:
        """Detect and describe a batch of gray images.

        Args:
            gray: ``(B, 1, H, W)`` float in [0, 1], on :attr:`device`; may require grad.

        Returns:
            ``B`` :class:`Features`, padding slots removed (a featureless image has 0).
        """
        from kornia.feature import get_laf_center, laf_is_filled

        if gray.ndim != 4 or gray.shape[1] != 1:
            raise ValueError(f"matcher {self.name!r}: features() takes (B, 1, H, W) gray tensors, got {tuple(gray.shape)}")
        chunks = [gray] if self.batched_extract else [gray[i:i + 1] for i in range(gray.shape[0])]
        out = []
        for chunk in chunks:
            lafs, responses, descriptors = self.module(chunk)
            # Detectors pad with zero frames, and a flat image yields zero responses.
            keep = laf_is_filled(lafs) & (responses.detach().abs() > 0)
            centres = get_laf_center(lafs).detach()
            out += [Features(centres[b][keep[b]], responses[b][keep[b]], descriptors[b][keep[b]])
                    for b in range(chunk.shape[0])]
        return out

    # -- matching and verification ------------------------------------------------------

    def descriptor_matches(self, f1: Features, f2: Features) -> np.ndarray:
        """``(M, 2)`` int64 index pairs of descriptor matches, sorted by image-1 index."""
        from kornia.feature import match_smnn, match_snn

        if len(f1) < 2 or len(f2) < 2:
            return np.zeros((0, 2), np.int64)
        ratio = float(self.conf["ratio"])
        fn = match_smnn if self.conf["mutual"] else match_snn
        _, idx = fn(f1.descriptors.detach(), f2.descriptors.detach(), ratio)
        idx = idx.cpu().numpy().astype(np.int64).reshape(-1, 2)
        return idx[np.argsort(idx[:, 0], kind="stable")]

    def verify(self, f1: Features, f2: Features) -> MatchResult:
        """Match two images' features and verify the matches (the per-pair step)."""
        xy1 = f1.xy.cpu().numpy().astype(np.float32).reshape(-1, 2)
        xy2 = f2.xy.cpu().numpy().astype(np.float32).reshape(-1, 2)
        matches = self.descriptor_matches(f1, f2)
        mask, F = fundamental_inliers(xy1[matches[:, 0]], xy2[matches[:, 1]], self.conf, self.seed)
        return MatchResult(xy1, xy2, matches, mask, F, {"keypoints": (len(f1), len(f2)), "device": str(self.device)})

    def _match(self, img1: np.ndarray, img2: np.ndarray) -> MatchResult:
        return self._match_checked([(img1, img2)])[0]

    # The per-image split (bench's feature cache): one image per call, no batching.
    def _extract(self, img: np.ndarray) -> Features:
        import torch

        with torch.no_grad():
            return self.features(gray_tensor([img], self.device))[0]

    def _match_features(self, features1: Features, features2: Features) -> MatchResult:
        return self.verify(features1, features2)

    def match_batch(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[MatchResult]:
        """:meth:`match` for many pairs, ``batch_size`` pairs per batch on :attr:`device`.

        Gives the same results as calling :meth:`match` on each pair (pairs of different
        sizes are batched separately).
        """
        results: list[MatchResult | None] = [None] * len(pairs)
        todo: dict[tuple[int, int], list[int]] = {}
        for i, (a, b) in enumerate(pairs):
            results[i] = self.check_pair(a, b)
            if results[i] is None:
                todo.setdefault(a.shape, []).append(i)
        step = int(self.conf["batch_size"])
        for idx in todo.values():
            for start in range(0, len(idx), step):
                chunk = idx[start:start + step]
                for i, r in zip(chunk, self._match_checked([pairs[i] for i in chunk])):
                    results[i] = r
        return results  # type: ignore[return-value]

    def _match_checked(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[MatchResult]:
        import torch

        n = len(pairs)
        with torch.no_grad():
            feats = self.features(gray_tensor([a for a, _ in pairs] + [b for _, b in pairs], self.device))
        return [self.verify(feats[k], feats[n + k]) for k in range(n)]
