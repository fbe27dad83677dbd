"""The transform contract: RGB pairs in, gray pairs out, as torch modules.

A transform is a ``torch.nn.Module`` with
``forward(rgb1, rgb2) -> (gray1, gray2)`` on batches ``(B, 3, H, W)`` float in
``[0, 1]`` returning ``(B, 1, H, W)`` in ``[0, 1]``. It sees both images of a pair
because pairwise transforms (the "-E" variants, Eq. 6's joint rescaling) need them.

Helpers shared by all transforms live here: the pair-joint rescaling of Eq. 6,
the clamped log of Eq. 4, and the one conversion to ``uint8`` used before any
non-differentiable front end.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from bench.config import Range, merge_conf

LOG_FLOOR = 1e-3  # the paper's code clamps image values below at 1e-3 before the log


class Transform(nn.Module):
    """Base class of every RGB-to-gray transform.

    Class attributes a plugin sets:
        name, description: registry name and one line for ``bench list``.
        default_conf: options with defaults; user options merge over them.
        trainable: it has parameters learned by ``bench train``.
        pairwise: its output for one image depends on the other image of the pair
            through a context encoder (not merely through the Eq. 6 rescaling).
        differentiable: gradients flow from output to input and parameters.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    default_conf: ClassVar[dict[str, Any]] = {}
    trainable: ClassVar[bool] = False
    pairwise: ClassVar[bool] = False
    differentiable: ClassVar[bool] = True
    input_kind: ClassVar[str] = "rgb float (B, 3, H, W) in [0, 1]"
    conf_ranges: ClassVar[dict[str, Range]] = {}  # allowed range of numeric options
    conf_choices: ClassVar[dict[str, tuple]] = {}  # allowed values of options that name a method
    memory_per_pixel: ClassVar[float] = 32.0  # peak bytes per pixel of one image (memory estimate)

    def __init__(self, **conf: Any) -> None:
        super().__init__()
        self.conf = merge_conf(self.default_conf, conf, f"transform {self.name!r}", self.conf_ranges,
                               self.conf_choices)

    @classmethod
    def availability(cls) -> str | None:
        return None

    def forward(self, rgb1: torch.Tensor, rgb2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def apply_uint8(self, img1: np.ndarray, img2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Evaluation entry: two ``(H, W, 3)`` uint8 RGB images -> two ``(H, W)`` uint8 grays.

        The default runs :meth:`forward` without gradients between :func:`from_uint8_rgb`
        and :func:`to_uint8`. A transform may override it with an exact integer path
        (Gray does) when that gives the same bytes faster.
        """
        g1, g2 = self.apply_float(img1, img2)
        return to_uint8(g1)[0], to_uint8(g2)[0]

    def apply_float(self, img1: np.ndarray, img2: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`forward` without gradients on two ``(H, W, 3)`` uint8 RGB images: its
        ``(1, 1, H, W)`` outputs before :func:`to_uint8`, which the harness checks
        (``bench.validation.check_transform_output``) since the conversion would clip a NaN
        or an out-of-range value away silently."""
        device = next(self.parameters(), torch.empty(0)).device
        with torch.no_grad():
            # Whatever forward returned, unpacked by the harness's check, which names a misfit.
            out: tuple[torch.Tensor, torch.Tensor] = self(from_uint8_rgb(img1).to(device), from_uint8_rgb(img2).to(device))
        return out

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in self.conf.items())


class LearnedTransform(Transform):
    """A transform whose parameters ``bench train`` learns (``bench.learn``).

    The protocol the trainer relies on, stated here instead of probed for:

    * :attr:`lr_scale` multiplies the configured learning rate (a transform with a
      handful of parameters needs larger steps than a network);
    * :meth:`warm_start` moves the parameters to a sensible start (e.g. "behave like
      Gray") before training, and returns a number to log, or None when there is none;
    * :meth:`training_key` is what of a user's conf, besides the training schedule,
      identifies a trained checkpoint (the options given, by default);
    * :meth:`summary` gives a few interpretable values to log per epoch (SumLog's
      weights), or None;
    * :meth:`es_parameters` are the weights the zeroth-order ``es`` objective perturbs.

    ``(name, conf)`` plus ``state_dict`` rebuild it: ``bench.learn.checkpoint``
    stores them with the proxy, seed, dataset and matcher it was trained for.
    """

    trainable: ClassVar[bool] = True
    #: multiplies the configured transform learning rate (``bench train --lr``)
    lr_scale: ClassVar[float] = 1.0

    def __init__(self, **conf: Any) -> None:
        super().__init__(**conf)
        #: the final local-contrast stage when ``local_contrast`` is on (its parameters
        #: train with the transform's), else None
        self.local_stage = LocalContrast() if self.conf.get("local_contrast") else None

    def output(self, y1: torch.Tensor, y2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The pair's unbounded responses ``(B, 1, H, W)`` x 2 to gray in [0, 1]: the
        ``rescale`` option's pair mapping, then the local-contrast stage if on."""
        o1, o2 = rescale_pair(y1, y2, self.conf["rescale"])
        if self.local_stage is None:
            return o1, o2
        return self.local_stage(o1), self.local_stage(o2)

    def param_groups(self, lr: float) -> list[dict[str, Any]]:
        """The optimiser's parameter groups for a configured learning rate ``lr``: the
        transform's own parameters at ``lr * lr_scale``, and the local-contrast stage's
        three scalars (when on) at ``lr * local_contrast_lr``, or none when that is 0 (the
        stage then stays at its start; gradients still pass through it)."""
        stage = list(self.local_stage.parameters()) if self.local_stage is not None else []
        own = [p for p in self.parameters() if all(p is not q for q in stage)]
        groups = [{"params": own, "lr": lr * float(self.lr_scale)}]
        stage_lr = float(self.conf.get("local_contrast_lr", 0.0))
        if stage and stage_lr > 0:
            groups.append({"params": stage, "lr": lr * stage_lr})
        return groups

    def es_parameters(self) -> list[torch.nn.Parameter]:
        """The weights ``bench train --objective es`` perturbs and steps
        (:mod:`bench.learn.es`): by default those :meth:`param_groups` trains. A
        zeroth-order estimate needs few of them (thousands, not millions): a transform
        whose encoder has millions leaves it at its start by overriding this."""
        return [p for group in self.param_groups(1.0) for p in group["params"]]

    def stage_summary(self) -> dict[str, Any]:
        """:meth:`summary` values of the local-contrast stage (empty without one)."""
        return {"local_contrast": self.local_stage.summary()} if self.local_stage is not None else {}

    def warm_start(self, seed: int = 0) -> float | None:
        return None

    @classmethod
    def training_key(cls, conf: dict[str, Any]) -> dict[str, Any]:
        """The given options, coerced to their defaults' types (:func:`bench.config.merge_conf`),
        as they key a checkpoint: ``-T init_weights=-0.4,0.2,0.4`` (text items) and the TOML
        list ``[-0.4, 0.2, 0.4]`` name one folder."""
        merged = merge_conf(cls.default_conf, conf, f"transform {cls.name!r}", cls.conf_ranges, cls.conf_choices)
        key = {k: merged[k] for k in conf}
        if conf.get("local_contrast"):  # whether and how fast the stage trains, also when left at its default
            key.setdefault("local_contrast_lr", LOCAL_CONTRAST_CONF["local_contrast_lr"])
        return key

    def summary(self) -> dict[str, Any] | None:
        return self.stage_summary() or None


def check_rgb_batch(x: torch.Tensor, who: str) -> None:
    """Raise a clear error unless ``x`` is ``(B, 3, H, W)`` floating point."""
    if not torch.is_tensor(x) or x.ndim != 4 or x.shape[1] != 3 or not x.is_floating_point():
        shape = tuple(x.shape) if torch.is_tensor(x) else type(x).__name__
        raise ValueError(
            f"transform {who!r} expects RGB batches (B, 3, H, W) float in [0, 1], got {shape}"
            f"{'' if not torch.is_tensor(x) else ' ' + str(x.dtype)}; a gray image cannot be "
            "given to an RGB transform (load it as RGB, or use a dataset with colour images)"
        )


def safe_log(x: torch.Tensor, floor: float = LOG_FLOOR) -> torch.Tensor:
    """``log(max(x, floor))``: Eq. 4's log-responses, finite for black pixels."""
    return torch.log(torch.clamp(x, min=floor))


def noise_sigma(rgb: torch.Tensor) -> torch.Tensor:
    """Robust per-image, per-channel estimate of the sensor noise's standard deviation.

    The median absolute difference of horizontal neighbours, scaled to a Gaussian's
    std (1.4826 / sqrt 2): image structure moves few neighbour differences, noise moves
    all of them. No gradient flows through it (it is a property of the data).
    Shapes: ``(B, C, H, W) -> (B, C, 1, 1)``.
    """
    with torch.no_grad():
        d = (rgb[..., :, 1:] - rgb[..., :, :-1]).abs().flatten(2)
        if d.shape[-1] == 0:
            return torch.zeros(*rgb.shape[:2], 1, 1, dtype=rgb.dtype, device=rgb.device)
        return (d.median(dim=-1).values * (1.4826 / 2**0.5)).view(*rgb.shape[:2], 1, 1)


def noise_floor_log(rgb: torch.Tensor, k: float = 2.0, floor: float = LOG_FLOOR) -> torch.Tensor:
    """``log(x + max(floor, k * sigma))``: a log response that does not amplify noise.

    Eq. 4's ``log(max(x, 1e-3))`` multiplies a dark pixel's noise by ``1 / x``, up to
    1000x: on a night image the dark half of the frame, where there is no signal,
    becomes the strongest texture and drowns the lit structure. Adding a floor of
    ``k`` noise standard deviations (:func:`noise_sigma`, per image and channel) caps
    that gain at ``1 / (k sigma)``: pixels well above the noise keep ``log x``'s
    invariance to illumination intensity, pixels inside the noise go flat.
    Shapes: ``(B, C, H, W) -> (B, C, H, W)``.
    """
    eps = torch.clamp(k * noise_sigma(rgb), min=floor)
    return torch.log(rgb.clamp_min(0) + eps)


#: Ways of mapping a pair's unbounded responses to [0, 1] (the ``rescale`` option).
RESCALE_MODES = ("stretch", "eq6")
DEFAULT_RESCALE = "stretch"


def pair_stretch(
    y1: torch.Tensor, y2: torch.Tensor, low: float = 0.005, high: float = 0.995, eps: float = 1e-8
) -> tuple[torch.Tensor, torch.Tensor]:
    """Map the pair's joint ``low``..``high`` quantiles to 0..1, clamp outside.

    Unlike Eq. 6 this keeps the full output range in use: Gray in, nearly Gray out
    (a day image already spans 0..255), where Eq. 6's 3-sigma window compresses its
    contrast and loses features to front ends with absolute thresholds (FAST's,
    viso2's). Affine-invariant like Eq. 6, so a warm start "behave like Gray" holds.
    Shapes: ``(B, 1, H, W)`` x 2 -> ``(B, 1, H, W)`` x 2 in [0, 1]; a constant pair maps to 0.
    """
    both = torch.cat([y1.flatten(1), y2.flatten(1)], dim=1)
    n = both.shape[1]
    # kthvalue, not quantile: quantile refuses inputs above 16M elements (large images).
    lo = both.kthvalue(max(1, min(n, round(low * (n - 1)) + 1)), dim=1).values.view(-1, 1, 1, 1)
    hi = both.kthvalue(max(1, min(n, round(high * (n - 1)) + 1)), dim=1).values.view(-1, 1, 1, 1)
    scale = (hi - lo).clamp_min(eps)
    return torch.clamp((y1 - lo) / scale, 0.0, 1.0), torch.clamp((y2 - lo) / scale, 0.0, 1.0)


def rescale_pair(y1: torch.Tensor, y2: torch.Tensor, mode: str) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``rescale`` option of a transform: ``"stretch"`` (:func:`pair_stretch`) or
    ``"eq6"`` (the paper's :func:`pair_rescale`)."""
    if mode == "stretch":
        return pair_stretch(y1, y2)
    if mode == "eq6":
        return pair_rescale(y1, y2)
    raise ValueError(f"rescale must be one of {RESCALE_MODES}, got {mode!r}")


#: The learned transforms' option of a final local-contrast stage (:class:`LocalContrast`).
#: ``local_contrast_lr`` multiplies the configured learning rate for the stage's three
#: scalars; 0 (the default) keeps them at their start while the transform before the
#: stage trains through it. Trained through kornia-dense-sift for viso2 at 20x, the stage
#: drifted to a gain the teacher's surrogate rewards and viso2 does not (validation:
#: gain 1 -> 3.95, viso2 inliers 253.8 -> 225.1 over three epochs, surrogate 232 -> 252).
#: With the surrogate's responses relative to their image's mean (``score_relative``) the
#: gain drifted less (1 -> 1.9) but the weight moved to the 32 px scale, and viso2 still
#: fell (253.8 -> 239.9 after one epoch, 227.8 after four; surrogate flat at 134-135).
LOCAL_CONTRAST_CONF: dict[str, Any] = {"local_contrast": False, "local_contrast_lr": 0.0}


def local_mean(x: torch.Tensor, cell: int) -> torch.Tensor:
    """A smooth local mean of ``(B, C, H, W)``: means over ``cell`` x ``cell`` tiles,
    bilinearly interpolated back to every pixel (as CLAHE interpolates its tiles'
    mappings). About a Gaussian of sigma ``cell / 2``, at the cost of a pooling: a
    separable Gaussian of that width cost seconds per training batch on a CPU."""
    half = max(1, cell // 2)
    # overlapping tiles (stride half a tile), then a 3x3 smoothing of the tile grid: with
    # disjoint tiles the interpolated mean kinks at tile edges, and ORB lost inliers to it
    # (validation pairs: 80.8 against 93.6)
    tiles = torch.nn.functional.avg_pool2d(x, cell, stride=half, padding=half, ceil_mode=True, count_include_pad=False)
    tiles = torch.nn.functional.avg_pool2d(
        torch.nn.functional.pad(tiles, (1, 1, 1, 1), mode="replicate"), 3, stride=1)
    return torch.nn.functional.interpolate(tiles, size=x.shape[-2:], mode="bilinear", align_corners=False)


class LocalContrast(nn.Module):
    """A differentiable local-contrast stage with three trainable scalars: the spatially
    adaptive step that a per-pixel transform lacks and CLAHE has (a learned transform
    trains them only with ``local_contrast_lr`` > 0).

    Each pixel is standardised against its neighbourhood at a few scales,
    ``z_k = (y - mu_k) / (sd_k + eps)`` with the local mean and standard deviation of
    :func:`local_mean` over ``cell_k``-pixel tiles, the scales mixed with learned softmax
    weights, and squashed: ``out = sigmoid(gain * sum_k a_k z_k)``. ``eps`` (learned,
    > 0) plays CLAHE's clip limit: it caps how far a flat, noisy neighbourhood is
    amplified. It starts at equal scale weights, gain 1 and eps 0.01, a setting chosen
    on 60 cross-condition validation pairs of the synthetic training routes: with Gray
    before it, viso2 got 137 mean inliers there (CLAHE 112) and ORB 94 (CLAHE 94).
    Cells are in pixels of the images given.

    Shapes: ``(B, 1, H, W)`` in [0, 1] -> ``(B, 1, H, W)`` in (0, 1).
    """

    def __init__(self, cells: tuple[int, ...] = (8, 16, 32), gain: float = 1.0, eps: float = 0.01) -> None:
        super().__init__()
        self.cells = tuple(int(c) for c in cells)
        self.scale_logits = nn.Parameter(torch.zeros(len(self.cells)))
        self.log_gain = nn.Parameter(torch.tensor(float(np.log(gain))))
        self.log_eps = nn.Parameter(torch.tensor(float(np.log(eps))))

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        mix = torch.softmax(self.scale_logits, 0)
        eps = self.log_eps.exp()
        z = torch.zeros_like(y)
        moments = torch.cat([y, y * y], 1)
        for a, cell in zip(mix, self.cells):
            mu, mu2 = local_mean(moments, cell).chunk(2, 1)
            sd = (mu2 - mu * mu).clamp_min(0).add(1e-12).sqrt()
            z = z + a * (y - mu) / (sd + eps)
        return torch.sigmoid(self.log_gain.exp() * z)

    def summary(self) -> dict[str, Any]:
        """The stage's learned values, for the training log."""
        mix = torch.softmax(self.scale_logits.detach(), 0)
        return {"scales": {f"{c}px": round(float(a), 3) for c, a in zip(self.cells, mix)},
                "gain": round(float(self.log_gain.detach().exp()), 3),
                "eps": round(float(self.log_eps.detach().exp()), 4)}


def srgb_to_linear(x: torch.Tensor) -> torch.Tensor:
    """Inverse sRGB transfer function (IEC 61966-2-1) on values in [0, 1]."""
    return torch.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def pair_rescale(
    y1: torch.Tensor, y2: torch.Tensor, eps: float = 1e-8
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 6: rescale by the pair's joint mean and std, clamp at 3 sigma, map to [0, 1].

    Args:
        y1, y2: ``(B, 1, H, W)`` unbounded responses of the two images of each pair.

    Returns:
        ``(B, 1, H, W)`` tensors ``0.5 * clamp((y - mu) / (3 sigma), -1, 1) + 0.5``
        where ``mu`` and ``sigma`` are computed per pair over both images together.
        A constant pair (sigma = 0) maps to 0.5.
    """
    both = torch.cat([y1.flatten(1), y2.flatten(1)], dim=1)
    mu = both.mean(dim=1).view(-1, 1, 1, 1)
    sigma = both.std(dim=1, unbiased=False).view(-1, 1, 1, 1)
    scale = 3.0 * sigma + eps
    out1 = 0.5 * torch.clamp((y1 - mu) / scale, -1.0, 1.0) + 0.5
    out2 = 0.5 * torch.clamp((y2 - mu) / scale, -1.0, 1.0) + 0.5
    return out1, out2


def uint8_levels(gray: torch.Tensor) -> torch.Tensor:
    """The one 8-bit quantisation of a gray image in [0, 1] (the rule of :func:`to_uint8`
    and :func:`quantize_uint8`).

    Args:
        gray: a float tensor of any shape, values in [0, 1] (outside: clipped).

    Returns:
        a float tensor of the same shape and device holding the integer level
        ``floor(x * 255 + 0.5)`` in 0..255: rounded to nearest with halves up, as Pillow
        rounds (0.5 gives 128, not numpy's half-to-even 127 or 128 by parity). No gradient.
    """
    return torch.clamp(gray.detach(), 0.0, 1.0).mul(255.0).add(0.5).floor()


def quantize_uint8(gray: torch.Tensor) -> torch.Tensor:
    """``gray`` as a front end sees it, kept as floats: ``uint8_levels(gray) / 255``, same
    shape, device and dtype, no gradient (what the trainer scores a proxy or a surrogate
    on: exactly the bytes :func:`to_uint8` hands the matcher, divided by 255)."""
    return uint8_levels(gray) / 255.0


def to_uint8(gray: torch.Tensor) -> np.ndarray:
    """The one conversion from transform output to a front end's input.

    Args:
        gray: ``(B, 1, H, W)``, ``(1, H, W)`` or ``(H, W)`` in [0, 1].

    Returns:
        ``(B, H, W)`` or ``(H, W)`` uint8: :func:`uint8_levels` (rounded to nearest,
        halves up, as Pillow rounds; values outside [0, 1] clipped).
    """
    g = gray
    if g.ndim == 4:
        g = g[:, 0]
    elif g.ndim == 3:
        g = g[0]
    return uint8_levels(g).to(torch.uint8).cpu().numpy()


def from_uint8_rgb(img: np.ndarray) -> torch.Tensor:
    """``(H, W, 3)`` uint8 RGB array -> ``(1, 3, H, W)`` float32 tensor in [0, 1]."""
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(
            f"expected an RGB image (H, W, 3), got shape {img.shape}; a gray image cannot be "
            "given to an RGB transform"
        )
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).unsqueeze(0).float().div_(255.0)
