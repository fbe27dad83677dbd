"""Shared machinery of the learned front ends: a learned detector-descriptor from kornia
(DISK, ALIKED, XFeat), its matches (kornia's LightGlue, or mutual nearest neighbours),
then the shared OpenCV fundamental-matrix RANSAC of :mod:`matchers._opencv`.

:class:`LearnedFrontEnd` holds what every one of them shares: the detector built from its
checked weights file (``weights[0]``; nothing is downloaded at run time, :mod:`bench.weights`)
and the harness's split. :meth:`LearnedFrontEnd._extract` runs the detector once per image
(``bench run``'s feature cache reuses it across the pairs an image is in);
``_match_features`` matches and verifies per pair. :class:`LightGlueMatcher` matches with
LightGlue, whose weights are ``weights[1]``.

Why the OpenCV verifier and not the matches as they come: every front end's inliers are
what seeded F-RANSAC keeps at the same threshold, so DISK + LightGlue and SIFT differ only
by what they detect and match. The matcher's own confidence of each match is kept as
``info["match_scores"]`` (the run's ``match_score`` column).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from bench.config import Range
from bench.matching import Matcher, MatchResult
from bench.plugins import resolve_device
from matchers._opencv import VERIFY_CHOICES, VERIFY_CONF, VERIFY_RANGES, fundamental_inliers

LIGHTGLUE_CONF: dict[str, Any] = {
    "device": "auto",  # "auto" (CUDA when present, else CPU), "cpu", "cuda", "cuda:1", ...
    "max_keypoints": 2048,  # the detector's cap per image (LightGlue's published models used 2048)
    "batch_size": 8,  # images per detector call in match_batch
    # LightGlue's own defaults: a match is kept above filter_threshold; the two
    # confidences stop layers early and prune points (1 disables each, for exactness).
    "filter_threshold": 0.1,
    "depth_confidence": 0.95,
    "width_confidence": 0.99,
    **{k: v for k, v in VERIFY_CONF.items() if k.startswith("ransac_") or k in ("confidence", "max_iters")},
}

LIGHTGLUE_RANGES: dict[str, Range] = {
    "max_keypoints": Range(8),
    "batch_size": Range(1),
    "filter_threshold": Range(0, 1, high_open=True),
    "depth_confidence": Range(0, 1, low_open=True, note="1 disables early stopping"),
    "width_confidence": Range(0, 1, low_open=True, note="1 disables point pruning"),
    **{k: v for k, v in VERIFY_RANGES.items() if k != "ratio"},
}


@dataclass
class LearnedFeatures:
    """Features of one image.

    Attributes:
        xy: ``(N, 2)`` float32 keypoint centres ``(x, y)`` in pixels.
        descriptors: ``(N, D)`` float32 tensor on the matcher's device.
        scores: ``(N,)`` float32 detection scores.
        size: ``(W, H)`` of the image, which LightGlue normalises keypoints by.
    """

    xy: np.ndarray
    descriptors: Any
    scores: np.ndarray
    size: tuple[int, int]

    def __len__(self) -> int:
        return len(self.xy)


def _lightglue_state(raw: dict[str, Any]) -> dict[str, Any]:
    """LightGlue's published checkpoint with its transformer keys in kornia's layout
    (``self_attn.i.*`` / ``cross_attn.i.*`` -> ``transformers.i.self_attn.*``), as
    kornia renames them when it loads its own download. LighterGlue's (XFeat's) nests the
    matcher under ``matcher.`` beside its detector's ``extractor.``."""
    out = {}
    for key, value in raw.items():
        if key.startswith("extractor."):
            continue  # LighterGlue's checkpoint also holds its detector, loaded from its own file
        key = key.removeprefix("matcher.")
        for part in ("self_attn", "cross_attn"):
            if key.startswith(part + "."):
                index, rest = key[len(part) + 1:].split(".", 1)
                key = f"transformers.{index}.{part}.{rest}"
        out[key] = value
    return out


class LearnedFrontEnd(Matcher):
    """Base of the learned front ends: a kornia detector-descriptor loaded from
    ``weights[0]``, run once per image. Subclasses implement :meth:`build_detector`,
    :meth:`detect` and ``_match_features``, and list the kornia modules they use in
    ``kornia_modules`` (:meth:`availability` says which one this kornia lacks)."""

    input_kind = "gray uint8 (H, W)"
    min_size = (32, 32)
    memory_per_pixel = 5000.0  # each subclass sets its measured peak
    conf_choices = VERIFY_CHOICES
    kornia_modules: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def availability(cls) -> str | None:
        try:
            import kornia
            import kornia.feature as KF
        except ImportError as exc:
            return f"kornia cannot be imported ({exc}); pip install -U kornia"
        lacking = [m for m in cls.kornia_modules if not hasattr(KF, m)]
        if lacking:
            return f"kornia {kornia.__version__} has no {', '.join(lacking)}; pip install -U kornia (0.9.2 has it)"
        from bench.weights import missing_reason

        return missing_reason(cls.weights)

    def __init__(self, seed: int = 0, **conf: Any) -> None:
        super().__init__(seed=seed, **conf)
        import torch

        from bench.weights import WeightsError, load_state

        reason = self.availability()
        if reason:
            raise WeightsError(f"matcher {self.name!r}: {reason}")
        self.device = resolve_device(str(self.conf["device"]))
        self.detector = self.build_detector(load_state(self.weights[0])).to(self.device).eval()
        for p in self.detector.parameters():
            p.requires_grad_(False)
        self._torch = torch

    def build_detector(self, state: dict[str, Any]) -> Any:
        """The detector module with ``state`` loaded."""
        raise NotImplementedError

    def detect(self, batch: Any) -> list[tuple[Any, Any, Any]]:
        """``(keypoints (N, 2), scores (N,), descriptors (N, D))`` per image of ``batch``
        ``(B, 1, H, W)`` float in [0, 1] on :attr:`device`."""
        raise NotImplementedError

    def verified(self, features1: LearnedFeatures, features2: LearnedFeatures, matches: np.ndarray,
                 scores: np.ndarray, info: dict[str, Any]) -> MatchResult:
        """The result of ``matches`` ``(M, 2)`` with the matcher's ``scores`` ``(M,)``: put in
        the order of the first image's keypoints (so the verifier's seeded draw does not
        depend on the matcher's output order), then seeded F-RANSAC."""
        order = np.argsort(matches[:, 0], kind="stable")
        matches, scores = matches[order], scores[order]
        mask, F = fundamental_inliers(features1.xy[matches[:, 0]], features2.xy[matches[:, 1]], self.conf, self.seed)
        info["match_scores"] = scores
        return MatchResult(features1.xy, features2.xy, matches, mask, F, info)

    @staticmethod
    def too_few(features1: LearnedFeatures, features2: LearnedFeatures, info: dict[str, Any]) -> MatchResult | None:
        """The empty result when an image has fewer than two keypoints, else None."""
        if len(features1) >= 2 and len(features2) >= 2:
            return None
        empty = np.zeros((0, 2), np.int64)
        return MatchResult(features1.xy, features2.xy, empty, np.zeros(0, bool), None,
                           {**info, "match_scores": np.zeros(0, np.float32)})

    # -- the harness's split ----------------------------------------------------------

    def extract_batch(self, images: Sequence[np.ndarray]) -> list[LearnedFeatures]:
        """:meth:`_extract` of same-size images in one detector call."""
        torch = self._torch
        with torch.inference_mode():
            batch = torch.from_numpy(np.stack(images)).to(self.device).unsqueeze(1).float().div_(255.0)
            out = []
            for kp, scores, desc in self.detect(batch):
                out.append(LearnedFeatures(kp.float().cpu().numpy().reshape(-1, 2), desc.float().contiguous(),
                                           scores.float().cpu().numpy().reshape(-1),
                                           (int(batch.shape[-1]), int(batch.shape[-2]))))
        return out

    def _extract(self, img: np.ndarray) -> LearnedFeatures:
        return self.extract_batch([img])[0]

    def match_batch(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[MatchResult]:
        """:meth:`match` for many pairs, the detector on ``batch_size`` same-size images at
        a time; the matching and the verifier run per pair. The same results as ``match``."""
        results: list[MatchResult | None] = [None] * len(pairs)
        todo: dict[tuple[int, ...], list[int]] = {}
        for i, (a, b) in enumerate(pairs):
            results[i] = self.check_pair(a, b)
            if results[i] is None:
                todo.setdefault(a.shape, []).append(i)
        step = max(1, int(self.conf["batch_size"]) // 2)
        for idx in todo.values():
            for start in range(0, len(idx), step):
                chunk = idx[start:start + step]
                feats = self.extract_batch([pairs[i][0] for i in chunk] + [pairs[i][1] for i in chunk])
                for k, i in enumerate(chunk):
                    results[i] = self._match_features(feats[k], feats[len(chunk) + k])
        return results  # type: ignore[return-value]


class LightGlueMatcher(LearnedFrontEnd):
    """A learned detector matched by LightGlue; subclasses set ``features_kind``
    (LightGlue's name for the descriptor: ``"disk"``, ``"aliked"``, ``"xfeat"``) and
    ``weights`` (detector file first, LightGlue's second)."""

    conf_ranges = LIGHTGLUE_RANGES
    features_kind: ClassVar[str] = ""
    kornia_modules = ("LightGlue",)

    def __init__(self, seed: int = 0, **conf: Any) -> None:
        super().__init__(seed=seed, **conf)
        import kornia.feature as KF

        from bench.weights import WeightsError, load_state

        # The features' preset (dimensions, layers) less what this front end's conf sets.
        lightglue_conf = {k: v for k, v in KF.LightGlue.features[self.features_kind].items()
                          if k not in ("weights", "filter_threshold", "depth_confidence", "width_confidence")}
        self.lightglue = KF.LightGlue(
            features=None, filter_threshold=float(self.conf["filter_threshold"]),
            depth_confidence=float(self.conf["depth_confidence"]), width_confidence=float(self.conf["width_confidence"]),
            **lightglue_conf,
        )
        missing, _unexpected = self.lightglue.load_state_dict(_lightglue_state(load_state(self.weights[1])), strict=False)
        # The thresholds are derived from the confidences; the checkpoint's extra matchability
        # head of the last layer (``log_assignment.N.r``) is not part of kornia's model.
        missing = [k for k in missing if "confidence_thresholds" not in k]
        if missing:
            raise WeightsError(f"matcher {self.name!r}: {self.weights[1].name} lacks {missing[:3]}...; "
                               "is it LightGlue's checkpoint for this detector?")
        self.lightglue = self.lightglue.to(self.device).eval()
        for p in self.lightglue.parameters():
            p.requires_grad_(False)

    def _match_features(self, features1: LearnedFeatures, features2: LearnedFeatures) -> MatchResult:
        torch = self._torch
        info: dict[str, Any] = {"keypoints": (len(features1), len(features2)), "device": str(self.device)}
        empty = self.too_few(features1, features2, info)
        if empty is not None:
            return empty
        with torch.inference_mode():
            data = {}
            for key, f in (("image0", features1), ("image1", features2)):
                data[key] = {"keypoints": torch.from_numpy(f.xy).to(self.device)[None],
                             "descriptors": f.descriptors.to(self.device)[None],
                             "image_size": torch.tensor([f.size], device=self.device)}
            out = self.lightglue(data)
            matches = out["matches"][0].cpu().numpy().astype(np.int64).reshape(-1, 2)
            scores = out["scores"][0].float().cpu().numpy().reshape(-1)
        return self.verified(features1, features2, matches, scores, info)
