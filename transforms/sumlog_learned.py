"""SumLog with learned constant weights (the paper's "SumLog").

One weight vector ``(alpha, beta, gamma)`` for the whole dataset, learned by
maximising the proxy's predicted inlier count (Eq. 7), L1-normalised (Eq. 5's
scale is lost in the pair rescaling anyway, so only the mixing proportions
matter). The weighted log sum itself is :func:`transforms.sumlog.sumlog_response`.
"""

from __future__ import annotations

import torch
from torch import nn

from bench.nn import l1_normalize
from bench.registry import register
from bench.transform_base import LOCAL_CONTRAST_CONF, LearnedTransform, check_rgb_batch
from transforms.sumlog import LOG_CHOICES, LOG_CONF, log_options, sumlog_response


@register("transform", "sumlog")
class SumLog(LearnedTransform):
    """``sum_c w_c log rgb_c`` with one learned ``w`` (L1 = 1), pair-rescaled.

    Forward shapes: ``(B, 3, H, W)`` x 2 in [0, 1] -> ``(B, 1, H, W)`` x 2 in [0, 1].
    """

    description = "learned constant weights on log R, G, B (Eq. 5), L1-normalised, pair-rescaled"
    pairwise = False
    # Three parameters: Adam moves each by about lr per step, so at the networks' rate
    # (1e-3) the quick preset's ~70 steps move the weights by < 0.07, and the first
    # quick run ended where it started (measured: luma weights -> [0.296, 0.576, 0.128]).
    lr_scale = 20.0
    conf_choices = LOG_CHOICES
    # Starting from the luma weights begins training at "log of Gray", a sensible
    # image, instead of a random (possibly near-constant) mixture.
    default_conf = {"init_weights": [0.299, 0.587, 0.114], "image_size": [192, 640], **LOG_CONF, **LOCAL_CONTRAST_CONF}

    def __init__(self, **conf):
        super().__init__(**conf)
        w = torch.tensor([float(x) for x in self.conf["init_weights"]], dtype=torch.float32)
        if w.shape != (3,) or float(w.abs().sum()) == 0.0:
            raise ValueError(f"sumlog: init_weights must be 3 numbers, not all zero; got {self.conf['init_weights']}")
        self.raw_weights = nn.Parameter(w)

    def weights(self, batch: int = 1) -> torch.Tensor:
        """L1-normalised weights ``(batch, 3)`` ordered (R, G, B)."""
        return l1_normalize(self.raw_weights.view(1, 3)).expand(batch, 3)

    def summary(self) -> dict:
        return {"weights": [round(float(x), 4) for x in self.weights(1)[0]], **self.stage_summary()}

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_rgb_batch(rgb1, self.name)
        check_rgb_batch(rgb2, self.name)
        w = self.weights(rgb1.shape[0])
        opts = log_options(self.conf)
        return self.output(sumlog_response(rgb1, w, **opts), sumlog_response(rgb2, w, **opts))
