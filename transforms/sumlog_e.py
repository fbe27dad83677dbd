"""SumLog-E: per-pair log-RGB weights predicted by a context encoder (Eq. 5-6).

The encoder is the proxy's siamese layout on RGB pairs (32 initial channels, at
most 256) ending in 3 values, L1-normalised; both images of the pair use the same
weights, so a pair's appearance change can be cancelled by a mixture chosen for it.
"""

from __future__ import annotations

import torch

from bench.nn import ENCODER_CONF, l1_normalize, make_encoder, to_signed
from bench.registry import register
from bench.transform_base import LOCAL_CONTRAST_CONF, LearnedTransform, check_rgb_batch
from transforms.sumlog import LOG_CHOICES, LOG_CONF, log_options, sumlog_response


@register("transform", "sumlog-e")
class SumLogE(LearnedTransform):
    """``sum_c w_c(I1, I2) log rgb_c``, ``w = E(I1, I2) / ||E(I1, I2)||_1``, pair-rescaled.

    Forward shapes: ``(B, 3, H, W)`` x 2 in [0, 1] -> ``(B, 1, H, W)`` x 2 in [0, 1].
    ``image_size`` sizes the encoder's final kernel; other sizes are pooled to it.
    """

    description = "log-RGB weights predicted per pair by a siamese encoder (Eq. 5-6), pair-rescaled"
    pairwise = True
    conf_choices = LOG_CHOICES
    default_conf = {**ENCODER_CONF, **LOG_CONF, **LOCAL_CONTRAST_CONF}

    def __init__(self, **conf):
        super().__init__(**conf)
        self.encoder = make_encoder(self.conf, 3)

    def weights(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> torch.Tensor:
        """``(B, 3)`` L1-normalised weights for each pair."""
        return l1_normalize(self.encoder(to_signed(rgb1), to_signed(rgb2)))

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_rgb_batch(rgb1, self.name)
        check_rgb_batch(rgb2, self.name)
        w = self.weights(rgb1, rgb2)
        opts = log_options(self.conf)
        return self.output(sumlog_response(rgb1, w, **opts), sumlog_response(rgb2, w, **opts))
