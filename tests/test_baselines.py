"""The 360MVSNet-style baseline: pyramid shapes, forward and backward with finite gradients for
both feature extractors, its presets (with and without ERA), input and config checks."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from test_model import all_valid, box_room

from fova_warp.baselines import PYRAMID_CHANNELS, FCNPyramid, MVSNet360, ResNetPyramid
from fova_warp.config import ConfigError
from fova_warp.losses import distance_loss
from fova_warp.model import ModelConfig, build_model, load_model
from fova_warp.nets import ErpPadding
from fova_warp.settings import compose, to_dict


def baseline(**kw) -> ModelConfig:
    base = dict(
        canonical="erp",
        height=128,
        width=256,
        num_hypotheses=16,
        architecture="360mvsnet",
        cascade_hypotheses=(8, 8),
        refine=False,
        fusion="variance",
        uncertainty_space="distance",
    )
    return ModelConfig(**{**base, **kw})


@pytest.mark.parametrize("pyramid", [ResNetPyramid, FCNPyramid])
def test_pyramids_give_32_16_8_channels_at_strides_16_8_4(pyramid):
    levels = pyramid()(torch.rand(2, 3, 64, 128), ErpPadding())
    assert [tuple(f.shape) for f in levels] == [
        (2, PYRAMID_CHANNELS[0], 4, 8),
        (2, PYRAMID_CHANNELS[1], 8, 16),
        (2, PYRAMID_CHANNELS[2], 16, 32),
    ]


@pytest.mark.parametrize("features", ["resnet", "fcn"])
def test_baseline_training_step_gives_finite_gradients(features):
    cfg = baseline(mvsnet_features=features)
    images, poses, gt = box_room("erp", cfg.width)
    valid = all_valid(images)
    valid[0, 1, :, :64] = False  # part of the source holds no data
    torch.manual_seed(0)
    model = build_model(cfg).train()
    assert isinstance(model, MVSNet360)
    out = model(images, valid, poses)
    assert out["refined"] is None and out["coarse"] is out["stages"][-1]
    assert [tuple(s.shape) for s in out["stages"]] == [(1, 1, 8, 16), (1, 1, 16, 32), (1, 1, 32, 64)]
    assert out["stage_distances"][0].shape == (16,)
    for k, stride in ((1, 8), (2, 4)):
        d = out["stage_distances"][k]
        assert d.shape == (1, 8, 128 // stride, 256 // stride)
        assert bool((d[:, 1:] > d[:, :-1]).all()) and bool((d >= cfg.d_min).all() and (d <= cfg.d_max).all())
    loss, parts = distance_loss(out, gt)
    assert set(parts) == {"coarse", "stage0", "stage1"}
    loss.backward()
    assert torch.isfinite(loss)
    softmax_invariant = {f"regularisers.{k}.prob.bias" for k in range(3)}
    for name, p in model.named_parameters():
        assert p.grad is not None, f"{name} got no gradient"
        assert torch.isfinite(p.grad).all(), f"{name} has a non-finite gradient"
        assert name in softmax_invariant or float(p.grad.abs().max()) > 0, f"{name} has a zero gradient"


def test_presets_differ_only_in_era_and_round_trip_through_checkpoints():
    era, no_era = compose("360mvsnet"), compose("360mvsnet-no-era")
    assert era.train.era and not no_era.train.era
    a, b = to_dict(era), to_dict(no_era)
    for d in (a, b):
        d["train"].pop("era")
        d.pop("name")
    assert a == b
    assert era.model.architecture == "360mvsnet" and era.model.mvsnet_features == "resnet"
    fcn = compose("360mvsnet-no-era", overrides=["model.mvsnet_features=fcn"])
    model = build_model(fcn.model)
    assert isinstance(model.features, FCNPyramid)
    again = load_model(model.checkpoint_state())
    assert type(again) is MVSNet360 and again.config == fcn.model
    for key, value in model.state_dict().items():
        torch.testing.assert_close(again.state_dict()[key], value, rtol=0, atol=0)


def test_baseline_checks_its_config_and_inputs():
    with pytest.raises(ValueError, match="refine"):
        baseline(refine=True)
    with pytest.raises(ValueError, match="ERP only"):
        baseline(canonical="cube", height=128, width=128)
    with pytest.raises(ValueError, match=r"\(16, 8, 4\)"):
        baseline(cascade_strides=(8, 4), cascade_hypotheses=(8,))
    with pytest.raises(ValueError, match="cascade_strides"):
        baseline(height=64, width=128)  # the 1/16 stage would sweep 4x8
    with pytest.raises(ConfigError, match="mvsnet_features"):
        compose("360mvsnet", overrides=["model.mvsnet_features=vgg"])
    with pytest.raises(ValueError, match="architecture '360mvsnet'"):
        MVSNet360(dataclasses.replace(baseline(), architecture="cascade"))
    model = MVSNet360(baseline(mvsnet_features="fcn"))
    images, poses, _ = box_room("erp", 256)
    with pytest.raises(ValueError, match="images"):
        model(images[:, :1], all_valid(images[:, :1]), poses[:, :1])
    with pytest.raises(ValueError, match="valid"):
        model(images, all_valid(images)[..., :-1], poses)
