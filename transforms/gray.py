"""Gray: the standard ITU-R 601-2 luma transform, as Pillow's ``convert("L")`` computes it."""

from __future__ import annotations

import torch

from bench.registry import register
from bench.transform_base import Transform, check_rgb_batch

# Pillow's fixed-point weights (x / 65536 = 0.299, 0.587, 0.114 to 4 digits); using them
# makes our uint8 output equal Pillow's byte for byte, so "Gray" means the paper's Gray.
PILLOW_LUMA = (19595.0 / 65536.0, 38470.0 / 65536.0, 7471.0 / 65536.0)


def luma(rgb: torch.Tensor) -> torch.Tensor:
    """``(B, 3, H, W)`` RGB in [0, 1] -> ``(B, 1, H, W)`` ITU-R 601-2 luma in [0, 1]."""
    w = torch.tensor(PILLOW_LUMA, dtype=torch.float64, device=rgb.device).view(1, 3, 1, 1)
    # float64 keeps the weighted sum exact enough that rounding matches Pillow's integers.
    return (rgb.double() * w).sum(dim=1, keepdim=True).to(rgb.dtype)


@register("transform", "gray")
class Gray(Transform):
    """L = 0.299 R + 0.587 G + 0.114 B, independently per image (no pair rescaling)."""

    description = "ITU-R 601-2 luma (Pillow's convert('L')): the paper's Gray baseline"

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_rgb_batch(rgb1, self.name)
        check_rgb_batch(rgb2, self.name)
        return luma(rgb1), luma(rgb2)
