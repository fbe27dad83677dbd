"""SumLog with fixed weights: a weighted sum of log RGB responses (paper Eq. 1-4).

``sumlog-fixed`` takes the weight vector from config; ``sumlog-theory`` derives it
from the sensor's peak wavelengths (Eq. 2), the colour-constancy invariant that
holds for a single black-body illuminant and narrow-band sensors. Both apply the
pair-joint rescaling (``rescale``: a quantile stretch by default, the paper's Eq. 6
as ``"eq6"``), after a noise-aware log (``log_floor``). The learned constant version (``sumlog``) and the
encoder version (``sumlog-e``) reuse :func:`sumlog_response`.
"""

from __future__ import annotations

import torch

from bench.registry import register
from bench.transform_base import (
    DEFAULT_RESCALE,
    RESCALE_MODES,
    Transform,
    check_rgb_batch,
    noise_floor_log,
    rescale_pair,
    safe_log,
    srgb_to_linear,
)


def log_response(rgb: torch.Tensor, log_floor: str = "noise", noise_sigmas: float = 2.0) -> torch.Tensor:
    """Per-channel log responses of ``(B, 3, H, W)`` in [0, 1].

    ``log_floor``: ``"noise"`` (default) adds ``noise_sigmas`` noise standard deviations
    of each image and channel before the log (:func:`~bench.transform_base.noise_floor_log`),
    so dark noisy pixels go flat instead of becoming the strongest texture; ``"clamp"``
    is the paper's code, ``log(max(x, 0.001))``.
    """
    if log_floor == "noise":
        return noise_floor_log(rgb, float(noise_sigmas))
    if log_floor == "clamp":
        return safe_log(rgb)
    raise ValueError(f"log_floor must be 'noise' or 'clamp' (the paper's log(max(x, 0.001))), got {log_floor!r}")


def sumlog_response(rgb: torch.Tensor, weights: torch.Tensor, linearize: bool = False,
                    log_floor: str = "noise", noise_sigmas: float = 2.0) -> torch.Tensor:
    """Eq. 4: ``sum_c w_c log(rgb_c)`` with the floor of :func:`log_response`.

    Args:
        rgb: ``(B, 3, H, W)`` in [0, 1].
        weights: ``(3,)`` shared by the batch or ``(B, 3)`` per pair, ordered (R, G, B).
        linearize: undo the sRGB transfer curve first (log responses assume linear data).
        log_floor, noise_sigmas: ``"noise"`` (with its width) or the paper's ``"clamp"``,
            see :func:`log_response`.

    Returns:
        ``(B, 1, H, W)`` unbounded response (map to [0, 1] with
        :func:`~bench.transform_base.rescale_pair`).
    """
    if linearize:
        rgb = srgb_to_linear(rgb)
    w = weights.to(rgb.dtype)
    w = w.view(1, 3, 1, 1) if w.ndim == 1 else w.view(-1, 3, 1, 1)
    return (log_response(rgb, log_floor, noise_sigmas) * w).sum(dim=1, keepdim=True)


def theory_weights(peak_wavelengths_nm: tuple[float, float, float]) -> tuple[float, float, float]:
    """Weights (w_R, w_G, w_B) = (-alpha, 1, -beta) of Eq. 1 from Eq. 2's constraints.

    ``1/l_G = alpha/l_R + beta/l_B`` and ``beta = 1 - alpha`` cancel both the
    illuminant's intensity (weights sum to 0) and its colour temperature (Wien term).
    """
    l_r, l_g, l_b = (float(x) for x in peak_wavelengths_nm)
    if not (l_r > l_g > l_b > 0):
        raise ValueError(
            f"sumlog-theory: peak_wavelengths must be (red, green, blue) in nm with red > green > blue > 0, got {peak_wavelengths_nm}"
        )
    alpha = (1.0 / l_g - 1.0 / l_b) / (1.0 / l_r - 1.0 / l_b)
    return (-alpha, 1.0, -(1.0 - alpha))


#: Options every log-RGB transform has: how dark pixels are floored before the log,
#: and how the pair's responses are mapped to [0, 1] (``"eq6"``: the paper's Eq. 6).
LOG_CONF = {"log_floor": "noise", "noise_sigmas": 2.0, "rescale": DEFAULT_RESCALE}
LOG_CHOICES = {"log_floor": ("noise", "clamp"), "rescale": RESCALE_MODES}


def log_options(conf: dict) -> dict:
    """The :data:`LOG_CONF` part of a transform's conf, as :func:`sumlog_response` arguments."""
    return {"log_floor": conf["log_floor"], "noise_sigmas": conf["noise_sigmas"]}


class _SumLogBase(Transform):
    default_conf = {"linearize_srgb": False, **LOG_CONF}
    conf_choices = LOG_CHOICES

    def weight_vector(self) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_rgb_batch(rgb1, self.name)
        check_rgb_batch(rgb2, self.name)
        w = self.weight_vector()
        opts = {"linearize": self.conf["linearize_srgb"], **log_options(self.conf)}
        return rescale_pair(sumlog_response(rgb1, w, **opts), sumlog_response(rgb2, w, **opts), self.conf["rescale"])


@register("transform", "sumlog-fixed")
class SumLogFixed(_SumLogBase):
    """Weights from config, L1-normalised (their scale is lost in the rescaling anyway)."""

    description = "weighted sum of log R, G, B with weights from config (Eq. 4), pair-rescaled"
    default_conf = {**_SumLogBase.default_conf, "weights": [0.5, -0.25, -0.25]}

    def __init__(self, **conf):
        super().__init__(**conf)
        w = torch.tensor([float(x) for x in self.conf["weights"]], dtype=torch.float32)
        if w.shape != (3,) or float(w.abs().sum()) == 0.0:
            raise ValueError(f"sumlog-fixed: weights must be 3 numbers, not all zero; got {self.conf['weights']}")
        self.register_buffer("weights", w / w.abs().sum())

    def weight_vector(self) -> torch.Tensor:
        return self.weights


@register("transform", "sumlog-theory")
class SumLogTheory(_SumLogBase):
    """Eq. 1-2: log G - alpha log R - beta log B with alpha from the sensor peak wavelengths."""

    description = "colour-constancy invariant log G - a log R - b log B, a from sensor peaks (Eq. 1-2)"
    # Peaks of a typical Bayer sensor's R, G, B responses (nm); set them to your camera's.
    default_conf = {**_SumLogBase.default_conf, "peak_wavelengths": [600.0, 540.0, 460.0]}

    def __init__(self, **conf):
        super().__init__(**conf)
        self.register_buffer("weights", torch.tensor(theory_weights(self.conf["peak_wavelengths"]), dtype=torch.float32))

    def weight_vector(self) -> torch.Tensor:
        return self.weights
