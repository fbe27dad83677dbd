"""MLP and MLP-E: learned per-pixel nonlinear RGB-to-gray maps (paper Sec. III-C, Eq. 8).

``MLP`` is a stack of 1x1 convolutions with PReLU (5 hidden layers of 16
channels) applied to every pixel independently. ``MLP-E`` additionally feeds each
pixel the 3 L1-normalised context values of the pairwise encoder (the same one
SumLog-E uses), so the mapping can adapt to the pair. Both rescale the pair's
responses jointly (``rescale``: a quantile stretch by default, Eq. 6 as ``"eq6"``).
"""

from __future__ import annotations

import torch

from bench.nn import ENCODER_CONF, PixelMLP, l1_normalize, make_encoder, to_signed
from bench.registry import register
from bench.transform_base import DEFAULT_RESCALE, LOCAL_CONTRAST_CONF, RESCALE_MODES, LearnedTransform, check_rgb_batch

MLP_CONF = {"channels": 16, "layers": 5, "image_size": [192, 640], "rescale": DEFAULT_RESCALE, **LOCAL_CONTRAST_CONF}


@register("transform", "mlp")
class MLP(LearnedTransform):
    """Per-pixel MLP ``(r, g, b) -> y``, pair-rescaled.

    Forward shapes: ``(B, 3, H, W)`` x 2 in [0, 1] -> ``(B, 1, H, W)`` x 2 in [0, 1].
    """

    description = "per-pixel MLP (1x1 convs + PReLU, 5x16) from RGB to gray, pair-rescaled"
    pairwise = False
    conf_choices = {"rescale": RESCALE_MODES}
    default_conf = dict(MLP_CONF)
    memory_per_pixel = 260.0  # hidden activations of every pixel (measured, float32)
    context_channels = 0

    def __init__(self, **conf):
        super().__init__(**conf)
        self.mlp = PixelMLP(3 + self.context_channels, 1, int(self.conf["channels"]), int(self.conf["layers"]))

    def context(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> torch.Tensor | None:
        return None

    def warm_start(self, seed: int = 0, steps: int = 300) -> float:
        """Fit the pixel MLP to ITU-R 601 luma before proxy training; returns the final MSE.

        SumLog starts from the luma weights; this gives the MLPs the same start (Gray,
        after the Eq. 6 rescaling) instead of a random per-pixel map, which the quick
        preset's few steps could not undo (measured on synth/ORB: from a random start,
        validation inliers fell to 112 after one epoch at lr 1e-4, vs Gray's 236).
        Random colours of the RGB cube, with random context values for MLP-E so the
        fit holds whatever the encoder says. Seeded: the same seed, the same start.
        """
        g = torch.Generator().manual_seed(int(seed))
        opt = torch.optim.Adam(self.mlp.parameters(), lr=1e-2)
        weights = torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
        loss = torch.tensor(0.0)
        for _ in range(int(steps)):
            rgb = torch.rand(1, 3, 32, 32, generator=g)
            ctx = None
            if self.context_channels:
                ctx = l1_normalize(torch.randn(1, self.context_channels, generator=g))
            target = to_signed((rgb * weights).sum(1, keepdim=True))
            loss = torch.mean((self._pixels(rgb, ctx) - target) ** 2)
            opt.zero_grad()
            loss.backward()
            opt.step()
        return float(loss.detach())

    def _pixels(self, rgb: torch.Tensor, ctx: torch.Tensor | None) -> torch.Tensor:
        return self.mlp(to_signed(rgb), ctx)

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_rgb_batch(rgb1, self.name)
        check_rgb_batch(rgb2, self.name)
        ctx = self.context(rgb1, rgb2)
        return self.output(self._pixels(rgb1, ctx), self._pixels(rgb2, ctx))


@register("transform", "mlp-e")
class MLPE(MLP):
    """MLP whose input is ``(r, g, b, c1, c2, c3)`` with ``c = E(I1, I2)``, L1-normalised.

    Forward shapes as :class:`MLP`.
    """

    description = "per-pixel MLP with 3 pairwise context values from a siamese encoder, pair-rescaled"
    pairwise = True
    default_conf = {**MLP_CONF, **ENCODER_CONF}
    context_channels = 3

    def __init__(self, **conf):
        super().__init__(**conf)
        self.encoder = make_encoder(self.conf, 3)

    def es_parameters(self) -> list[torch.nn.Parameter]:
        """The pixel MLP's weights only: the encoder's millions stay at their seeded
        start (its context still varies with the pair), too many for a zeroth-order estimate."""
        encoder = list(self.encoder.parameters())
        return [p for p in super().es_parameters() if all(p is not q for q in encoder)]

    def context(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> torch.Tensor:
        """``(B, 3)`` L1-normalised context values of each pair."""
        return l1_normalize(self.encoder(to_signed(rgb1), to_signed(rgb2)))
