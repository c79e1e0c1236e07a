"""The cascade: stage hypotheses (ordered, inside [d_min, d_max], narrowing around the previous
estimate, against float64 formulas), range upsampling across seams, CascadeFovaDepth forward and
backward on ERP and cube, longitude equivariance, the per-stage loss, configs and checkpoints."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from test_model import all_valid, box_room
from test_nets_equivariance import randomise_batch_norm

from fova_warp.losses import distance_loss
from fova_warp.models import CascadeFovaDepth, FovaDepth, ModelConfig, build_model, load_model
from fova_warp.models.parts import MIN_HALF_WIDTH, StageSpace, stage_hypotheses, stage_statistics, upsample_range
from fova_warp.nets import CubeFaces, CubePadMaps, ErpPadding, UpsampleBilinear2d
from fova_warp.ops.sweep import inverse_distances, reciprocal_tangent_distances
from fova_warp.run_config import compose
from fova_warp.schema import ConfigError, from_dict

D_MIN, D_MAX = 0.1, 1000.0


def g64(kind: str, d: np.ndarray) -> np.ndarray:
    """The stage coordinate in float64, from the paper's formulas (reference for StageSpace)."""
    if kind == "reciprocal_tangent":
        return -2.0 / np.pi * np.arctan(2.0 / (np.pi * d))  # minus f^-1(d)
    if kind == "inverse":
        return -1.0 / d
    return d


def tiny(canonical: str = "erp", **kw) -> ModelConfig:
    base = dict(num_hypotheses=16, architecture="cascade", cascade_hypotheses=(8,))
    if canonical == "erp":
        base.update(canonical="erp", height=64, width=128, cascade_strides=(8, 4))
    else:
        base.update(canonical="cube", height=32, width=32, cascade_strides=(4, 4))
    base.update(kw)
    return ModelConfig(**base)


# --------------------------------------------------------------------------- stage geometry


@pytest.mark.parametrize("kind", ["reciprocal_tangent", "inverse", "distance"])
def test_first_stage_hypotheses_are_uniform_in_the_stage_coordinate(kind):
    space = StageSpace(kind, D_MIN, D_MAX)
    d = torch.tensor([0.1, 0.5, 3.0, 47.0, 1000.0], dtype=torch.float64)
    np.testing.assert_allclose(space.to_s(d).numpy(), g64(kind, d.numpy()), rtol=1e-12)
    torch.testing.assert_close(space.to_d(space.to_s(d)), d, rtol=1e-12, atol=0)
    make = {"reciprocal_tangent": reciprocal_tangent_distances, "inverse": inverse_distances}.get(kind)
    if make is not None:
        s = g64(kind, make(D_MIN, D_MAX, 32, dtype=torch.float64).numpy())
        np.testing.assert_allclose(np.diff(s), np.full(31, (s[-1] - s[0]) / 31), rtol=1e-9)


@pytest.mark.parametrize("kind", ["reciprocal_tangent", "inverse", "distance"])
def test_stage_hypotheses_are_increasing_inside_the_range_and_match_float64(kind, rng):
    space = StageSpace(kind, D_MIN, D_MAX)
    lo, hi = g64(kind, np.array([D_MIN, D_MAX]))
    span = hi - lo
    n = 400
    # centres anywhere in the range and at its ends; deviations from 0 (certain) to huge
    centre = np.concatenate([rng.uniform(lo, hi, n - 4), [lo, hi, lo, hi]])
    deviation = np.concatenate([10.0 ** rng.uniform(-9, 1, n - 4) * span, [0.0, 0.0, 10 * span, 10 * span]])
    num, scale = 8, 1.5
    got = stage_hypotheses(
        torch.tensor(centre).view(1, 1, n, 1).float(),
        torch.tensor(deviation).view(1, 1, n, 1).float(),
        num,
        space,
        scale,
    )[0, :, :, 0].T.double()
    assert got.shape == (n, num)
    assert bool((got[:, 1:] > got[:, :-1]).all()), "hypotheses must increase strictly"
    assert bool((got >= D_MIN).all() and (got <= D_MAX).all())
    # reference: [c - w/2, c + w/2] with w = clip(2 scale dev, 2 MIN_HALF_WIDTH span, span), shifted inside
    width = np.clip(2 * scale * deviation, 2 * MIN_HALF_WIDTH * span, span)
    start = np.minimum(np.maximum(centre - width / 2, lo), hi - width)
    s_ref = start[:, None] + width[:, None] * np.linspace(0, 1, num)[None]
    np.testing.assert_allclose(g64(kind, got.numpy()), s_ref, rtol=1e-5, atol=2e-6 * abs(span))


def test_second_stage_range_shrinks_around_the_first_estimate():
    """A peaked first-stage volume gives a narrow range that holds its estimate; the range widens
    with the volume's spread; statistics match float64 sums."""
    space = StageSpace("reciprocal_tangent", D_MIN, D_MAX)
    d = reciprocal_tangent_distances(D_MIN, D_MAX, 32, dtype=torch.float64)
    s = g64("reciprocal_tangent", d.numpy())
    widths = []
    for sigma in (0.5, 1.0, 2.0, 4.0):
        logits = -((torch.arange(32, dtype=torch.float64) - 20.3) ** 2) / (2 * sigma**2)
        prob = torch.softmax(logits, 0).view(1, 32, 1, 1)
        estimate, centre, deviation = stage_statistics(prob, d, space)
        p = prob.flatten().numpy()
        est_ref = float(p @ d.numpy())
        dev_ref = math.sqrt(float(p @ (s - g64("reciprocal_tangent", np.array(est_ref))) ** 2))
        assert abs(float(estimate) - est_ref) < 1e-9 * est_ref and abs(float(deviation) - dev_ref) < 1e-12
        nxt = stage_hypotheses(centre, deviation, 8, space, 1.5).flatten()
        assert float(nxt[0]) < est_ref < float(nxt[-1])
        widths.append(float(space.to_s(nxt[-1]) - space.to_s(nxt[0])))
    span = float(s[-1] - s[0])
    assert widths[0] < 0.1 * span and all(a < b for a, b in zip(widths, widths[1:], strict=False))


def test_range_upsampling_keeps_the_erp_seam_and_ignores_culled_cube_neighbours():
    gen = torch.Generator().manual_seed(0)
    up = UpsampleBilinear2d()
    centre, dev = torch.randn(2, 1, 1, 8, 16, generator=gen, dtype=torch.float64)
    a = upsample_range(centre, dev, 4, ErpPadding(), up)
    b = upsample_range(torch.roll(centre, 3, -1), torch.roll(dev, 3, -1), 4, ErpPadding(), up)
    for x, y in zip(a, b, strict=True):
        assert x.shape == (1, 1, 32, 64)
        torch.testing.assert_close(y, torch.roll(x, 12, -1), rtol=0, atol=1e-12)
    # A cube with its +Y face culled: a constant range stays constant up to that face's edges.
    present = torch.tensor([[True, True, False, True, True, True]])
    faces = CubeFaces(present, CubePadMaps(), True)
    c, s = upsample_range(torch.full((5, 1, 4, 4), -0.3), torch.full((5, 1, 4, 4), 0.02), 2, faces, up)
    assert c.shape == (5, 1, 8, 8)
    torch.testing.assert_close(c, torch.full_like(c, -0.3))
    torch.testing.assert_close(s, torch.full_like(s, 0.02))


# ------------------------------------------------------------------------------------- model


def check_stage_outputs(cfg: ModelConfig, out: dict) -> None:
    strides, counts = cfg.cascade_strides, (cfg.num_hypotheses, *cfg.cascade_hypotheses)
    assert len(out["stages"]) == len(strides) == len(out["stage_distances"])
    assert out["stages"][-1] is out["coarse"] and out["stage_distances"][-1] is out["distances"]
    for k, (stride, num) in enumerate(zip(strides, counts, strict=True)):
        w = cfg.width // stride
        shape = (1, 1, cfg.height // stride, w) if cfg.canonical == "erp" else (1, 6, 1, w, w)
        assert out["stages"][k].shape == shape
        dist = out["stage_distances"][k]
        if k == 0:
            assert dist.shape == (num,)
            continue
        assert dist.shape == ((1, num, *shape[2:]) if cfg.canonical == "erp" else (1, 6, num, w, w))
        axis = 1 if cfg.canonical == "erp" else 2
        d = dist.movedim(axis, -1)
        d = d[torch.isfinite(d).all(-1)]
        assert d.numel() > 0
        assert bool((d[:, 1:] > d[:, :-1]).all()) and bool((d >= cfg.d_min).all() and (d <= cfg.d_max).all())


@pytest.mark.parametrize("canonical", ["erp", "cube"])
def test_cascade_training_step_gives_finite_gradients(canonical):
    # ERP: 3 views (view weighting on) and refinement; cube: a culled reference face, no refinement
    cfg = tiny(canonical, refine=canonical == "erp")
    images, poses, gt = box_room(canonical, cfg.width, views=3 if canonical == "erp" else 2)
    valid = all_valid(images)
    if canonical == "cube":
        valid[0, 0, 3] = False
        valid[0, 1, 1] = False
        gt[0, 3] = torch.nan
    torch.manual_seed(0)
    model = build_model(cfg).train()
    assert isinstance(model, CascadeFovaDepth)
    out = model(images, valid, poses)
    check_stage_outputs(cfg, out)
    if canonical == "cube":
        for x in (*out["stages"], out["distances"]):
            assert torch.isnan(x[0, 3]).all() and torch.isfinite(x[0, :3]).all() and torch.isfinite(x[0, 4:]).all()
    else:
        assert out["refined"].shape == (1, 1, cfg.height, cfg.width)
    loss, parts = distance_loss(out, gt)
    assert set(parts) == {"coarse", "stage0"} | ({"refined"} if cfg.refine else set())
    loss.backward()
    assert torch.isfinite(loss)
    softmax_invariant = {"regulariser.prob.bias", "stage_regularisers.0.prob.bias", "view_weighting.fc3.bias"}
    for name, p in model.named_parameters():
        if name.startswith("view_weighting.") and canonical == "cube":
            assert p.grad is None  # one source: no weighting
            continue
        assert p.grad is not None, f"{name} got no gradient"
        assert torch.isfinite(p.grad).all(), f"{name} has a non-finite gradient"
        assert name in softmax_invariant or float(p.grad.abs().max()) > 0, f"{name} has a zero gradient"


def test_a_certain_first_stage_narrows_the_second_around_its_estimate():
    """Same-grid stages (strides 4, 4) on the box room: with the first regulariser's logits
    scaled up (a near one-hot volume), the second ranges are narrow; narrow or wide, each holds
    the first estimate."""
    cfg = ModelConfig(
        canonical="erp", height=32, width=64, num_hypotheses=16, architecture="cascade",
        cascade_strides=(4, 4), cascade_hypotheses=(8,), refine=False,
    )  # fmt: skip
    images, poses, _ = box_room("erp", 64)
    torch.manual_seed(1)
    model = CascadeFovaDepth(cfg).eval()
    space = StageSpace.from_config(cfg)
    lo, hi = space.bounds()
    with torch.no_grad():
        wide = model(images, all_valid(images), poses)
        model.regulariser.prob.weight.mul_(1e4)
        sharp = model(images, all_valid(images), poses)
    widths = []
    for out in (wide, sharp):
        check_stage_outputs(cfg, out)
        d1 = out["stage_distances"][1]  # (1, 8, h, w)
        est = out["stages"][0][:, 0]
        assert bool((d1[:, 0] <= est * (1 + 1e-5)).all() and (est <= d1[:, -1] * (1 + 1e-5)).all())
        widths.append(space.to_s(d1[:, -1]) - space.to_s(d1[:, 0]))
    # a few texels stay wide: two far-apart hypotheses can tie even in a sharp volume
    assert float(torch.quantile(widths[1].flatten(), 0.9)) < 0.01 * (hi - lo)
    assert float(widths[1].mean()) < 0.1 * float(widths[0].mean())


def test_cascade_is_exactly_equivariant_to_a_half_turn_in_longitude():
    """Rolling every ERP by W/2 and turning every canonical frame half a turn about y rolls all
    stage outputs and hypotheses by the same half turn (float64, eval)."""
    cfg = tiny("erp", refine=False)
    images, poses, _ = box_room("erp", cfg.width)
    gen = torch.Generator().manual_seed(2)
    model = randomise_batch_norm(CascadeFovaDepth(cfg).double().eval(), gen)
    half = torch.diag(torch.tensor([-1.0, 1.0, -1.0, 1.0], dtype=torch.float64))  # new frame -> old frame
    valid = all_valid(images)
    with torch.no_grad():
        a = model(images.double(), valid, poses.double())
        b = model(torch.roll(images.double(), cfg.width // 2, -1), valid, poses.double() @ half)
    for k in range(2):
        x, y = a["stages"][k], b["stages"][k]
        torch.testing.assert_close(y, torch.roll(x, x.shape[-1] // 2, -1), rtol=1e-9, atol=1e-9)
    x, y = a["distances"], b["distances"]
    torch.testing.assert_close(y, torch.roll(x, x.shape[-1] // 2, -1), rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------------------- loss and configs


def test_distance_loss_adds_a_term_per_earlier_stage():
    gen = torch.Generator().manual_seed(3)
    gt = torch.rand(2, 1, 32, 64, generator=gen) * 5 + 0.5
    gt[0, 0, :8] = torch.nan
    stages = [torch.rand(2, 1, 2, 4, generator=gen) + 1, torch.rand(2, 1, 4, 8, generator=gen) + 1]
    coarse = torch.rand(2, 1, 8, 16, generator=gen) + 1
    loss, parts = distance_loss({"coarse": coarse, "refined": None, "stages": [*stages, coarse]}, gt)
    assert set(parts) == {"coarse", "stage0", "stage1"}
    for key, pred, f in (("stage0", stages[0], 16), ("stage1", stages[1], 8), ("coarse", coarse, 4)):
        g = gt[..., f // 2 :: f, f // 2 :: f]
        ok = torch.isfinite(g)
        per = [(pred[i][ok[i]].log() - g[i][ok[i]].log()).abs().mean() for i in range(2)]
        torch.testing.assert_close(parts[key], torch.stack(per).mean())
    torch.testing.assert_close(loss, sum(parts.values()))
    plain, plain_parts = distance_loss({"coarse": coarse, "refined": None}, gt)
    assert set(plain_parts) == {"coarse"}


def test_cascade_config_checks_name_the_field():
    with pytest.raises(ValueError, match="cascade_strides"):
        tiny(cascade_strides=(8, 4, 4))  # three stages, two counts
    with pytest.raises(ValueError, match="cascade_strides"):
        tiny(cascade_strides=(4, 8))
    with pytest.raises(ValueError, match="cascade_strides"):
        tiny(cascade_strides=(12, 4))
    with pytest.raises(ValueError, match="cascade_strides.*16"):
        tiny(cascade_strides=(16, 4))  # a 4x8 grid at 64x128
    with pytest.raises(ValueError, match="cascade_hypotheses"):
        tiny(cascade_hypotheses=(12,))
    with pytest.raises(ValueError, match="uncertainty_scale"):
        tiny(uncertainty_scale=0.0)
    with pytest.raises(ValueError, match="architecture"):
        tiny(architecture="casmvsnet")
    with pytest.raises(ValueError, match="ERP only"):
        tiny("cube", architecture="360mvsnet", refine=False, cascade_strides=(16, 8, 4), cascade_hypotheses=(8, 8))
    # lists (YAML, checkpoints) become tuples; the fova default ignores the cascade fields
    cfg = from_dict(ModelConfig, {**tiny().to_dict(), "cascade_strides": [8, 4], "cascade_hypotheses": [8]})
    assert cfg == tiny() and isinstance(cfg.cascade_strides, tuple)
    assert type(build_model(ModelConfig(height=32, width=64, cascade_strides=(99,)))) is FovaDepth
    with pytest.raises(ConfigError, match="cascade_hypotheses"):
        compose("cascade", overrides=["model.cascade_hypotheses=[8, 8]"])


@pytest.mark.parametrize("preset", ["cascade", "cascade-cube"])
def test_presets_build_a_cascade_and_checkpoints_round_trip(preset, tmp_path):
    cfg = compose(preset)
    assert cfg.model.architecture == "cascade"
    model = build_model(dataclasses.replace(cfg.model, refine=False))
    state = model.checkpoint_state()
    again = load_model(state)
    assert type(again) is CascadeFovaDepth and again.config == model.config
    for key, value in model.state_dict().items():
        torch.testing.assert_close(again.state_dict()[key], value, rtol=0, atol=0)
