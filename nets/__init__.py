"""PyTorch networks of FoVA-Depth (no Warp here): padding-aware layers for ERP and cube, ResNet34,
feature extractor, cost regulariser, view weighting and refinement."""

from .features import FEATURE_CHANNELS, FeatureNet
from .layers import (
    Conv2d,
    Conv3d,
    MaxPool2d,
    UpsampleBilinear2d,
    clamp_min_straight_through,
    fold_batch_norms,
    upsample_nearest,
)
from .padding import FACE_AXES, RELEASE_FACE_AXES, CubeFaces, CubePadMaps, ErpPadding, Padding, cube_pad_index
from .refinement import FusionBlock, RefinementNet, ResidualConvUnit
from .regulariser import CostRegulariser, ViewWeighting, soft_argmin
from .resnet import ResNet34, WeightsReport, load_resnet34_weights

__all__ = [
    "FACE_AXES",
    "FEATURE_CHANNELS",
    "Conv2d",
    "Conv3d",
    "CostRegulariser",
    "CubeFaces",
    "CubePadMaps",
    "ErpPadding",
    "FeatureNet",
    "FusionBlock",
    "MaxPool2d",
    "Padding",
    "RELEASE_FACE_AXES",
    "RefinementNet",
    "ResNet34",
    "ResidualConvUnit",
    "UpsampleBilinear2d",
    "ViewWeighting",
    "WeightsReport",
    "clamp_min_straight_through",
    "cube_pad_index",
    "fold_batch_norms",
    "load_resnet34_weights",
    "soft_argmin",
    "upsample_nearest",
]
