"""SumLog-E: per-pair log-RGB weights predicted by a context encoder (Eq. 5-6).

The encoder is the proxy's siamese layout on RGB pairs (32 initial channels, at
most 256) ending in 3 values, L1-normalised; both images of the pair use the same
weights, so a pair's appearance change can be cancelled by a mixture chosen for it.

By default the encoder starts random (its L1-normalised output is then a random mixture
per pair). ``init_weights`` starts it at given weights instead, e.g. the best constant
SumLog weights ``bench headroom`` found on the training split: training then begins at
a mixture already matchable for the front end, and the encoder learns per-pair changes
from there.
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
    # init_weights all zero: the encoder's random start; else the (w_R, w_G, w_B) every
    # pair starts at (zeros, not None, so command-line items are coerced to numbers).
    default_conf = {"init_weights": [0.0, 0.0, 0.0], **ENCODER_CONF, **LOG_CONF, **LOCAL_CONTRAST_CONF}

    def __init__(self, **conf):
        super().__init__(**conf)
        self.encoder = make_encoder(self.conf, 3)
        w = torch.tensor([float(x) for x in self.conf["init_weights"]], dtype=torch.float32)
        if w.shape != (3,):
            raise ValueError(f"sumlog-e: init_weights must be 3 numbers (all zero: a random start); "
                             f"got {self.conf['init_weights']}")
        if float(w.abs().sum()) > 0:
            self.encoder.start_at(w / w.abs().sum())  # every pair within about 1 % of w

    def weights(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> torch.Tensor:
        """``(B, 3)`` L1-normalised weights for each pair."""
        return l1_normalize(self.encoder(to_signed(rgb1), to_signed(rgb2)))

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_rgb_batch(rgb1, self.name)
        check_rgb_batch(rgb2, self.name)
        w = self.weights(rgb1, rgb2)
        opts = log_options(self.conf)
        return self.output(sumlog_response(rgb1, w, **opts), sumlog_response(rgb2, w, **opts))
