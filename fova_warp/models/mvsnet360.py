"""The paper's 360MVSNet baseline, re-implemented on our kernels (supplementary, "360MVSNet").

360MVSNet is CasMVSNet on ERP images: a three-level feature pyramid, a sweep per level with
CasMVSNet's per-channel cost and one MVSNet regulariser per stage, reciprocal-tangent hypotheses
in the first stage (as the paper ran it) and UCS-Net's uncertainty-aware ranges after
(`fova_warp.models.parts`). Features are the paper's upgrade (ResNet34 f1, f2, f3, each reduced by one
stride-1 conv to 8, 16, 32 channels) or CasMVSNet's FCN. ERP only; no refinement; ERA is a
training switch (`train.era`), so the presets `360mvsnet` and `360mvsnet-no-era` differ only there.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from fova_warp.models.config import ModelConfig, check_cascade_config
from fova_warp.models.parts import check_inputs, pooled_valid, prepare_views, sweep_stages
from fova_warp.nets import (
    Conv2d,
    CostRegulariser,
    ErpPadding,
    Padding,
    ResNet34,
    UpsampleBilinear2d,
    load_resnet34_weights,
    upsample_nearest,
)
from fova_warp.ops.sweep import inverse_distances, reciprocal_tangent_distances

__all__ = ["MVSNet360", "ResNetPyramid", "FCNPyramid", "PYRAMID_CHANNELS"]

PYRAMID_CHANNELS = (32, 16, 8)  # stage features at image strides 16, 8, 4 (CasMVSNet's 32/16/8)


class ConvBnReLU2d(nn.Module):
    """k x k padding-aware conv (no bias) + BatchNorm2d + ReLU: `(N, C, H, W)` -> `(N, C', H/s, W/s)`."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int = 3, stride: int = 1) -> None:
        super().__init__()
        self.conv = Conv2d(in_channels, out_channels, kernel_size, stride)
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        return torch.relu(self.bn(self.conv(x, pad)))


class ConvChain(nn.ModuleList):
    """Padding-aware layers applied in order (an nn.Sequential that passes the padding rule on)."""

    def forward(self, x: torch.Tensor, pad: Padding | None = None) -> torch.Tensor:
        for layer in self:
            x = layer(x, pad)
        return x


class ResNetPyramid(nn.Module):
    """`(N, 3, H, W)` -> `[(N, 32, H/16, W/16), (N, 16, H/8, W/8), (N, 8, H/4, W/4)]`, coarse to fine.

    ResNet34 conv1..layer3 (the FeatureNet's trunk, torchvision keys) gives f1, f2, f3 at 1/4,
    1/8, 1/16 with 64, 128, 256 channels; a 3x3 stride-1 conv reduces each to 8, 16, 32.
    """

    def __init__(self) -> None:
        super().__init__()
        self.backbone = ResNet34(in_channels=3, num_layers=3)
        self.reduce1 = Conv2d(64, PYRAMID_CHANNELS[2], 3)
        self.reduce2 = Conv2d(128, PYRAMID_CHANNELS[1], 3)
        self.reduce3 = Conv2d(256, PYRAMID_CHANNELS[0], 3)

    def forward(self, images: torch.Tensor, pad: Padding | None = None) -> list[torch.Tensor]:
        f1, f2, f3 = self.backbone(images, pad)
        return [self.reduce3(f3, pad), self.reduce2(f2, pad), self.reduce1(f1, pad)]


class FCNPyramid(nn.Module):
    """CasMVSNet's FCN feature pyramid: `(N, 3, H, W)` -> the same three levels as `ResNetPyramid`.

    Its layers (8-, 16-, 32-channel ConvBnReLU blocks, the 5x5 stride-2 convs between them, a
    1x1 output at the coarsest level and a top-down path of nearest x2 upsampling plus 1x1 lateral
    convs with 3x3 outputs of 16 and 8 channels) as CasMVSNet builds them, with one change: two
    5x5 stride-2 ConvBnReLUs in front move its finest level from full resolution to 1/4, because
    our stages sweep at 1/16, 1/8, 1/4 (CasMVSNet's at 1/4, 1/2, 1).
    """

    def __init__(self) -> None:
        super().__init__()
        c3, c2, c1 = PYRAMID_CHANNELS
        self.stem = ConvChain([ConvBnReLU2d(3, c1, 5, 2), ConvBnReLU2d(c1, c1, 5, 2)])
        self.conv0 = ConvChain([ConvBnReLU2d(c1, c1), ConvBnReLU2d(c1, c1)])
        self.conv1 = ConvChain([ConvBnReLU2d(c1, c2, 5, 2), ConvBnReLU2d(c2, c2), ConvBnReLU2d(c2, c2)])
        self.conv2 = ConvChain([ConvBnReLU2d(c2, c3, 5, 2), ConvBnReLU2d(c3, c3), ConvBnReLU2d(c3, c3)])
        self.out1 = nn.Conv2d(c3, c3, 1, bias=False)
        self.inner1 = nn.Conv2d(c2, c3, 1)
        self.inner2 = nn.Conv2d(c1, c3, 1)
        self.out2 = Conv2d(c3, c2, 3)
        self.out3 = Conv2d(c3, c1, 3)

    def forward(self, images: torch.Tensor, pad: Padding | None = None) -> list[torch.Tensor]:
        c0 = self.conv0(self.stem(images, pad), pad)
        c1 = self.conv1(c0, pad)
        c2 = self.conv2(c1, pad)
        intra = upsample_nearest(c2, 2) + self.inner1(c1)
        f8 = self.out2(intra, pad)
        intra = upsample_nearest(intra, 2) + self.inner2(c0)
        return [self.out1(c2), f8, self.out3(intra, pad)]


class MVSNet360(nn.Module):
    """360MVSNet-style cascade on ERP (`architecture: 360mvsnet`).

    `forward(images, valid, canon_to_world)` takes FovaDepth's ERP inputs (images
    `(B, V, 3, H, W)`, valid `(B, V, H, W)`, canon_to_world `(B, V, 4, 4)`, H and W multiples of
    128) and returns its dict: `coarse` `(B, 1, H/4, W/4)` (the last stage), `refined` None,
    `distances` the last stage's `(B, D, H/4, W/4)` hypotheses, plus `stages` (estimates at
    1/16, 1/8, 1/4) and `stage_distances` as `CascadeFovaDepth`'s. The cost of stage k is
    `config.fusion` with one group per feature channel (CasMVSNet's per-channel variance with
    `fusion: variance`), averaged over the sources that see a point.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if not isinstance(config, ModelConfig):
            raise TypeError(f"config must be a ModelConfig, got {type(config).__name__}")
        if config.architecture != "360mvsnet":
            raise ValueError(f"MVSNet360 needs architecture '360mvsnet', got {config.architecture!r}")
        check_cascade_config(config)
        self.config = config
        self.features = ResNetPyramid() if config.mvsnet_features == "resnet" else FCNPyramid()
        self.regularisers = nn.ModuleList(CostRegulariser(c, config.regulariser_channels) for c in PYRAMID_CHANNELS)
        self.upsample = UpsampleBilinear2d()
        make = reciprocal_tangent_distances if config.sampling == "reciprocal_tangent" else inverse_distances
        self.register_buffer("hypotheses", make(config.d_min, config.d_max, config.num_hypotheses), persistent=False)
        self.weights_reports = {}
        if config.resnet_weights is not None and isinstance(self.features, ResNetPyramid):
            self.weights_reports["features"] = load_resnet34_weights(self.features.backbone, config.resnet_weights)

    def forward(self, images: torch.Tensor, valid: torch.Tensor, canon_to_world: torch.Tensor) -> dict[str, Any]:
        check_inputs(images, valid, canon_to_world, canonical="erp")  # the same checks as FovaDepth's
        b, v = images.shape[:2]
        images, valid, src_from_ref = prepare_views(images, valid, canon_to_world)
        pad = ErpPadding()
        levels = self.features(images.flatten(0, 1), pad)
        feats = [f.reshape(b, v, *f.shape[1:]) for f in levels]
        src_valid = [pooled_valid(valid[:, 1:], s) for s in self.config.cascade_strides]
        estimates, hypotheses = sweep_stages(
            feats,
            src_valid,
            src_from_ref,
            list(self.regularisers),
            self.hypotheses,
            self.config,
            pad=pad,
            faces=None,
            groups=PYRAMID_CHANNELS,
            upsample=self.upsample,
        )
        return {
            "coarse": estimates[-1],
            "refined": None,
            "distances": hypotheses[-1],
            "stages": estimates,
            "stage_distances": hypotheses,
        }

    def checkpoint_state(self) -> dict[str, Any]:
        """`{"model_config": dict, "model": state_dict}`, the model's part of a checkpoint."""
        return {"model_config": self.config.to_dict(), "model": self.state_dict()}
