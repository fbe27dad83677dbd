"""The front-end contract: :class:`Matcher` and its :class:`MatchResult`.

A matcher takes two 2-D ``uint8`` gray images of the same size and returns its
matches and the geometric-verification inliers. Subclasses set ``name``,
``description`` and ``default_conf`` and implement :meth:`Matcher._match`.
This module imports only numpy so that listing matchers stays cheap.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from bench.config import merge_conf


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
        return int(len(self.matches))

    @property
    def num_inliers(self) -> int:
        return int(np.count_nonzero(self.inlier_mask))

    def inlier_points(self) -> tuple[np.ndarray, np.ndarray]:
        """``(K, 2)`` coordinates of the inlier matches in image 1 and image 2."""
        m = self.matches[self.inlier_mask]
        return self.keypoints1[m[:, 0]], self.keypoints2[m[:, 1]]

    @classmethod
    def empty(cls, reason: str | None = None) -> "MatchResult":
        info = {"warning": reason} if reason else {}
        z2 = np.zeros((0, 2), np.float32)
        return cls(z2, z2.copy(), np.zeros((0, 2), np.int64), np.zeros(0, bool), None, info)

    @classmethod
    def from_point_matches(
        cls, pts1: np.ndarray, pts2: np.ndarray, inlier_mask: np.ndarray, model: np.ndarray | None = None,
        **info: Any,
    ) -> "MatchResult":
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
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    default_conf: ClassVar[dict[str, Any]] = {}
    input_kind: ClassVar[str] = "gray uint8 (H, W)"
    differentiable: ClassVar[bool] = False
    needs_gpu: ClassVar[bool] = False
    min_size: ClassVar[tuple[int, int]] = (16, 16)

    def __init__(self, seed: int = 0, **conf: Any) -> None:
        self.conf = merge_conf(self.default_conf, conf, f"matcher {self.name!r}")
        self.seed = int(seed)

    @classmethod
    def availability(cls) -> str | None:
        """None when usable here, else a sentence saying why not and what to install."""
        return None

    def match(self, img1: np.ndarray, img2: np.ndarray) -> MatchResult:
        """Match two gray images ``(H, W)`` uint8 of the same size."""
        for i, img in ((1, img1), (2, img2)):
            if not isinstance(img, np.ndarray) or img.ndim != 2 or img.dtype != np.uint8:
                raise InputError(
                    f"matcher {self.name!r}: image {i} must be a 2-D uint8 array, got "
                    f"{getattr(img, 'dtype', type(img).__name__)} with shape {getattr(img, 'shape', '?')}"
                    " (apply a transform such as 'gray' first)"
                )
        if img1.shape != img2.shape:
            raise InputError(
                f"matcher {self.name!r}: images differ in size, {img1.shape} vs {img2.shape}; "
                "resize them first (dataset option resize or --resize HxW)"
            )
        h, w = img1.shape
        if h < self.min_size[0] or w < self.min_size[1]:
            msg = f"matcher {self.name!r}: image {w}x{h} is smaller than the minimum {self.min_size[1]}x{self.min_size[0]}; 0 inliers"
            warnings.warn(msg, stacklevel=2)
            return MatchResult.empty(msg)
        return self._match(img1, img2)

    def _match(self, img1: np.ndarray, img2: np.ndarray) -> MatchResult:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.conf})"
