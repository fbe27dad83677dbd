"""The front-end contract: :class:`Matcher`, its :class:`MatchResult`, and :class:`FeatureCache`.

A matcher takes two 2-D ``uint8`` gray images of the same size and returns its
matches and the geometric-verification inliers. Subclasses set ``name``,
``description`` and ``default_conf`` and implement either

* :meth:`Matcher._match` (the whole pair in one step), or
* the split hloc and glue-factory use: :meth:`Matcher._extract` (one image -> its
  features, any picklable object) and :meth:`Matcher._match_features` (two feature
  objects -> the result). Then ``match`` is ``_match_features(_extract(a), _extract(b))``
  and a :class:`FeatureCache` can reuse an image's features across the pairs it is in.

A plugin that only has ``_match`` works everywhere; it just cannot reuse features.
This module imports only numpy and hashlib so that listing matchers stays cheap.
"""

from __future__ import annotations

import hashlib
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

import numpy as np

from bench.config import Range, merge_conf

if TYPE_CHECKING:
    from bench.weights import WeightFile


@dataclass
class MatchResult:
    """What a front end found for one image pair.

    Attributes:
        keypoints1: ``(N1, 2)`` float32 pixel coordinates ``(x, y)`` in image 1.
        keypoints2: ``(N2, 2)`` float32 pixel coordinates in image 2.
        matches: ``(M, 2)`` int indices into ``keypoints1`` / ``keypoints2``.
        inlier_mask: ``(M,)`` bool, True where the match survived verification.
        model: the estimated model (e.g. a ``3x3`` fundamental matrix) or None.
        info: free-form diagnostics (stage counts, timings, warnings).
    """

    keypoints1: np.ndarray
    keypoints2: np.ndarray
    matches: np.ndarray
    inlier_mask: np.ndarray
    model: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def num_matches(self) -> int:
        return len(self.matches)

    @property
    def num_inliers(self) -> int:
        return int(np.count_nonzero(self.inlier_mask))

    def inlier_points(self) -> tuple[np.ndarray, np.ndarray]:
        """``(K, 2)`` coordinates of the inlier matches in image 1 and image 2."""
        m = self.matches[self.inlier_mask]
        return self.keypoints1[m[:, 0]], self.keypoints2[m[:, 1]]

    @classmethod
    def empty(cls, reason: str | None = None) -> MatchResult:
        info = {"warning": reason} if reason else {}
        z2 = np.zeros((0, 2), np.float32)
        return cls(z2, z2.copy(), np.zeros((0, 2), np.int64), np.zeros(0, bool), None, info)

    @classmethod
    def from_point_matches(
        cls, pts1: np.ndarray, pts2: np.ndarray, inlier_mask: np.ndarray, model: np.ndarray | None = None,
        **info: Any,
    ) -> MatchResult:
        """Build from already-paired points ``(M, 2)``: match i pairs row i with row i."""
        pts1 = np.asarray(pts1, np.float32).reshape(-1, 2)
        pts2 = np.asarray(pts2, np.float32).reshape(-1, 2)
        idx = np.arange(len(pts1))
        return cls(pts1, pts2, np.stack([idx, idx], 1), np.asarray(inlier_mask, bool), model, info)


class InputError(ValueError):
    """Images given to a matcher are not what it accepts."""


class Matcher:
    """Base class of every front end.

    Class attributes a plugin sets:
        name: registry name (``"orb"``).
        description: one line for ``bench list``.
        default_conf: every option with its default; user options are merged over it,
            and an unknown key is an error that lists the valid ones.
        min_size: smallest ``(H, W)`` the matcher handles; smaller input gives an empty
            result with a warning instead of an exception.
        differentiable, needs_gpu: flags for ``bench list``.
        conf_ranges: allowed range of numeric options (:class:`bench.config.Range`),
            checked when the matcher is built.
        conf_choices: allowed values of options that name a method (``ransac_method``),
            checked when the matcher is built.
        memory_per_pixel: peak bytes per pixel of one image while matching a pair,
            for the harness's memory estimate per worker (measured for built-ins).
        weights: the pretrained files it loads (:class:`bench.weights.WeightFile`), each
            with its SHA-256; ``bench list`` and ``bench weights`` report them, the run
            identity records their digests, and ``bench weights fetch`` gets them.

    Optional hooks the harness may call, declared below with defaults that do nothing
    (a plugin overrides those it has; :meth:`provides` says which it did):

    * :meth:`warmup` (class): compile or load what a first match would, before a pool
      starts, so N workers do not all compile the same kernels (viso2's numba cache);
    * :meth:`match_batch`: many pairs in one call (batched on a GPU); the default
      matches them one by one;
    * ``bench perf`` only: :meth:`perf_suite` (class; labelled pairs to time),
      :meth:`perf_reference_ms` (class; a reference implementation's times for them),
      :meth:`profile_stages` (seconds per stage of one pair) and :meth:`bare_match`
      (the inlier count from the bare library calls, the baseline the harness's
      overhead is measured against).

    A front end a transform can be trained through is a :class:`DifferentiableMatcher`.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    default_conf: ClassVar[dict[str, Any]] = {}
    input_kind: ClassVar[str] = "gray uint8 (H, W)"
    differentiable: ClassVar[bool] = False
    needs_gpu: ClassVar[bool] = False
    min_size: ClassVar[tuple[int, int]] = (16, 16)
    conf_ranges: ClassVar[dict[str, Range]] = {}
    conf_choices: ClassVar[dict[str, tuple]] = {}
    memory_per_pixel: ClassVar[float] = 100.0
    weights: ClassVar[tuple[WeightFile, ...]] = ()

    def __init__(self, seed: int = 0, **conf: Any) -> None:
        self.conf = merge_conf(self.default_conf, conf, f"matcher {self.name!r}", self.conf_ranges, self.conf_choices)
        self.seed = int(seed)

    @classmethod
    def availability(cls) -> str | None:
        """None when usable here, else a sentence saying why not and what to install."""
        return None

    @classmethod
    def splits(cls) -> bool:
        """True when the plugin has the per-image step (``_extract`` and ``_match_features``)."""
        return cls._extract is not Matcher._extract and cls._match_features is not Matcher._match_features

    def match(self, img1: np.ndarray, img2: np.ndarray, cache: FeatureCache | None = None) -> MatchResult:
        """Match two gray images ``(H, W)`` uint8 of the same size.

        With a ``cache`` (of this matcher) and a plugin that :meth:`splits`, each image's
        features come from the cache when the same image bytes were seen before; the
        result is the same either way.
        """
        early = self.check_pair(img1, img2)
        if early is not None:
            return early
        if cache is not None and self.splits():
            return self._match_features(cache.features(img1), cache.features(img2))
        return self._match(img1, img2)

    def check_pair(self, img1: np.ndarray, img2: np.ndarray) -> MatchResult | None:
        """Raise :class:`InputError` for images :meth:`match` does not take; an empty result
        (with a warning) for images below ``min_size``; None when the pair is fine."""
        for i, img in ((1, img1), (2, img2)):
            self._check_image(img, i)
        if img1.shape != img2.shape:
            raise InputError(
                f"matcher {self.name!r}: images differ in size, {img1.shape} vs {img2.shape}; "
                "resize them first (dataset option resize or --resize HxW)"
            )
        h, w = img1.shape
        if h < self.min_size[0] or w < self.min_size[1]:
            msg = f"matcher {self.name!r}: image {w}x{h} is smaller than the minimum {self.min_size[1]}x{self.min_size[0]}; 0 inliers"
            warnings.warn(msg, stacklevel=3)
            return MatchResult.empty(msg)
        return None

    def extract(self, img: np.ndarray) -> Any:
        """Features of one ``(H, W)`` uint8 image (plugins that :meth:`splits` only)."""
        if not self.splits():
            raise NotImplementedError(f"matcher {self.name!r} has no per-image step; use match(img1, img2)")
        self._check_image(img, 1)
        return self._extract(img)

    def match_features(self, features1: Any, features2: Any) -> MatchResult:
        """The per-pair step on two :meth:`extract` results (of images of one size)."""
        if not self.splits():
            raise NotImplementedError(f"matcher {self.name!r} has no per-image step; use match(img1, img2)")
        return self._match_features(features1, features2)

    def _check_image(self, img: Any, i: int) -> None:
        if not isinstance(img, np.ndarray) or img.ndim != 2 or img.dtype != np.uint8:
            raise InputError(
                f"matcher {self.name!r}: image {i} must be a 2-D uint8 array, got "
                f"{getattr(img, 'dtype', type(img).__name__)} with shape {getattr(img, 'shape', '?')}"
                " (apply a transform such as 'gray' first)"
            )

    def _match(self, img1: np.ndarray, img2: np.ndarray) -> MatchResult:
        if self.splits():
            return self._match_features(self._extract(img1), self._extract(img2))
        raise NotImplementedError(f"matcher {type(self).__name__} implements neither _match nor _extract/_match_features")

    def _extract(self, img: np.ndarray) -> Any:
        """Optional per-image step: ``(H, W)`` uint8 (checked) -> features. Must be a pure
        function of the image bytes and ``conf``: cached results are shared between pairs."""
        raise NotImplementedError

    def _match_features(self, features1: Any, features2: Any) -> MatchResult:
        """Optional per-pair step on two ``_extract`` results; must not modify them."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.conf})"

    # -- optional hooks ---------------------------------------------------------------

    #: The hooks :meth:`provides` answers for.
    OPTIONAL_HOOKS: ClassVar[tuple[str, ...]] = ("warmup", "match_batch", "perf_suite", "perf_reference_ms",
                                                 "profile_stages", "bare_match")

    @classmethod
    def provides(cls, hook: str) -> bool:
        """True when this plugin implements the optional ``hook`` (one of
        :data:`OPTIONAL_HOOKS`) instead of inheriting the default."""
        if hook not in Matcher.OPTIONAL_HOOKS:
            raise ValueError(f"{hook!r} is not an optional matcher hook; expected one of {Matcher.OPTIONAL_HOOKS}")
        own, default = getattr(cls, hook), getattr(Matcher, hook)
        return getattr(own, "__func__", own) is not getattr(default, "__func__", default)

    @classmethod
    def warmup(cls) -> float:
        """Compile or load, once per process, what the first :meth:`match` would (numba
        kernels, model weights); the seconds it took. The default has nothing to do."""
        return 0.0

    def match_batch(self, pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[MatchResult]:
        """:meth:`match` of each pair, in order; a plugin that batches pairs (on a GPU)
        overrides it with the same results, faster."""
        return [self.match(a, b) for a, b in pairs]

    @classmethod
    def perf_suite(cls) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """``(label, gray1, gray2)`` pairs ``bench perf`` times this matcher on, besides a
        dataset's pairs; the default has none."""
        return []

    @classmethod
    def perf_reference_ms(cls) -> dict[str, float]:
        """A reference implementation's median milliseconds per :meth:`perf_suite` label,
        measured elsewhere (printed beside, never compared); the default has none."""
        return {}

    def profile_stages(self, img1: np.ndarray, img2: np.ndarray) -> dict[str, float]:
        """Seconds per stage of matching one pair (``bench perf``); the default has no
        stages to report."""
        return {}

    def bare_match(self, gray1: np.ndarray, gray2: np.ndarray) -> int:
        """The inlier count of the pair from the bare library calls, no harness and no
        :class:`MatchResult` (``bench perf`` measures the harness's overhead against it).
        Only where :meth:`provides` it."""
        raise NotImplementedError(f"matcher {self.name!r} has no bare_match perf hook")


class FeatureCache:
    """Per-image results of one matcher, keyed by the image bytes, least recently used
    dropped first. One lives in each worker for the duration of a run.

    Keying by the bytes (not the file) keeps it correct for any transform, including
    those whose output for an image depends on its partner (a pair rescaling): such an
    image simply misses. ``extractions`` and ``hits`` count what happened.

    Memory only, by decision: a disk cache (keyed by image digest, transform and matcher
    conf) would pay only when a later run feeds the same matcher the same bytes, and an
    identical run already reuses its stored per-pair records, while each Table I column
    (another transform) gives other bytes. Detection is a few ms per image; reading
    features back from disk would not be much cheaper.

    Args:
        matcher: the matcher whose ``_extract`` fills the cache.
        size: at most this many images' features are kept.
    """

    def __init__(self, matcher: Matcher, size: int = 32) -> None:
        self.matcher = matcher
        self.size = int(size)
        self.extractions = 0
        self.hits = 0
        self._items: OrderedDict[tuple, Any] = OrderedDict()

    @staticmethod
    def key(img: np.ndarray) -> tuple:
        data = np.ascontiguousarray(img)
        return img.shape, str(img.dtype), hashlib.blake2b(data.data, digest_size=16).digest()

    def features(self, img: np.ndarray) -> Any:
        """``matcher._extract(img)``, computed once per distinct image (while it is kept)."""
        key = self.key(img)
        if key in self._items:
            self._items.move_to_end(key)
            self.hits += 1
            return self._items[key]
        feats = self.matcher._extract(img)
        self.extractions += 1
        self._items[key] = feats
        if len(self._items) > self.size:
            self._items.popitem(last=False)
        return feats


class DifferentiableFeatures(Protocol):
    """What :meth:`DifferentiableMatcher.features` gives per image: tensors on the
    matcher's device, of which the direct objective (``bench.learn.direct``) reads
    keypoint centres ``xy (N, 2)`` (no gradient), detection responses ``scores (N,)`` and
    ``descriptors (N, D)`` (both differentiable in the image)."""

    xy: Any
    scores: Any
    descriptors: Any

    def __len__(self) -> int: ...


class DifferentiableMatcher(Matcher):
    """A front end a transform can be trained *through* (``bench train --objective direct``).

    Besides the :class:`Matcher` contract it has a :attr:`device` and two steps whose
    composition is :meth:`match` on the same (8-bit valued) images:

    * :meth:`features`: a batch of gray images ``(B, 1, H, W)`` float in ``[0, 1]`` on
      :attr:`device` (which may require grad) -> ``B`` :class:`DifferentiableFeatures`;
    * :meth:`verify`: two images' features -> the :class:`MatchResult` of matching and
      verifying them (not differentiable: its inlier count is the real label).
    """

    differentiable: ClassVar[bool] = True
    device: Any  # the torch.device the features are computed on (set by the subclass's __init__)

    def features(self, gray: Any) -> Sequence[DifferentiableFeatures]:
        raise NotImplementedError(f"matcher {type(self).__name__} declares no differentiable features()")

    def verify(self, features1: Any, features2: Any) -> MatchResult:
        raise NotImplementedError(f"matcher {type(self).__name__} declares no verify()")
