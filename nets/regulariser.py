"""Cost-volume regularisation: MVSNet's 3D U-Net, soft-argmin over distances, learned view weighting."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .layers import Conv3d, upsample_nearest
from .padding import Padding


class ConvBnReLU3d(nn.Module):
    """3x3x3 padding-aware conv + BatchNorm3d + ReLU."""

    CONV_BN = (("conv", "bn"),)

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv = Conv3d(in_channels, out_channels, 3, stride)
        self.bn = nn.BatchNorm3d(out_channels)

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        return F.relu(self.bn(self.conv(x, pad)), inplace=True)


class UpConvBnReLU3d(ConvBnReLU3d):
    """Nearest x2 upsampling of (D, H, W), then ConvBnReLU3d (the paper's replacement of MVSNet's
    transposed convs: exact x2 sizes without output padding)."""

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        return super().forward(upsample_nearest(x, 2), pad)


class CostRegulariser(nn.Module):
    """MVSNet 3D U-Net: `(N, G, D, H, W)` cost volume -> `(N, 1, D, H, W)` logits.

    D, H and W must be divisible by 8. Channels base, 2 base, 4 base, 8 base at 1, 1/2, 1/4, 1/8;
    skips are additions. Layer names follow MVSNet (conv0..conv11, prob). `seam_padding=False`
    ignores the padding rule (zeros on all three axes): the release's ERP regulariser, whose
    circular pad lost its mode and pads zeros.
    """

    def __init__(self, in_channels: int = 8, base: int = 8, seam_padding: bool = True) -> None:
        super().__init__()
        self.seam_padding = seam_padding
        b = base
        self.conv0 = ConvBnReLU3d(in_channels, b)
        self.conv1 = ConvBnReLU3d(b, 2 * b, stride=2)
        self.conv2 = ConvBnReLU3d(2 * b, 2 * b)
        self.conv3 = ConvBnReLU3d(2 * b, 4 * b, stride=2)
        self.conv4 = ConvBnReLU3d(4 * b, 4 * b)
        self.conv5 = ConvBnReLU3d(4 * b, 8 * b, stride=2)
        self.conv6 = ConvBnReLU3d(8 * b, 8 * b)
        self.conv7 = UpConvBnReLU3d(8 * b, 4 * b)
        self.conv9 = UpConvBnReLU3d(4 * b, 2 * b)
        self.conv11 = UpConvBnReLU3d(2 * b, b)
        self.prob = Conv3d(b, 1, 3, bias=True)

    def forward(self, volume: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        pad = pad if self.seam_padding else None
        c0 = self.conv0(volume, pad)
        c2 = self.conv2(self.conv1(c0, pad), pad)
        c4 = self.conv4(self.conv3(c2, pad), pad)
        x = self.conv6(self.conv5(c4, pad), pad)
        x = c4 + self.conv7(x, pad)
        x = c2 + self.conv9(x, pad)
        x = c0 + self.conv11(x, pad)
        return self.prob(x, pad)


def soft_argmin(logits: torch.Tensor, distances: torch.Tensor, *, log: bool = False) -> torch.Tensor:
    """Expected distance under softmax(logits) over hypotheses; with `log`, the exponential of the
    expected log distance (the probability-weighted geometric mean of the hypotheses).

    logits `(N, D, ...)`, distances `(D,)` or `(N, D)` -> `(N, 1, ...)`; computed in float32 or
    wider (softmax under float16 autocast would lose the far planes). The hypotheses are dense
    near and sparse far, so a broad or two-peaked distribution pulls the plain expectation toward
    the far planes; the log one weighs a factor of distance the same at every range.
    """
    dtype = torch.promote_types(logits.dtype, torch.float32)
    prob = torch.softmax(logits.to(dtype), dim=1)
    d = distances.to(dtype)
    d = (
        d.reshape(1, -1, *([1] * (logits.dim() - 2)))
        if d.dim() == 1
        else d.reshape(*d.shape, *([1] * (logits.dim() - 2)))
    )
    if log:
        return torch.exp((prob * torch.log(d)).sum(dim=1, keepdim=True))
    return (prob * d).sum(dim=1, keepdim=True)


class ViewWeighting(nn.Module):
    """Learned fusion of per-source cost volumes: `(B, V, *S, G, *R)` -> `(B, *S, G, *R)`.

    ERP volumes are `(B, V, G, D, H, W)` (`group_dim=2`), cube ones `(B, V, 6, G, D, W, W)`
    (`group_dim=3`). A per-voxel MLP over the G group similarities (G -> 16 -> G -> 1, ReLUs,
    the release's) scores each source; a softmax over the V sources weights their sum.
    `seen (B, V, *S, *R)` bool, where given, keeps a source out of the voxels it did not see (a
    voxel no source saw gets zeros).
    """

    def __init__(self, groups: int = 8, hidden: int = 16) -> None:
        super().__init__()
        self.fc1 = nn.Linear(groups, hidden)
        self.fc2 = nn.Linear(hidden, groups)
        self.fc3 = nn.Linear(groups, 1)

    def scores(self, volume: torch.Tensor) -> torch.Tensor:
        """`(M, G, L)` -> `(M, 1, L)`: each Linear applied per voxel as a 1x1 conv1d (no transpose)."""
        x = F.relu(F.conv1d(volume, self.fc1.weight[..., None], self.fc1.bias))
        x = F.relu(F.conv1d(x, self.fc2.weight[..., None], self.fc2.bias))
        return F.conv1d(x, self.fc3.weight[..., None], self.fc3.bias)

    def forward(self, volume: torch.Tensor, seen: torch.Tensor | None = None, group_dim: int = 2) -> torch.Tensor:
        lead, g, rest = volume.shape[:group_dim], volume.shape[group_dim], volume.shape[group_dim + 1 :]
        logits = self.scores(volume.reshape(-1, g, rest.numel()))
        logits = logits.reshape(*lead, 1, *rest).float()
        if seen is not None:
            seen = seen.reshape(*lead, 1, *rest)
            logits = logits.masked_fill(~seen, -1e4)  # finite: a voxel no source saw stays NaN-free
        weights = torch.softmax(logits, dim=1)
        if seen is not None:
            weights = weights * seen
        return (weights.to(volume.dtype) * volume).sum(dim=1)
