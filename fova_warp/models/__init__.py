"""The networks: `ModelConfig` (config.py), FovaDepth (fova.py), its cascade (cascade.py), the
360MVSNet baseline (mvsnet360.py) and the pieces they share (parts.py).

`MODELS` maps `ModelConfig.architecture` to the class; `build_model` and `load_model` go through it,
so a new network is one module and one entry here. Checkpoints are dicts read with
`torch.load(weights_only=True)` (see `fova_warp.checkpoint`): `{"format": ..., "model_config":
ModelConfig as a plain dict, "model": state_dict, ...}`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fova_warp.checkpoint import CheckpointError, load_checkpoint
from fova_warp.models.cascade import CascadeFovaDepth
from fova_warp.models.config import PRESETS, ModelConfig, model_preset
from fova_warp.models.fova import FovaDepth
from fova_warp.models.mvsnet360 import MVSNet360
from fova_warp.models.parts import relative_pose
from fova_warp.schema import from_dict

__all__ = [
    "MODELS",
    "PRESETS",
    "CascadeFovaDepth",
    "FovaDepth",
    "MVSNet360",
    "ModelConfig",
    "build_model",
    "load_model",
    "model_preset",
    "relative_pose",
]

# architecture -> network; every class takes (config) and shares forward(images, valid,
# canon_to_world) and its output dict
MODELS: dict[str, type[nn.Module]] = {
    "fova": FovaDepth,
    "cascade": CascadeFovaDepth,
    "360mvsnet": MVSNet360,
}


def build_model(config: ModelConfig) -> nn.Module:
    """The network `config.architecture` names (`MODELS`): FovaDepth, CascadeFovaDepth or MVSNet360.

    All three share `forward(images, valid, canon_to_world)` and its output dict.
    """
    if not isinstance(config, ModelConfig):
        raise TypeError(f"config must be a ModelConfig, got {type(config).__name__}")
    return MODELS[config.architecture](config)


def inference_weights(state: dict[str, Any]) -> dict[str, Any]:
    """The state_dict a checkpoint's model predicts with: its weight average (`train.ema`) when it
    keeps one, else the last step's weights."""
    return state["ema"]["weights"] if "ema" in state else state["model"]


def load_model(
    checkpoint: str | Path | dict[str, Any],
    map_location: str | torch.device = "cpu",
    *,
    source: str | Path | None = None,
) -> nn.Module:
    """The model (`build_model`) rebuilt from a checkpoint file (or its loaded dict), in eval mode.

    The file is read with `torch.load(weights_only=True)`; it must hold `model_config` (a
    `ModelConfig.to_dict()`) and `model` (the state_dict; `inference_weights` picks the weight
    average instead where the run kept one). `resnet_weights` is not re-read: the
    state_dict already holds every weight. A `model_config` with unknown keys or wrong types
    raises `fova_warp.schema.ConfigError` (a ValueError) listing the valid keys. `source` names the
    file that a loaded dict came from, for the errors.
    """
    state = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint, map_location=map_location)
    if source is None and not isinstance(checkpoint, dict):
        source = checkpoint
    what = "checkpoint" if source is None else f"checkpoint {source}"
    for key in ("model_config", "model"):
        if key not in state:
            raise CheckpointError(f"{what} has no {key!r} entry (keys: {sorted(state)})")
    if "ema" in state and not (isinstance(state["ema"], dict) and "weights" in state["ema"]):
        raise CheckpointError(f"{what}: its 'ema' entry holds no 'weights' (a weight average saved by train.ema)")
    config = dataclasses.replace(
        from_dict(ModelConfig, dict(state["model_config"]), f"{what}: model_config"), resnet_weights=None
    )
    model = build_model(config)
    weights = inference_weights(state)
    problem = _state_mismatch(model.state_dict(), weights)
    if problem:
        raise CheckpointError(f"{what}: its weights do not fit its model_config ({config.architecture}): {problem}")
    model.load_state_dict(weights)
    return model.to(map_location).eval()


def _state_mismatch(expected: dict[str, torch.Tensor], got: dict[str, Any], show: int = 3) -> str:
    """The missing and unexpected keys and the shape differences of `got` against `expected`
    (the first `show` of each, with their counts); "" when they fit."""

    def first(items: list[str], label: str) -> str:
        more = f" and {len(items) - show} more" if len(items) > show else ""
        return f"{len(items)} {label}: {', '.join(items[:show])}{more}"

    missing = [k for k in expected if k not in got]
    unexpected = [k for k in got if k not in expected]
    shapes = [
        f"{k} {tuple(got[k].shape)} in the file, {tuple(t.shape)} in the model"
        for k, t in expected.items()
        if k in got and tuple(getattr(got[k], "shape", ())) != tuple(t.shape)
    ]
    parts = [(missing, "missing"), (unexpected, "unexpected"), (shapes, "of another shape")]
    return "; ".join(first(items, label) for items, label in parts if items)
