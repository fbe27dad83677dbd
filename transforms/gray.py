"""Gray: the standard ITU-R 601-2 luma transform, as Pillow's ``convert("L")`` computes it."""

from __future__ import annotations

import numpy as np
import torch

from bench.registry import register
from bench.transform_base import Transform, check_rgb_batch

# Pillow's fixed-point weights (x / 65536 = 0.299, 0.587, 0.114 to 4 digits); using them
# makes our uint8 output equal Pillow's byte for byte, so "Gray" means the paper's Gray.
PILLOW_LUMA = (19595.0 / 65536.0, 38470.0 / 65536.0, 7471.0 / 65536.0)


def luma(rgb: torch.Tensor) -> torch.Tensor:
    """``(B, 3, H, W)`` RGB in [0, 1] -> ``(B, 1, H, W)`` ITU-R 601-2 luma in [0, 1].

    The value is Pillow's integer result ``(19595 R + 38470 G + 7471 B + 2^15) >> 16``
    divided by 255 for 8-bit input (float32 arithmetic alone misses it on 53 of the 2^24
    colours), while the gradient is that of the float weighted sum.
    """
    w = PILLOW_LUMA
    smooth = rgb[:, 0:1] * w[0] + rgb[:, 1:2] * w[1] + rgb[:, 2:3] * w[2]
    with torch.no_grad():
        q = torch.round(rgb.clamp(0, 1) * 255.0).to(torch.int32)
        exact = ((19595 * q[:, 0:1] + 38470 * q[:, 1:2] + 7471 * q[:, 2:3] + 32768) >> 16).to(rgb.dtype) / 255.0
        # keep non-8-bit inputs (training tensors) on the smooth value
        exact = torch.where((q.to(rgb.dtype) / 255.0 - rgb).abs().amax(1, keepdim=True) < 1e-6, exact, smooth)
    return smooth + (exact - smooth).detach()


@register("transform", "gray")
class Gray(Transform):
    """L = 0.299 R + 0.587 G + 0.114 B, independently per image (no pair rescaling)."""

    description = "ITU-R 601-2 luma (Pillow's convert('L')): the paper's Gray baseline"

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_rgb_batch(rgb1, self.name)
        check_rgb_batch(rgb2, self.name)
        return luma(rgb1), luma(rgb2)

    def apply_uint8(self, img1: np.ndarray, img2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The same bytes as :meth:`forward` on 8-bit input, in one integer pass per image
        (the float path costs more than a feature detector at 192x640)."""
        return luma_uint8(img1), luma_uint8(img2)


def luma_uint8(rgb: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB -> ``(H, W)`` uint8, Pillow's ``(19595 R + 38470 G + 7471 B + 2^15) >> 16``."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"transform 'gray' expects (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    acc = rgb[..., 0] * np.uint32(19595)
    acc += rgb[..., 1] * np.uint32(38470)
    acc += rgb[..., 2] * np.uint32(7471)
    acc += np.uint32(32768)
    return (acc >> 16).astype(np.uint8)
