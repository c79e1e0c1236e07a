"""Padding-aware layers: each written once, told the representation by the padding rule at call time.

`layer(x, pad)` with `pad` an `ErpPadding`, a `CubeFaces` or None (plain zeros). The conv
classes subclass torch's, so parameter names (and torchvision's ResNet keys) are unchanged.
Kernel sizes are odd and padding is "same" (k // 2); what the rule leaves unpadded the op pads
itself: zeros for convs (ERP latitude, 3D hypothesis axis), -inf for max-pool, clamping for
bilinear upsampling.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .padding import Padding, pad_or_default


class Conv2d(nn.Conv2d):
    """`(N, C, H, W)` -> `(N, C', H/s, W/s)`; a k x k conv with "same" padding from the rule."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1, bias: bool = False):
        if kernel_size % 2 != 1:
            raise ValueError(f"kernel_size must be odd, got {kernel_size}")
        super().__init__(in_channels, out_channels, kernel_size, stride=stride, padding=0, bias=bias)

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:  # type: ignore[override]
        x, rest = pad_or_default(pad, x, self.kernel_size[0] // 2)
        return F.conv2d(x, self.weight, self.bias, self.stride, rest)


class Conv3d(nn.Conv3d):
    """`(N, C, D, H, W)` -> `(N, C', D/s, H/s, W/s)`; spatial padding per hypothesis slice from the
    rule, zeros along the hypothesis axis."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1, bias: bool = False):
        if kernel_size % 2 != 1:
            raise ValueError(f"kernel_size must be odd, got {kernel_size}")
        super().__init__(in_channels, out_channels, kernel_size, stride=stride, padding=0, bias=bias)

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:  # type: ignore[override]
        p = self.kernel_size[0] // 2
        x, (ph, pw) = pad_or_default(pad, x, p)
        if _single_cpu_volume(x, self.weight):
            return torch.ops.aten.mkldnn_convolution(x, self.weight, self.bias, [p, ph, pw], self.stride, [1] * 3, 1)
        return F.conv3d(x, self.weight, self.bias, self.stride, (p, ph, pw))


def _single_cpu_volume(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether torch would run this 3D conv on its im2col path though oneDNN can: for one float32
    volume (evaluation and `predict` run batch 1) of few channels, its heuristic (N*C*D*H <= 20480)
    skips oneDNN, which computes the same convolution far faster (bench/RESULTS.md). Under autocast
    torch's own dispatch keeps its casts."""
    return (
        x.device.type == "cpu"
        and x.shape[0] == 1
        and x.dtype == weight.dtype == torch.float32
        and torch.backends.mkldnn.is_available()
        and torch.backends.mkldnn.enabled
        and not torch.is_autocast_enabled("cpu")
    )


class MaxPool2d(nn.Module):
    """`(N, C, H, W)` -> `(N, C, H/s, W/s)`; neighbours' real values in the padding (cube culled
    neighbours give 0, harmless after a ReLU), -inf where the rule has no neighbour.

    `seam=False` ignores the padding rule (-inf on every side): the release's ERP max-pool.
    """

    def __init__(self, kernel_size: int = 3, stride: int = 2, seam: bool = True) -> None:
        super().__init__()
        self.kernel_size = kernel_size
        self.stride = stride
        self.seam = seam

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        x, rest = pad_or_default(pad if self.seam else None, x, self.kernel_size // 2)
        return F.max_pool2d(x, self.kernel_size, self.stride, rest)


class UpsampleBilinear2d(nn.Module):
    """`(N, C, H, W)` -> `(N, C, 2H, 2W)`, bilinear (align_corners=False) across seams: pad 1 from
    the rule, upsample x2, crop 2 where padded (borders without a neighbour clamp, as torch).

    `seam=False` ignores the padding rule (torch's clamped borders everywhere): the release's ERP
    upsampling.
    """

    def __init__(self, seam: bool = True) -> None:
        super().__init__()
        self.seam = seam

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        h, w = x.shape[-2:]
        xp, (rh, rw) = pad_or_default(pad if self.seam else None, x, 1)
        y = F.interpolate(xp, scale_factor=2.0, mode="bilinear", align_corners=False)
        ch, cw = 2 * (1 - rh), 2 * (1 - rw)
        return y[..., ch : ch + 2 * h, cw : cw + 2 * w]


def upsample_nearest(x: torch.Tensor, scale: int) -> torch.Tensor:
    """`(N, C, *S)` -> `(N, C, *(scale * S))`: nearest needs no neighbours, so no padding rule."""
    return F.interpolate(x, scale_factor=float(scale), mode="nearest")


def clamp_min_straight_through(x: torch.Tensor, lo: float) -> torch.Tensor:
    """`x.clamp(min=lo)` forward, identity backward.

    For floors that keep a value in range (the refined inverse distance at 1/d_max, distances
    inside a log): a hard clamp gives no gradient below its floor, so a prediction that
    overshoots stays stuck there.
    """
    return x + (x.clamp(min=lo) - x).detach()


def fold_batch_norms(module: nn.Module) -> int:
    """Fold every eval-mode BatchNorm that follows a conv into that conv (in place); returns how many.

    Modules list their pairs in a `CONV_BN` attribute of (conv path, bn path); the BN becomes an
    Identity and the conv gains the bias. Exact up to rounding in eval mode, one kernel fewer per
    pair; the module must not be trained afterwards (its BN statistics are gone).
    """
    count = 0
    for m in list(module.modules()):
        for conv_path, bn_path in getattr(m, "CONV_BN", ()):
            try:
                conv, bn = m.get_submodule(conv_path), m.get_submodule(bn_path)
            except AttributeError:  # an optional pair (e.g. no downsample)
                continue
            if not isinstance(bn, nn.modules.batchnorm._BatchNorm):
                continue  # already folded
            with torch.no_grad():
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
                conv.weight = nn.Parameter(conv.weight * scale.reshape(-1, *[1] * (conv.weight.dim() - 1)))
                conv.bias = nn.Parameter((bias - bn.running_mean) * scale + bn.bias)
            parent_path, _, name = bn_path.rpartition(".")
            setattr(m.get_submodule(parent_path) if parent_path else m, name, nn.Identity())
            count += 1
    return count
