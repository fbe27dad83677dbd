"""Differentiable matcher proxy (paper Sec. III-A, Eq. 3).

A siamese CNN that predicts the number of inlier matches a real, non-
differentiable front end (ORB, viso2, ...) finds between two gray images. It is
not a registered matcher: it is the training objective of the learned
transforms. Defaults follow the paper's code at its 192-pixel image height:
8 initial channels, 3 feature blocks, 3 concatenation blocks, at most 64 channels;
the final kernel covers the remaining feature map for the given image size.

Counts are predicted in units of ``count_scale`` internally (a buffer set from
the pre-training labels) so the output layer starts near the right magnitude;
``forward`` returns plain counts and :meth:`MatcherProxy.loss` is the MSE of
Eq. 3 divided by ``count_scale**2`` (same minimiser, better-conditioned steps).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from bench.config import merge_conf
from bench.nn import SiameseNet, to_signed


class MatcherProxy(nn.Module):
    """Predicts inlier counts for gray image pairs.

    Args:
        image_size: ``(H, W)`` of the images it will see (sizes the final kernel).
        count_scale: typical count, e.g. the mean self-match count of the labels.
        **conf: architecture options, see ``default_conf``.

    Forward shapes: ``(B, 1, H, W)`` x 2 in [0, 1] -> ``(B,)`` predicted counts.
    """

    default_conf: dict[str, Any] = {
        "init_channels": 8,
        "feature_blocks": 3,
        "concat_blocks": 3,
        "max_channels": 64,
    }

    def __init__(self, image_size: tuple[int, int], count_scale: float = 100.0, **conf: Any) -> None:
        super().__init__()
        self.conf = merge_conf(self.default_conf, conf, "matcher proxy")
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.net = SiameseNet(1, 1, self.image_size, **self.conf)
        self.register_buffer("count_scale", torch.tensor(float(count_scale)))

    def config(self) -> dict[str, Any]:
        """What :meth:`from_config` needs to rebuild this network (for checkpoints)."""
        return {"image_size": list(self.image_size), "count_scale": float(self.count_scale), **self.conf}

    @classmethod
    def from_config(cls, cfg: dict[str, Any]) -> "MatcherProxy":
        cfg = dict(cfg)
        return cls(tuple(cfg.pop("image_size")), cfg.pop("count_scale"), **cfg)

    def forward_scaled(self, gray1: torch.Tensor, gray2: torch.Tensor) -> torch.Tensor:
        """Predicted counts divided by ``count_scale``; ``(B,)``."""
        return self.net(to_signed(gray1), to_signed(gray2))[:, 0]

    def forward(self, gray1: torch.Tensor, gray2: torch.Tensor) -> torch.Tensor:
        return self.forward_scaled(gray1, gray2) * self.count_scale

    def loss(self, gray1: torch.Tensor, gray2: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        """Eq. 3 in ``count_scale`` units: ``mean((f(I1, I2) - n) ** 2) / scale**2``.

        Args:
            gray1, gray2: ``(B, 1, H, W)``.
            counts: ``(B,)`` real inlier counts.
        """
        target = counts.to(gray1.dtype) / self.count_scale
        return torch.mean((self.forward_scaled(gray1, gray2) - target) ** 2)


def triplet_batch(
    g1: torch.Tensor, g2: torch.Tensor, c11: torch.Tensor, c12: torch.Tensor, c22: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Stack the (I1, I1), (I1, I2), (I2, I2) pairs the proxy is trained on.

    Self-pairs anchor the top of the count range (same view, same appearance);
    the cross pair is the case that matters. Shapes: ``(B, 1, H, W)`` x 2 and
    ``(B,)`` x 3 -> ``(3B, 1, H, W)`` x 2 and ``(3B,)``.
    """
    left = torch.cat([g1, g1, g2], dim=0)
    right = torch.cat([g1, g2, g2], dim=0)
    counts = torch.cat([c11, c12, c22], dim=0)
    return left, right, counts
