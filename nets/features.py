"""Feature extractor: ResNet34 conv1..layer3, each level brought to 1/4 resolution, 128 channels."""

from __future__ import annotations

import torch
from torch import nn

from .padding import Padding
from .resnet import ResNet34

FEATURE_CHANNELS = 128


class FeatureNet(nn.Module):
    """`(N, 3, H, W)` -> `(N, 128, H/4, W/4)` features (H, W divisible by 16).

    layer1 (1/4, 64 ch), layer2 (1/8, 128 ch) and layer3 (1/16, 256 ch) go through transposed
    convs of kernel = stride = 1, 2, 4 to 32 + 32 + 64 channels at 1/4 and are concatenated. A
    transposed conv with kernel == stride writes each output texel from exactly one input
    texel, so it needs no padding rule and is exactly shift-equivariant. `feature_mixing` adds the
    cube model's 1x1 conv after the concatenation. `seam_pool=False`: the release's ERP max-pool
    (see `ResNet34`).
    """

    def __init__(self, feature_mixing: bool = False, seam_pool: bool = True) -> None:
        super().__init__()
        self.backbone = ResNet34(in_channels=3, num_layers=3, seam_pool=seam_pool)
        self.head1 = nn.ConvTranspose2d(64, 32, kernel_size=1, stride=1)
        self.head2 = nn.ConvTranspose2d(128, 32, kernel_size=2, stride=2)
        self.head3 = nn.ConvTranspose2d(256, 64, kernel_size=4, stride=4)
        self.mix = nn.Conv2d(FEATURE_CHANNELS, FEATURE_CHANNELS, 1) if feature_mixing else None

    def forward(self, images: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        f1, f2, f3 = self.backbone(images, pad)
        out = torch.cat([self.head1(f1), self.head2(f2), self.head3(f3)], dim=1)
        return out if self.mix is None else self.mix(out)
