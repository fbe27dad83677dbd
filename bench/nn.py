"""Network blocks shared by the matcher proxy and the learned transforms.

The proxy (``bench/learn/proxy.py``) and the pairwise context encoder of the "-E"
transforms use the same siamese layout (paper Fig. 2): a shared-weight feature
branch applied to each image, channel concatenation, a second stack of blocks
and a final convolution whose kernel covers the whole remaining feature map, so
it acts as a fully-connected projection to ``out_channels`` scalars.

Every non-residual convolution has stride 2 and so halves the resolution; the
residual blocks keep it. The final kernel size is derived from the input image
size with :func:`siamese_output_size` instead of being a magic constant.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.nn import functional as F


def conv_block(
    in_channels: int,
    out_channels: int,
    kernel_size: int | tuple[int, int] = 3,
    stride: int = 1,
    norm: bool = True,
    act: bool = True,
) -> nn.Sequential:
    """Conv (``same``-style padding) -> optional BatchNorm -> optional PReLU.

    Replicate padding rather than zeros: the inputs are images whose borders carry
    no special meaning, and (unlike reflection) it works on feature maps of any size,
    down to 1x1, which small test images reach.
    """
    k = (kernel_size, kernel_size) if isinstance(kernel_size, int) else tuple(kernel_size)
    layers: list[nn.Module] = [
        nn.Conv2d(
            in_channels,
            out_channels,
            k,
            stride=stride,
            padding=(k[0] // 2, k[1] // 2),
            padding_mode="replicate",
            bias=True,
        )
    ]
    if norm:
        layers.append(nn.BatchNorm2d(out_channels))
    if act:
        layers.append(nn.PReLU())
    return nn.Sequential(*layers)


class ResidualBlock(nn.Module):
    """``x + f(x)`` with ``f`` two 3x3 conv blocks (BatchNorm, PReLU); shape-preserving.

    Shapes: ``(B, C, H, W) -> (B, C, H, W)``.
    """

    def __init__(self, channels: int, inner_channels: int | None = None) -> None:
        super().__init__()
        inner = inner_channels or channels
        self.body = nn.Sequential(conv_block(channels, inner, 3), conv_block(inner, channels, 3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


def _halve(n: int) -> int:
    # Output length of a stride-2 conv with odd kernel k and padding k // 2.
    return (n + 1) // 2


def siamese_output_size(image_size: tuple[int, int], num_stride2: int) -> tuple[int, int]:
    """Spatial size ``(h, w)`` left after ``num_stride2`` halving convolutions."""
    h, w = int(image_size[0]), int(image_size[1])
    for _ in range(num_stride2):
        h, w = _halve(h), _halve(w)
    return h, w


class SiameseNet(nn.Module):
    """Two-image network: shared feature branch, concatenation, head, FC-as-conv.

    Args:
        in_channels: channels of each input image (1 for gray, 3 for RGB).
        out_channels: size of the output vector.
        image_size: ``(H, W)`` the final kernel is sized for. Inputs of another size
            still work: the last feature map is average-pooled to the kernel size
            first (documented approximation; training and use at one size avoid it).
        init_channels: channels of the first block; doubled by each later block.
        feature_blocks: conv + residual blocks in the shared branch.
        concat_blocks: conv + residual blocks after concatenation.
        max_channels: cap on the channel count.

    Forward shapes: ``(B, in_channels, H, W)`` x 2 -> ``(B, out_channels)``.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        image_size: tuple[int, int],
        init_channels: int = 8,
        feature_blocks: int = 3,
        concat_blocks: int = 3,
        max_channels: int = 64,
    ) -> None:
        super().__init__()
        if feature_blocks < 1 or concat_blocks < 0:
            raise ValueError("SiameseNet needs at least one feature block and concat_blocks >= 0")
        self.image_size = (int(image_size[0]), int(image_size[1]))
        features: list[nn.Module] = [
            conv_block(in_channels, init_channels, 5, stride=2),
            ResidualBlock(init_channels),
        ]
        ch = init_channels
        for _ in range(1, feature_blocks):
            new = min(2 * ch, max_channels)
            features += [conv_block(ch, new, 3, stride=2), ResidualBlock(new)]
            ch = new
        self.features = nn.Sequential(*features)
        ch *= 2  # after concatenating the two branches
        head: list[nn.Module] = []
        for _ in range(concat_blocks):
            new = min(2 * ch, max_channels)
            head += [conv_block(ch, new, 3, stride=2), ResidualBlock(new)]
            ch = new
        self.head = nn.Sequential(*head)
        self.final_kernel = siamese_output_size(self.image_size, feature_blocks + concat_blocks)
        # No padding: the kernel covers the whole map, i.e. a fully-connected layer.
        self.project = nn.Conv2d(ch, out_channels, self.final_kernel, bias=True)

    def forward(self, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
        return self.compare(self.features(x1), self.features(x2))

    def compare(self, f1: torch.Tensor, f2: torch.Tensor) -> torch.Tensor:
        """The part after the shared branch: ``self.features`` maps of two images
        ``(B, C, h, w)`` x 2 -> ``(B, out_channels)``. With :meth:`forward` split this
        way, a caller comparing one image with several others runs its branch once."""
        f = self.head(torch.cat([f1, f2], dim=1))
        if tuple(f.shape[-2:]) != self.final_kernel:
            f = F.adaptive_avg_pool2d(f, self.final_kernel)
        return self.project(f).flatten(1)


class PixelMLP(nn.Module):
    """Per-pixel MLP as 1x1 convolutions with PReLU (paper Sec. III-C).

    ``layers`` hidden layers of ``channels`` each, then a linear 1x1 projection.
    Shapes: ``(B, in_channels, H, W) -> (B, out_channels, H, W)``; with ``context``
    ``(B, K)``, the last ``K`` of ``in_channels`` are that per-image vector at every pixel.

    The parameters are 1x1 ``Conv2d`` and ``PReLU`` modules (checkpoints hold them), but
    the forward pass is matrix products over pixel blocks of :attr:`block` pixels in
    channels-last order: each block's activations stay in cache, where the 1x1
    convolutions on whole ``(B, 16, H, W)`` maps are memory-bound on a CPU (the MLP-E
    training step's speed-up: docs/experiments/2026-12-16-training-throughput.md); the same
    function to float rounding. A context vector enters as a per-image bias of the first
    layer, ``W_x x + (W_c c + b)``, instead of being broadcast to every pixel first.
    """

    block = 16384

    def __init__(self, in_channels: int, out_channels: int = 1, channels: int = 16, layers: int = 5) -> None:
        super().__init__()
        mods: list[nn.Module] = []
        ch = in_channels
        for _ in range(layers):
            mods += [nn.Conv2d(ch, channels, 1), nn.PReLU()]
            ch = channels
        mods.append(nn.Conv2d(ch, out_channels, 1))
        self.net = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        convs = [m for m in self.net if isinstance(m, nn.Conv2d)]
        acts = [m for m in self.net if isinstance(m, nn.PReLU)]
        b, c, h, w = x.shape
        first = convs[0].weight.flatten(1)
        k = 0 if context is None else context.shape[1]
        if c + k != first.shape[1]:
            raise ValueError(f"PixelMLP: {c} image channels + {k} context values, expected {first.shape[1]} inputs")
        bias = convs[0].bias.expand(b, -1) if context is None else F.linear(context, first[:, c:], convs[0].bias)
        weights = [first[:, :c]] + [m.weight.flatten(1) for m in convs[1:]]
        if b == 0 or h * w == 0:
            return x.new_zeros(b, convs[-1].out_channels, h, w) + 0 * bias.sum()
        pixels = x.permute(0, 2, 3, 1).reshape(b, h * w, c)
        out = []
        for i in range(b):
            for chunk in pixels[i].split(self.block):
                y = chunk
                for j, wj in enumerate(weights):
                    y = F.linear(y, wj, bias[i] if j == 0 else convs[j].bias)
                    if j < len(acts):
                        y = F.prelu(y, acts[j].weight)
                out.append(y)
        return torch.cat(out).view(b, h, w, -1).permute(0, 3, 1, 2).contiguous()


def to_signed(x: torch.Tensor) -> torch.Tensor:
    """Map [0, 1] images to [-1, 1], the input range the networks are initialised for."""
    return x * 2.0 - 1.0


def num_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def l1_normalize(w: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``w / ||w||_1`` along dim 1; shapes ``(B, K) -> (B, K)``."""
    return w / w.abs().sum(dim=1, keepdim=True).clamp_min(eps)




# --- the pairwise context encoder of the "-E" transforms -----------------------

#: Options of the pairwise context encoder shared by SumLog-E and MLP-E
#: (paper: the proxy's siamese layout on RGB pairs, 32 initial channels, at most 256).
ENCODER_CONF: dict[str, Any] = {
    "image_size": [192, 640],
    "encoder_init_channels": 32,
    "encoder_feature_blocks": 3,
    "encoder_concat_blocks": 3,
    "encoder_max_channels": 256,
}


class ContextEncoder(nn.Module):
    """The "-E" context encoder: an RGB pair -> ``(B, out_channels)`` raw values.

    Inputs are area-resized to ``image_size`` first, so the encoder sees the same
    scale whatever resolution the transform is applied at (a training preset may
    give it a small ``image_size`` to save compute; the per-pixel part of the
    transform still runs at full resolution).

    Shapes: ``(B, 3, H, W)`` x 2 (any ``H, W``) -> ``(B, out_channels)``.
    """

    def __init__(self, conf: dict[str, Any], out_channels: int = 3) -> None:
        super().__init__()
        self.image_size = (int(conf["image_size"][0]), int(conf["image_size"][1]))
        self.net = SiameseNet(
            3,
            out_channels,
            self.image_size,
            init_channels=int(conf["encoder_init_channels"]),
            feature_blocks=int(conf["encoder_feature_blocks"]),
            concat_blocks=int(conf["encoder_concat_blocks"]),
            max_channels=int(conf["encoder_max_channels"]),
        )

    def start_at(self, values: torch.Tensor, bias_scale: float = 0.1, weight_scale: float = 1e-3) -> None:
        """Start every pair near ``bias_scale * values`` ``(out_channels,)``: the final
        projection's bias set to it, its weights scaled by ``weight_scale``.

        The raw outputs at the default layout are about 0.65 in training mode (BatchNorm
        normalises by the batch) and 0.006 in eval mode (measured on synthetic pairs), so
        with the defaults the pair-dependent part starts at about 1 % of the bias in both;
        the projection still learns at the full rate and grows it where that helps."""
        project = self.net.project
        with torch.no_grad():
            project.weight.mul_(weight_scale)
            project.bias.copy_(bias_scale * values.to(project.bias))

    def forward(self, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
        if tuple(x1.shape[-2:]) != self.image_size:
            x1 = F.interpolate(x1, size=self.image_size, mode="area")
            x2 = F.interpolate(x2, size=self.image_size, mode="area")
        return self.net(x1, x2)


def make_encoder(conf: dict[str, Any], out_channels: int = 3) -> ContextEncoder:
    """The context encoder configured by a transform's ``encoder_*`` options."""
    return ContextEncoder(conf, out_channels)


__all__ = [
    "ENCODER_CONF",
    "ContextEncoder",
    "PixelMLP",
    "ResidualBlock",
    "SiameseNet",
    "conv_block",
    "l1_normalize",
    "make_encoder",
    "num_parameters",
    "siamese_output_size",
    "to_signed",
]
