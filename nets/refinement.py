"""Monocular refinement: a MiDaS-style encoder-decoder on [1/coarse, RGB] predicting an inverse-distance
residual at full canonical resolution."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .layers import Conv2d, UpsampleBilinear2d
from .padding import Padding
from .resnet import CHANNELS_PER_LAYER, ResNet34

DECODER_CHANNELS = 256


class ResidualConvUnit(nn.Module):
    """MiDaS RCU: x + conv(relu(conv(relu(x)))), 3x3 convs with bias.

    `release=True` is the authors' unit: conv2 has no bias, and the skip adds relu(x), not x
    (their first ReLU runs in place on the unit's input).
    """

    def __init__(self, channels: int, release: bool = False) -> None:
        super().__init__()
        self.release = release
        self.conv1 = Conv2d(channels, channels, 3, bias=True)
        self.conv2 = Conv2d(channels, channels, 3, bias=not release)

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        rx = F.relu(x)
        out = self.conv1(rx, pad)
        return (rx if self.release else x) + self.conv2(F.relu(out), pad)


class FusionBlock(nn.Module):
    """`out = up2(rcu(x + rcu(skip)))`: `(N, C, h, w)` (+ skip of the same shape) -> `(N, C, 2h, 2w)`.

    One RCU is applied twice, where MiDaS's FeatureFusionBlock has two units. This follows the
    authors' release (37.3 M parameters in all); two units would add 1.18 M parameters per block,
    4.7 M over the four blocks. The sharing is part of the architecture the released weights and
    the paper's numbers come from, so we keep it.
    """

    def __init__(self, channels: int, release: bool = False, seam_upsampling: bool = True) -> None:
        super().__init__()
        self.rcu = ResidualConvUnit(channels, release=release)
        self.up = UpsampleBilinear2d(seam=seam_upsampling)

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None = None, pad: Padding | None = None) -> torch.Tensor:
        if skip is not None:
            x = x + self.rcu(skip, pad)
        return self.up(self.rcu(x, pad), pad)


class RefinementNet(nn.Module):
    """`(N, 4, H, W)` = [inverse coarse distance, RGB] -> `(N, 1, H, W)` residual (H, W divisible by 32).

    Encoder: ResNet34 with all four layers and a 4-channel conv1 (ImageNet weights, when loaded,
    skip that conv: its shape differs). Each level is projected to 256 channels by a 3x3 conv
    (`layerK_rn`, no bias), fused coarse to fine by four `FusionBlock`s (1/32 -> 1/2), and the
    output head (3x3 256->128, ReLU, 3x3 128->32, ReLU, x2, 1x1 32->1) has no final activation:
    it predicts a signed residual.

    `release=True` is the authors' network: their residual units (`ResidualConvUnit`) and a 3x3
    padding-aware last conv. `seam=False` ignores the padding rule in the max-pool and the
    upsampling (torch's own borders), as the release's ERP network does; its convs keep the rule.
    """

    def __init__(self, in_channels: int = 4, release: bool = False, seam: bool = True) -> None:
        super().__init__()
        self.encoder = ResNet34(in_channels=in_channels, num_layers=4, seam_pool=seam)
        c = DECODER_CHANNELS
        for k, ch in enumerate(CHANNELS_PER_LAYER):
            self.add_module(f"layer{k + 1}_rn", Conv2d(ch, c, 3))
        for k in range(4):
            self.add_module(f"refinenet{k + 1}", FusionBlock(c, release=release, seam_upsampling=seam))
        self.out_conv1 = Conv2d(c, c // 2, 3, bias=True)
        self.out_conv2 = Conv2d(c // 2, 32, 3, bias=True)
        self.out_up = UpsampleBilinear2d(seam=seam)
        self.out_conv3 = Conv2d(32, 1, 3, bias=True) if release else nn.Conv2d(32, 1, 1)

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        levels = self.encoder(x, pad)
        rn = [getattr(self, f"layer{k + 1}_rn")(f, pad) for k, f in enumerate(levels)]
        path = self.refinenet4(rn[3], None, pad)
        path = self.refinenet3(path, rn[2], pad)
        path = self.refinenet2(path, rn[1], pad)
        path = self.refinenet1(path, rn[0], pad)
        out = F.relu(self.out_conv1(path, pad))
        out = F.relu(self.out_conv2(out, pad))
        out = self.out_up(out, pad)
        return self.out_conv3(out, pad) if isinstance(self.out_conv3, Conv2d) else self.out_conv3(out)
