"""CUDA-graph replay (fova_warp.graphs): the refusals run everywhere, the replays on a GPU."""

from __future__ import annotations

import pytest
import torch

from fova_warp.graphs import GraphedInference, GraphedTrainStep, StateSnapshot
from fova_warp.losses import distance_loss
from fova_warp.models import FovaDepth, ModelConfig
from fova_warp.schema import ConfigError

ERP = ModelConfig(canonical="erp", height=64, width=128, num_hypotheses=16)
cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def inputs(cfg: ModelConfig, seed: int, device: str = "cpu", b: int = 1):
    """Random images, all valid, random rotations with a 0.5 baseline, GT in [0.5, 20]."""
    gen = torch.Generator().manual_seed(seed)
    w, v = cfg.width, 2
    shape = (b, v, 6, 3, w, w) if cfg.canonical == "cube" else (b, v, 3, cfg.height, w)
    images = torch.rand(shape, generator=gen)
    valid = torch.ones(shape[:-3] + shape[-2:], dtype=torch.bool)
    q, r = torch.linalg.qr(torch.randn(b * v, 3, 3, generator=gen, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1))[:, None, :]
    q = q * torch.det(q)[:, None, None]
    poses = torch.eye(4, dtype=torch.float64).repeat(b, v, 1, 1)
    poses[:, :, :3, :3] = q.reshape(b, v, 3, 3)
    t = torch.randn(b, v, 3, generator=gen, dtype=torch.float64)
    poses[:, :, :3, 3] = 0.5 * t / t.norm(dim=-1, keepdim=True)
    gt_shape = (b, 6, 1, w, w) if cfg.canonical == "cube" else (b, 1, cfg.height, w)
    gt = 0.5 + 19.5 * torch.rand(gt_shape, generator=gen)
    return [x.to(device) for x in (images, valid, poses.float(), gt)]


def test_graphs_refuse_cpu_models_and_cube_models():
    images, valid, poses, _ = inputs(ERP, 0)
    with pytest.raises(ValueError, match="CUDA device"):
        GraphedInference(FovaDepth(ERP).eval(), images, valid, poses)
    with pytest.raises(ValueError, match="autocast_dtype"):
        GraphedInference(FovaDepth(ERP).eval(), images, valid, poses, autocast_dtype=torch.int8)
    cube = ModelConfig(canonical="cube", height=32, width=32, num_hypotheses=16)
    with pytest.raises(ValueError, match="ERP model"):
        GraphedInference(FovaDepth(cube).eval(), *inputs(cube, 0)[:3])


def test_training_with_cuda_graphs_needs_a_gpu(tmp_path):
    from fova_warp.run_config import compose
    from fova_warp.training import train

    cfg = compose(
        "small",
        overrides=["train.cuda_graphs=true", "train.device=cpu", f"data.cache={tmp_path}", "train.steps=1"],
    )
    with pytest.raises(ConfigError, match="cuda_graphs"):
        train(cfg, tmp_path / "run", progress=False)


def test_state_snapshot_undoes_optimiser_steps_in_place():
    """What GraphedTrainStep does after its warm-up: the next step is the first step again."""

    def make():
        torch.manual_seed(0)
        model = FovaDepth(ERP).train()
        return model, torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4, foreach=True)

    images, valid, poses, gt = inputs(ERP, 4, b=2)

    def step(model, opt):
        loss, _ = distance_loss(model(images, valid, poses), gt)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return loss.item()

    fresh, fresh_opt = make()
    first = step(fresh, fresh_opt)
    model, opt = make()
    storage = [p.data_ptr() for p in model.parameters()]
    snap = StateSnapshot(model, opt)
    step(model, opt), step(model, opt)  # warm-up steps: weights, BN statistics, AdamW state move
    snap.restore()
    assert [p.data_ptr() for p in model.parameters()] == storage  # in place
    assert all(float(s["step"]) == 0 and not s["exp_avg"].any() for s in opt.state.values())
    assert step(model, opt) == first
    for p, q in zip(model.parameters(), fresh.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    for p, q in zip(model.buffers(), fresh.buffers(), strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)


@cuda
def test_graphed_inference_matches_eager_and_checks_its_inputs():
    torch.manual_seed(0)
    model = FovaDepth(ERP).cuda().eval()
    first = inputs(ERP, 1, "cuda")[:3]
    graphed = GraphedInference(model, *first)
    for seed in (2, 3):  # new inputs each call: the copy into the captured buffers is what runs
        x = inputs(ERP, seed, "cuda")[:3]
        with torch.no_grad():
            eager = model(*x)
        out = graphed(*x)
        for key in ("coarse", "refined"):
            err = (out[key] - eager[key]).abs().max() / eager[key].abs().max()
            assert err < 1e-5, (key, float(err))
    images, valid, poses = first
    with pytest.raises(ValueError, match="images must match"):
        graphed(images[:, :, :, :32], valid, poses)
    with pytest.raises(ValueError, match="canon_to_world must match"):
        graphed(images, valid, poses.double())
    bad = poses.clone()
    bad[0, 1, 0, 3] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        graphed(images, valid, bad)


@cuda
@pytest.mark.parametrize("fused", [False, True], ids=["foreach", "fused"])
def test_graphed_training_steps_follow_eager_steps(fused):
    batches = [inputs(ERP, 10 + k, "cuda", b=2) for k in range(3)]

    def make():
        torch.manual_seed(0)
        model = FovaDepth(ERP).cuda().train()
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4, capturable=True, fused=fused)
        return model, opt

    def eager_run():
        model, opt = make()
        losses = []
        for images, valid, poses, gt in batches:
            loss, _ = distance_loss(model(images, valid, poses), gt)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(loss.item())
        return losses, torch.cat([p.detach().flatten() for p in model.parameters()])

    torch.manual_seed(0)
    initial = torch.cat([p.detach().flatten() for p in FovaDepth(ERP).parameters()]).cuda()
    eager, eager_weights = eager_run()
    _, again = eager_run()

    model, opt = make()
    step = GraphedTrainStep(model, opt, *batches[0], autocast_dtype=None)
    graphed = [float(step(*b)[0]) for b in batches]
    # the warm-up before capture was undone: the first replayed step starts from the same weights
    assert graphed[0] == pytest.approx(eager[0], rel=1e-5)
    assert graphed == pytest.approx(eager, rel=1e-3)
    # Adam moves a weight by ~lr whatever its gradient's size, so weights whose gradient is
    # rounding noise (conv biases before a BatchNorm; the sweep's backward adds with atomics)
    # step either way from run to run: seen on an H100, 4.9e-4 max difference, 9 % of the update's
    # norm. The graphed run must agree with the eager one about as closely as two eager runs do.
    moved = (eager_weights - initial).norm()
    noise = float((again - eager_weights).norm() / moved)
    graphed_weights = torch.cat([p.detach().flatten() for p in model.parameters()])
    drift = float((graphed_weights - eager_weights).norm() / moved)
    assert drift < max(1.5 * noise + 0.02, 0.05), (drift, noise)
