"""Plain contrast baselines users compare learned transforms against (OpenCV, not differentiable)."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from bench.config import Range
from bench.registry import register
from bench.transform_base import LocalContrast, Transform, check_rgb_batch, to_uint8
from transforms.gray import luma, luma_uint8


class _GrayThenOpenCV(Transform):
    differentiable = False

    def enhance(self, gray: np.ndarray) -> np.ndarray:
        """``(H, W)`` uint8 Gray -> ``(H, W)`` uint8."""
        raise NotImplementedError

    def apply_uint8(self, img1: np.ndarray, img2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.enhance(luma_uint8(img1)), self.enhance(luma_uint8(img2))

    def _one(self, rgb: torch.Tensor) -> torch.Tensor:
        check_rgb_batch(rgb, self.name)
        out = [self.enhance(g) for g in to_uint8(luma(rgb))]
        return torch.from_numpy(np.stack(out)).unsqueeze(1).to(rgb.dtype).div(255.0).to(rgb.device)

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self._one(rgb1), self._one(rgb2)


@register("transform", "clahe")
class CLAHE(_GrayThenOpenCV):
    """Gray followed by OpenCV's contrast-limited adaptive histogram equalisation."""

    description = "Gray then CLAHE (cv2.createCLAHE), per image"
    default_conf = {"clip_limit": 2.0, "tile_grid": 8}
    conf_ranges = {"clip_limit": Range(0, low_open=True), "tile_grid": Range(1)}

    def enhance(self, gray: np.ndarray) -> np.ndarray:
        tiles = int(self.conf["tile_grid"])
        return cv2.createCLAHE(clipLimit=float(self.conf["clip_limit"]), tileGridSize=(tiles, tiles)).apply(gray)


@register("transform", "equalize")
class Equalize(_GrayThenOpenCV):
    """Gray followed by global histogram equalisation."""

    description = "Gray then global histogram equalisation (cv2.equalizeHist), per image"

    def enhance(self, gray: np.ndarray) -> np.ndarray:
        return cv2.equalizeHist(gray)


@register("transform", "gray-lc")
class GrayLocalContrast(Transform):
    """Gray followed by the learned transforms' local-contrast stage at its start, untrained.

    A learned ``+lc`` column ends in :class:`bench.transform_base.LocalContrast`, whose start
    was chosen on validation pairs; this column is that stage alone after Gray, so a table
    shows what training adds over the stage rather than over Gray.
    """

    description = "Gray then the local-contrast stage of the learned +lc transforms, at its start (untrained)"

    def __init__(self, **conf: object) -> None:
        super().__init__(**conf)
        self.stage = LocalContrast().requires_grad_(False)

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_rgb_batch(rgb1, self.name)
        check_rgb_batch(rgb2, self.name)
        return self.stage(luma(rgb1)), self.stage(luma(rgb2))
