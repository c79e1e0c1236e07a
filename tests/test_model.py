"""FovaDepth end to end on CPU: parameter counts of the paper presets, shapes and culling, a training
step with finite gradients, overfitting one analytic scene, checkpoints, input checks."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from factories import face_axes

from fova_warp.checkpoint import save_checkpoint
from fova_warp.losses import distance_loss
from fova_warp.models import (
    FovaDepth,
    ModelConfig,
    load_model,
    model_preset,
    relative_pose,
)
from fova_warp.nets import ViewWeighting, clamp_min_straight_through, soft_argmin
from fova_warp.schema import from_dict

# ------------------------------------------------------------------ an analytic box-room scene

FACES = face_axes()  # rows: image x, image y, optical axis (tests/factories.py)
HALF_EXTENT = torch.tensor([4.0, 3.0, 5.0], dtype=torch.float64)


def erp_rays(h: int, w: int) -> torch.Tensor:
    v = (2 * torch.arange(h, dtype=torch.float64) + 1) / h - 1
    u = (2 * torch.arange(w, dtype=torch.float64) + 1) / w - 1
    theta, lon = ((v + 1) / 2 * math.pi)[:, None], (u * math.pi)[None, :]
    return torch.stack([theta.sin() * lon.sin(), (-theta.cos()).expand(h, w), theta.sin() * lon.cos()], -1)


def cube_rays(w: int) -> torch.Tensor:
    t = (2 * torch.arange(w, dtype=torch.float64) + 1) / w - 1
    rays = (
        t[:, None, None] * FACES[:, None, None, 1]
        + t[None, :, None] * FACES[:, None, None, 0]
        + FACES[:, None, None, 2]
    )
    return rays / rays.norm(dim=-1, keepdim=True)


def rotation(axis: list[float], angle: float) -> torch.Tensor:
    a = torch.tensor(axis, dtype=torch.float64)
    a = a / a.norm()
    k = torch.tensor([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def box_room(canonical: str, size: int, views: int = 2) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Views from inside a textured box, in baseline units: (images, canon_to_world, reference distance).

    ERP size x 2size / cube faces of `size`; each view's canonical frame is rotated in the world.
    """
    rays = erp_rays(size // 2, size) if canonical == "erp" else cube_rays(size)
    centres = ([0.3, 0.2, -0.4], [1.3, 0.1, -0.4], [0.1, -0.5, 0.6])
    rots = (torch.eye(3, dtype=torch.float64), rotation([0, 1, 0.2], 0.4), rotation([1, 0, 0], -0.3))
    freq = torch.tensor([[2.1, 0.7, 1.3], [0.9, 2.3, 1.7], [1.5, 1.1, 2.7]], dtype=torch.float64)
    images, poses = [], []
    for i in range(views):
        c = torch.tensor(centres[i], dtype=torch.float64)
        d = rays @ rots[i].T
        wall = torch.where(d > 0, HALF_EXTENT - c, -HALF_EXTENT - c) / d
        s = torch.where(d != 0, wall, torch.inf).amin(-1)
        hit = c + s[..., None] * d
        colour = 0.5 + 0.5 * torch.sin(2.0 * hit @ freq.T) * torch.cos(1.3 * hit @ freq.flip(0).T)
        images.append(colour.movedim(-1, -3))
        if i == 0:
            gt = s.unsqueeze(-3)
        pose = torch.eye(4, dtype=torch.float64)
        pose[:3, :3], pose[:3, 3] = rots[i], c
        poses.append(pose)
    return torch.stack(images)[None].float(), torch.stack(poses)[None].float(), gt[None].float()


def all_valid(images: torch.Tensor) -> torch.Tensor:
    return torch.ones(images.shape[:-3] + images.shape[-2:], dtype=torch.bool)


SMALL = {
    "erp": ModelConfig(canonical="erp", height=32, width=64, num_hypotheses=16),
    "cube": ModelConfig(canonical="cube", height=32, width=32, num_hypotheses=16),
}

# ------------------------------------------------------------------------------------- tests


def count(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def test_paper_presets_have_the_released_parameter_counts():
    released = {"paper-erp": 37.295e6, "paper-cube": 37.312e6}
    for name, target in released.items():
        model = FovaDepth(model_preset(name, view_weighting="mean"))
        weighting = count(FovaDepth(model_preset(name, refine=False))) - count(
            FovaDepth(model_preset(name, refine=False, view_weighting="mean"))
        )
        parts = {k: count(getattr(model, k)) for k in ("features", "regulariser", "refinement")}
        print(f"{name}: {count(model) / 1e6:.3f} M (release {target / 1e6:.3f} M) {parts}, +{weighting} view weighting")
        assert abs(count(model) - target) < 0.01 * target
        assert weighting == 8 * 16 + 16 + 16 * 8 + 8 + 8 + 1
    cube, erp = (count(FovaDepth(model_preset(n))) for n in ("paper-cube", "paper-erp"))
    assert cube - erp == 128 * 128 + 128  # the cube's 1x1 feature-mixing conv


@pytest.mark.parametrize("canonical", ["erp", "cube"])
def test_forward_shapes_and_culled_reference_faces_are_nan(canonical):
    cfg = SMALL[canonical]
    images, poses, _ = box_room(canonical, cfg.width, views=3)
    valid = all_valid(images)
    if canonical == "cube":
        valid[0, 0, 5] = False  # a reference face culled
        valid[0, 1, 2] = False  # a source face culled
        valid[0, 2, :, :4] = False  # partly valid faces stay
    model = FovaDepth(cfg).eval()
    with torch.no_grad():
        out = model(images, valid, poses)
    s, w = cfg.height, cfg.width
    if canonical == "erp":
        assert out["coarse"].shape == (1, 1, s // 4, w // 4) and out["refined"].shape == (1, 1, s, w)
        assert torch.isfinite(out["coarse"]).all() and torch.isfinite(out["refined"]).all()
    else:
        assert out["coarse"].shape == (1, 6, 1, w // 4, w // 4) and out["refined"].shape == (1, 6, 1, w, w)
        for key in ("coarse", "refined"):
            assert torch.isnan(out[key][0, 5]).all() and torch.isfinite(out[key][0, :5]).all()
    d = out["distances"]
    assert d.shape == (cfg.num_hypotheses,) and bool((d[1:] > d[:-1]).all())
    coarse = out["coarse"][torch.isfinite(out["coarse"])]
    assert coarse.min() >= d[0] * (1 - 1e-5) and coarse.max() <= d[-1] * (1 + 1e-5)  # a convex mix of d


@pytest.mark.parametrize("canonical", ["erp", "cube"])
def test_invalid_pixels_do_not_matter_whatever_they_hold(canonical):
    cfg = SMALL[canonical]
    images, poses, _ = box_room(canonical, cfg.width)
    valid = all_valid(images)
    valid[..., : cfg.width // 4] = False
    model = FovaDepth(cfg).eval()
    garbage = torch.where(valid.unsqueeze(-3), images, torch.rand_like(images) * 100)
    nans = torch.where(valid.unsqueeze(-3), images, torch.nan)
    with torch.no_grad():
        a, b = model(garbage, valid, poses), model(nans, valid, poses)
    torch.testing.assert_close(a["refined"], b["refined"], equal_nan=True)


@pytest.mark.parametrize("canonical", ["erp", "cube"])
def test_training_step_gives_finite_gradients_to_every_parameter(canonical):
    cfg = model_preset("small" if canonical == "erp" else "small-cube")
    images, poses, gt = box_room(canonical, cfg.width, views=3)  # 3 views: view weighting on
    valid = all_valid(images)
    if canonical == "cube":
        valid[0, 0, 3] = False
        valid[0, 1, 1] = False
        gt[0, 3] = torch.nan
    model = FovaDepth(cfg).train()
    loss, parts = distance_loss(model(images, valid, poses), gt)
    loss.backward()
    assert torch.isfinite(loss) and set(parts) == {"coarse", "refined"}
    for name, p in model.named_parameters():
        assert p.grad is not None, f"{name} got no gradient"
        assert torch.isfinite(p.grad).all(), f"{name} has a non-finite gradient"
    # Biases that shift every hypothesis (every source) alike are ignored by the softmax that
    # follows them, so their gradients vanish by construction.
    softmax_invariant = {"regulariser.prob.bias", "view_weighting.fc3.bias"}
    zero = [n for n, p in model.named_parameters() if float(p.grad.abs().max()) == 0]
    assert set(zero) <= softmax_invariant


@pytest.mark.slow
@pytest.mark.parametrize("canonical", ["erp", "cube"])
def test_overfits_one_box_room_pair(canonical):
    """The loss falls 10x and the coarse map beats the best constant distance by 2x: the whole
    chain (features, sweep, regulariser, soft-argmin, refinement) learns."""
    cfg = SMALL[canonical]
    images, poses, gt = box_room(canonical, cfg.width)
    valid = all_valid(images)
    model = FovaDepth(cfg).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    log_gt = gt[..., 2::4, 2::4].log()
    constant = float((log_gt - log_gt.median()).abs().mean())
    first = None
    for _ in range(150):
        loss, parts = distance_loss(model(images, valid, poses), gt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = first or loss.item()
        if loss.item() < first / 10 and float(parts["coarse"]) < constant / 2:
            break
    assert loss.item() < first / 10, (first, loss.item())
    assert float(parts["coarse"]) < constant / 2, (constant, parts)


def test_checkpoint_round_trip_restores_the_model(tmp_path):
    cfg = dataclasses.replace(SMALL["cube"], feature_mixing=False, refine_scale=0.02)
    model = FovaDepth(cfg)
    for p in model.parameters():
        p.data.normal_(0, 0.05)
    path = save_checkpoint(model.checkpoint_state(), tmp_path / "m.pt")
    loaded = load_model(path)
    assert loaded.config == cfg and not loaded.training
    images, poses, _ = box_room("cube", cfg.width)
    with torch.no_grad():
        a, b = model.eval()(images, all_valid(images), poses), loaded(images, all_valid(images), poses)
    torch.testing.assert_close(a["refined"], b["refined"], rtol=0, atol=0)
    with pytest.raises(ValueError, match="unknown key"):
        load_model({"model_config": {**cfg.to_dict(), "colour": 1}, "model": {}})


def test_model_config_checks_its_fields():
    with pytest.raises(ValueError, match="multiples of 32"):
        ModelConfig(height=100)
    with pytest.raises(ValueError, match="square"):
        ModelConfig(canonical="cube", height=64, width=128)
    with pytest.raises(ValueError, match="multiple of 8"):
        ModelConfig(num_hypotheses=20)
    with pytest.raises(ValueError, match="unknown model preset"):
        model_preset("huge")
    assert from_dict(ModelConfig, model_preset("small-cube").to_dict()) == model_preset("small-cube")


def test_forward_checks_its_inputs():
    model = FovaDepth(SMALL["erp"])
    images, poses, _ = box_room("erp", 64)
    valid = all_valid(images)
    with pytest.raises(ValueError, match="V >= 2"):
        model(images[:, :1], valid[:, :1], poses[:, :1])
    with pytest.raises(ValueError, match="valid must have shape"):
        model(images, valid[..., 1:], poses)
    with pytest.raises(ValueError, match="images must be"):
        model(images[:, :, :2], valid, poses)
    with pytest.raises(ValueError, match="canon_to_world"):
        model(images, valid, poses[..., :3, :])


def test_soft_argmin_is_the_expected_distance():
    d = torch.tensor([1.0, 2.0, 4.0])
    logits = torch.tensor([[0.0, 0.0, 0.0], [0.0, 50.0, 0.0]]).reshape(2, 3, 1, 1)
    out = soft_argmin(logits, d)
    torch.testing.assert_close(out.flatten(), torch.tensor([7.0 / 3.0, 2.0]))


def test_the_geometric_mean_estimate_is_the_eval_models_and_training_keeps_the_expectation():
    d = torch.tensor([1.0, 2.0, 4.0])
    logits = torch.tensor([[0.0, 0.0, 0.0], [0.0, 50.0, 0.0], [3.0, -60.0, 3.0]]).reshape(3, 3, 1, 1)
    out = soft_argmin(logits, d, log=True).flatten()
    # equal weights: (1 * 2 * 4)^(1/3) = 2; one peak: its plane; two equal peaks at 1 and 4: 2, where
    # the plain expectation gives 2.5
    torch.testing.assert_close(out, torch.tensor([2.0, 2.0, 2.0]))
    assert soft_argmin(logits, d).flatten()[2] == pytest.approx(2.5)
    gen = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 8, 3, 5, generator=gen)
    d = torch.sort(torch.rand(8, generator=gen) * 10 + 0.1).values
    p = torch.softmax(logits.double(), dim=1)
    want = torch.exp((p * torch.log(d.double()).reshape(1, -1, 1, 1)).sum(1, keepdim=True))
    torch.testing.assert_close(soft_argmin(logits, d, log=True).double(), want, rtol=1e-5, atol=0)
    config = model_preset("small", height=32, width=64, num_hypotheses=8, refine=False)
    torch.manual_seed(0)
    plain = FovaDepth(config).eval()
    geometric = FovaDepth(dataclasses.replace(config, estimate="geometric_mean")).eval()
    geometric.load_state_dict(plain.state_dict())
    images, poses, _ = box_room("erp", 64)
    valid = all_valid(images)
    with torch.no_grad():
        a, b = plain(images, valid, poses)["coarse"], geometric(images, valid, poses)["coarse"]
        assert ((b <= a * (1 + 1e-5)) & (b >= config.d_min)).all()  # the geometric mean is at most the mean
        assert not torch.allclose(a, b)
        plain.train(), geometric.train()
        torch.testing.assert_close(geometric(images, valid, poses)["coarse"], plain(images, valid, poses)["coarse"])
    with pytest.raises(ValueError, match="estimate"):
        model_preset("small", estimate="median")
    with pytest.raises(ValueError, match="estimate"):
        model_preset("small", release_compat=True, estimate="geometric_mean")


def test_view_weighting_ignores_sources_that_did_not_see_a_voxel():
    gen = torch.Generator().manual_seed(1)
    vw = ViewWeighting(4)
    volume = torch.randn(1, 3, 4, 2, 3, 5, generator=gen)  # (B, V, G, D, H, W)
    seen = torch.ones(1, 3, 2, 3, 5, dtype=torch.bool)
    seen[:, 1:, 0] = False  # only source 0 saw the first hypothesis
    seen[:, :, 1, 0] = False  # nobody saw these
    out = vw(volume, seen)
    torch.testing.assert_close(out[:, :, 0], volume[:, 0, :, 0])
    assert (out[:, :, 1, 0] == 0).all()
    weights = torch.softmax(vw.scores(volume.reshape(3, 4, -1)).reshape(1, 3, 1, 2, 3, 5), dim=1)
    torch.testing.assert_close(out[:, :, 1, 1:], (weights * volume).sum(1)[:, :, 1, 1:])
    cube = volume.reshape(1, 3, 1, 4, 2, 3, 5)  # (B, V, 6 -> 1 face, G, ...)
    torch.testing.assert_close(vw(cube, seen[:, :, None], group_dim=3)[:, 0], out)


def test_resnet_weights_initialise_both_encoders_and_checkpoints_do_not_need_the_file(tmp_path):
    from fova_warp.nets import ResNet34

    state = {k: v + 0.5 if v.is_floating_point() else v for k, v in ResNet34(3, 4).state_dict().items()}
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)
    path = tmp_path / "resnet34-local.pth"
    torch.save(state, path)
    model = FovaDepth(dataclasses.replace(SMALL["erp"], resnet_weights=str(path)))
    features, refinement = model.features.backbone, model.refinement.encoder
    torch.testing.assert_close(features.get_submodule("layer3.5.conv2").weight, state["layer3.5.conv2.weight"])
    torch.testing.assert_close(refinement.get_submodule("layer4.2.bn2").bias, state["layer4.2.bn2.bias"])
    torch.testing.assert_close(model.features.backbone.conv1.weight, state["conv1.weight"])
    assert model.weights_reports["refinement"].mismatched == ["conv1.weight"]
    assert "layer4.0.conv1.weight" in model.weights_reports["features"].unexpected
    ckpt = model.checkpoint_state()
    path.unlink()
    loaded = load_model(ckpt)
    assert loaded.config.resnet_weights is None
    torch.testing.assert_close(loaded.features.backbone.conv1.weight, state["conv1.weight"])


def test_refined_clamp_keeps_a_gradient_below_its_floor():
    inv = torch.tensor([1e-5, 0.5], requires_grad=True)
    refined = 1.0 / clamp_min_straight_through(inv, 1e-3)
    torch.testing.assert_close(refined.detach(), torch.tensor([1000.0, 2.0]))
    refined.sum().backward()
    # d(1/c)/dc at the clamped value, passed through to the unclamped input
    torch.testing.assert_close(inv.grad, torch.tensor([-1e6, -4.0]))


def test_relative_pose_maps_reference_points_into_each_source():
    _, poses, _ = box_room("erp", 64, views=3)
    rel = relative_pose(poses)
    expected = torch.linalg.inv(poses[:, 1:].double()) @ poses[:, :1].double()
    torch.testing.assert_close(rel, expected, rtol=0, atol=1e-6)
    x_ref = torch.tensor([0.3, -1.0, 2.0, 1.0], dtype=torch.float64)
    world = poses[0, 0].double() @ x_ref
    for v in (1, 2):
        torch.testing.assert_close(poses[0, v].double() @ (rel[0, v - 1] @ x_ref), world)


def test_two_views_skip_the_view_weighting_and_train_every_other_parameter():
    """With one source the learned weighting is the identity: a training step leaves it out (its
    parameters get no gradient; DDP is built with find_unused_parameters), and the volume is the
    one the weighting gives when a second source sees nothing."""
    cfg = SMALL["erp"]
    images, poses, gt = box_room("erp", cfg.width, views=3)
    valid = all_valid(images)
    model = FovaDepth(cfg).train()
    loss, _ = distance_loss(model(images[:, :2], valid[:, :2], poses[:, :2]), gt)
    loss.backward()
    skipped = {n for n, p in model.named_parameters() if p.grad is None}
    assert skipped == {n for n, _ in model.named_parameters() if n.startswith("view_weighting.")}
    for m in model.modules():  # batch statistics would see the extra view's images
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.eval()
    blind = valid.clone()
    blind[:, 2] = False
    with torch.no_grad():
        two = model(images[:, :2], valid[:, :2], poses[:, :2])["coarse"]
        weighted = model(images, blind, poses)["coarse"]
    torch.testing.assert_close(weighted, two, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("canonical", ["erp", "cube"])
def test_folding_batch_norms_keeps_the_outputs(canonical):
    cfg = SMALL[canonical]
    images, poses, _ = box_room(canonical, cfg.width, views=3)
    model = FovaDepth(cfg).double()
    gen = torch.Generator().manual_seed(5)
    for m in model.modules():  # non-trivial statistics and affine parameters
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.running_mean.normal_(0, 0.1, generator=gen)
            m.running_var.uniform_(0.5, 1.5, generator=gen)
            m.weight.data.uniform_(0.5, 1.5, generator=gen)
            m.bias.data.normal_(0, 0.1, generator=gen)
    model.eval()
    valid = all_valid(images)
    with torch.no_grad():
        before = model(images.double(), valid, poses.double())
        model.fold_batch_norm()
        after = model(images.double(), valid, poses.double())
    assert not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in model.modules())
    for key in ("coarse", "refined"):
        torch.testing.assert_close(after[key], before[key], rtol=1e-9, atol=1e-9)
    with pytest.raises(RuntimeError, match="folded"):
        model.train()
