"""ResNet34 of padding-aware convs, with torchvision's state_dict keys, and a loader for its files.

No torchvision at run time: a local `resnet34-*.pth` (ImageNet) loads by key through
`load_resnet34_weights`; the default is torchvision's random initialisation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from .layers import Conv2d, MaxPool2d
from .padding import Padding

BLOCKS_PER_LAYER = (3, 4, 6, 3)
CHANNELS_PER_LAYER = (64, 128, 256, 512)


class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual; `(N, C, H, W)` -> `(N, planes, H/stride, W/stride)`."""

    CONV_BN = (("conv1", "bn1"), ("conv2", "bn2"), ("downsample.0", "downsample.1"))

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = Conv2d(inplanes, planes, 3, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = Conv2d(planes, planes, 3)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample: nn.Module | None = None
        if stride != 1 or inplanes != planes:
            # A strided 1x1 conv reads one texel per output: no padding rule needed.
            self.downsample = nn.Sequential(
                nn.Conv2d(inplanes, planes, 1, stride=stride, bias=False), nn.BatchNorm2d(planes)
            )

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x, pad)))
        out = self.bn2(self.conv2(out, pad))
        return self.relu(out + identity)


class ResLayer(nn.Module):
    """`num_blocks` BasicBlocks; children named "0", "1", ... as torchvision's nn.Sequential."""

    def __init__(self, inplanes: int, planes: int, num_blocks: int, stride: int) -> None:
        super().__init__()
        for i in range(num_blocks):
            self.add_module(str(i), BasicBlock(inplanes if i == 0 else planes, planes, stride if i == 0 else 1))

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        for block in self.children():
            x = block(x, pad)
        return x


class ResNet34(nn.Module):
    """ResNet34 trunk without the classifier: conv1 (7x7 s2), bn1, max-pool, layer1..layer{num_layers}.

    `forward(x (N, in_channels, H, W), pad) -> [f1, ..., f_num_layers]` with f_k of
    `CHANNELS_PER_LAYER[k-1]` channels at resolution 1/2^(k+1) (H, W divisible by 2^(num_layers+1)).
    `seam_pool=False` gives the max-pool torch's own padding instead of the rule's (the release's ERP).
    """

    CONV_BN = (("conv1", "bn1"),)

    def __init__(self, in_channels: int = 3, num_layers: int = 4, seam_pool: bool = True) -> None:
        super().__init__()
        if not 1 <= num_layers <= 4:
            raise ValueError(f"num_layers must be in 1..4, got {num_layers}")
        self.num_layers = num_layers
        self.conv1 = Conv2d(in_channels, 64, 7, stride=2)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = MaxPool2d(3, 2, seam=seam_pool)
        inplanes = 64
        for k in range(num_layers):
            planes = CHANNELS_PER_LAYER[k]
            layer = ResLayer(inplanes, planes, BLOCKS_PER_LAYER[k], 1 if k == 0 else 2)
            self.add_module(f"layer{k + 1}", layer)
            inplanes = planes
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """torchvision's initialisation: Kaiming-normal (fan_out) convs, BN weight 1, bias 0."""
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> list[torch.Tensor]:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x, pad))), pad)
        outs = []
        for k in range(self.num_layers):
            x = getattr(self, f"layer{k + 1}")(x, pad)
            outs.append(x)
        return outs


@dataclass
class WeightsReport:
    """What `load_resnet34_weights` did, by state_dict key."""

    loaded: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)  # in the module, not in the file
    unexpected: list[str] = field(default_factory=list)  # in the file, not in the module
    mismatched: list[str] = field(default_factory=list)  # in both, different shapes: kept random

    def __str__(self) -> str:
        def show(keys: list[str]) -> str:
            return ", ".join(keys[:6]) + (f", ... ({len(keys)})" if len(keys) > 6 else "")

        return (
            f"loaded {len(self.loaded)} tensors; missing [{show(self.missing)}]; "
            f"unexpected [{show(self.unexpected)}]; shape-mismatched [{show(self.mismatched)}]"
        )


def load_resnet34_weights(module: ResNet34, path: str | Path) -> WeightsReport:
    """Copy a torchvision ResNet34 state_dict file (e.g. ImageNet `resnet34-b627a593.pth`) into `module`.

    Loaded with `torch.load(weights_only=True)`. Keys the module lacks (fc.*, deeper layers) are
    reported as unexpected, keys the file lacks (e.g. `num_batches_tracked` in old files) as
    missing, and shape mismatches (the refinement encoder's 4-channel conv1) are left at their
    random initialisation and reported.
    """
    if not isinstance(module, ResNet34):
        raise TypeError(f"module must be a ResNet34, got {type(module).__name__}")
    state = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(state, dict):
        raise ValueError(f"{path} does not hold a state_dict (got {type(state).__name__})")
    own = module.state_dict()
    report = WeightsReport()
    to_load = {}
    for key, value in state.items():
        if key not in own:
            report.unexpected.append(key)
        elif tuple(value.shape) != tuple(own[key].shape):
            report.mismatched.append(key)
        else:
            to_load[key] = value
            report.loaded.append(key)
    report.missing = [k for k in own if k not in state]
    module.load_state_dict(to_load, strict=False)
    return report
