"""The main job: training lowers the loss, resumes bit for bit, survives kills, DDP agrees, predict works."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from fova_warp.averaging import WeightAverage
from fova_warp.checkpoint import load_checkpoint, save_checkpoint
from fova_warp.data.prerender import build_preset
from fova_warp.data.registry import open_dataset
from fova_warp.models import load_model
from fova_warp.run_config import compose, run_config_from_dict
from fova_warp.schema import ConfigError
from fova_warp.training import TrainingStopped, _adamw_flags, _set_adamw_flags, train

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("data")
    return build_preset("indoor-pinhole-train", root / "train", num=4, width=64, height=48, progress=False)


def _cfg(data: Path, run_root: Path, **train):
    overrides = [
        "model.height=32",
        "model.width=64",
        "model.num_hypotheses=8",
        f"data.train=folder:{data}",
        "data.test=[]",
        "data.color_jitter=0.0",
        "optim.milestones=[]",
        "optim.lr=3.0e-4",
        f"runs_dir={run_root}",
        "train.max_minutes=null",
        "train.min_steps=null",
    ]
    overrides += [f"train.{k}={v}" for k, v in train.items()]
    return compose("small", overrides=overrides)


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path)["model"]


def _scalars(run_dir: Path) -> dict[str, dict[int, float]]:
    """The run's TensorBoard scalars as TensorBoard itself reads them: tag -> {step: value}."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (events,) = (run_dir / "tb").glob("events.out.tfevents.*")  # one writer, one file
    acc = EventAccumulator(str(events), size_guidance={"scalars": 0})  # 0: keep every event
    acc.Reload()
    return {tag: {e.step: e.value for e in acc.Scalars(tag)} for tag in acc.Tags()["scalars"]}


def test_short_training_run_lowers_the_loss(tiny_data, tmp_path):
    cfg = _cfg(tiny_data, tmp_path, steps=40, batch_size=2, era="false", log_every=1, checkpoint_every=40)
    losses = []
    import fova_warp.training as tr

    original = tr.distance_loss

    def spy(out, gt, **kw):
        loss, parts = original(out, gt, **kw)
        losses.append(loss.item())
        return loss, parts

    tr.distance_loss = spy
    try:
        train(cfg, tmp_path / "run", progress=False)
    finally:
        tr.distance_loss = original
    assert np.mean(losses[-8:]) < 0.7 * np.mean(losses[:8]), losses
    assert (tmp_path / "run" / "config.yaml").is_file()
    # the curves, read back by TensorBoard's own reader: every step (log_every=1), the loss the
    # step computed, the constant learning rate, the loss's one term (no refinement: coarse only)
    scalars = _scalars(tmp_path / "run")
    assert set(scalars) == {"train/loss", "train/lr", "train/steps_per_s", "train/coarse"}
    assert all(sorted(v) == list(range(1, 41)) for v in scalars.values()), {k: sorted(v) for k, v in scalars.items()}
    assert [scalars["train/loss"][k] for k in range(1, 41)] == pytest.approx(losses, rel=1e-6)
    assert scalars["train/coarse"] == pytest.approx(scalars["train/loss"], rel=1e-6)
    assert all(v == pytest.approx(3e-4) for v in scalars["train/lr"].values())
    assert all(v > 0 for v in scalars["train/steps_per_s"].values())


def test_the_report_has_a_learning_curve_of_loss_and_held_out_abs_rel(tiny_data, tmp_path):
    from fova_warp.evaluation import evaluate_run, heldout_abs_rel, load_model_from

    cfg = _cfg(tiny_data, tmp_path, steps=4, log_every=1, checkpoint_every=2)
    cfg = replace(cfg, data=replace(cfg.data, test=(f"folder:{tiny_data}",)), eval=replace(cfg.eval, curve_samples=2))
    final = train(cfg, tmp_path / "run", progress=False)
    curve = load_checkpoint(final)["curve"]
    assert [s for s, _ in curve["loss"]] == [1, 2, 3, 4] and curve["heldout_set"] == f"folder:{tiny_data}"
    assert [s for s, _ in curve["heldout"]] == [2, 4] and all(np.isfinite(v) for _, v in curve["heldout"])
    assert [v for _, v in curve["loss"]] == pytest.approx(list(_scalars(tmp_path / "run")["train/loss"].values()))
    # the last point is the final model's AbsRel on those samples
    model = load_model_from(final, torch.device("cpu"))
    dataset = open_dataset(f"folder:{tiny_data}", cfg.data, split="test")
    assert curve["heldout"][-1][1] == pytest.approx(heldout_abs_rel(model, dataset, 2, normalise=False), rel=1e-5)
    assert _scalars(tmp_path / "run")["heldout/abs_rel"] == pytest.approx(dict(curve["heldout"]))
    evaluate_run(cfg, final, tmp_path / "run")
    report = (tmp_path / "run" / "report.md").read_text()
    assert "## Learning curve" in report and "figures/learning_curve.png" in report
    assert (tmp_path / "run" / "figures" / "learning_curve.png").stat().st_size > 1000
    assert "| 4 |" in report.split("## Learning curve")[1]


def test_training_on_footprint_windows_lowers_the_loss(tiny_data, tmp_path):
    # 64x128: the 50-90 deg views fill a fraction of the frame, so the windows are smaller than it
    cfg = _cfg(tiny_data, tmp_path, steps=40, batch_size=2, era="false", crop="true", checkpoint_every=40)
    cfg = replace(cfg, model=replace(cfg.model, height=64, width=128))
    losses = []
    import fova_warp.models.fova as fova
    import fova_warp.training as tr

    original, around = tr.distance_loss, fova.FootprintCrop.around
    sizes = []

    def spy(out, gt, **kw):
        loss, parts = original(out, gt, **kw)
        losses.append(loss.item())
        return loss, parts

    def windows(valid):
        win = around(valid)
        sizes.append(win.rows.shape[1] * win.cols.shape[1])
        return win

    tr.distance_loss, fova.FootprintCrop.around = spy, windows
    try:
        train(cfg, tmp_path / "run", progress=False)
    finally:
        tr.distance_loss, fova.FootprintCrop.around = original, around
    assert len(sizes) == 40 and max(sizes) < 64 * 128, sizes
    assert np.mean(losses[-8:]) < 0.7 * np.mean(losses[:8]), losses


def test_the_hypothesis_cross_entropy_trains_on_windows_beside_the_log_l1(tiny_data, tmp_path, monkeypatch):
    import fova_warp.training as tr

    cfg = _cfg(tiny_data, tmp_path, steps=2, checkpoint_every=2, era="false", crop="true", hypothesis_ce=0.5)
    cfg = replace(cfg, model=replace(cfg.model, height=64, width=128))
    original, seen = tr.distance_loss, []

    def spy(out, gt, **kw):
        loss, parts = original(out, gt, **kw)
        seen.append((out, kw, loss.detach(), parts))
        return loss, parts

    monkeypatch.setattr(tr, "distance_loss", spy)
    train(cfg, tmp_path / "run", progress=False)
    assert len(seen) == 2
    for out, kw, loss, parts in seen:
        assert kw == {"hypothesis_ce": 0.5} and set(parts) == {"coarse", "hypothesis_ce"}
        assert out["logits"].shape == (2, 8, 16, 32)
        outside = torch.isnan(out["coarse"])  # the window: logits are NaN exactly where coarse is
        assert 0 < outside.sum() < outside.numel()
        assert torch.equal(torch.isnan(out["logits"]), outside.expand_as(out["logits"]))
        assert 0 < parts["hypothesis_ce"] and loss == pytest.approx(parts["coarse"] + parts["hypothesis_ce"])
    assert "train/hypothesis_ce" in _scalars(tmp_path / "run")


def test_the_hypothesis_cross_entropy_needs_a_fova_model(tiny_data, tmp_path):
    cfg = _cfg(tiny_data, tmp_path, steps=1, crop="false", hypothesis_ce=0.1)
    cfg = replace(cfg, model=replace(cfg.model, architecture="cascade", estimate="mean", height=128, width=256))
    with pytest.raises(ConfigError, match="train.hypothesis_ce=0.1 needs a FovaDepth model"):
        train(cfg, tmp_path / "run", progress=False)


def test_a_model_trains_at_its_scaled_canonical_size_and_is_read_at_its_own(tiny_data, tmp_path, monkeypatch):
    import fova_warp.training as tr
    from fova_warp.evaluation import load_model_from
    from fova_warp.pipeline import canonical_cameras

    cfg = _cfg(tiny_data, tmp_path, steps=2, checkpoint_every=2, canonical_scale=0.5)
    cfg = replace(cfg, model=replace(cfg.model, height=64, width=128))
    original, shapes = tr.distance_loss, []

    def spy(out, gt, **kw):
        shapes.append(tuple(gt.shape))
        return original(out, gt, **kw)

    monkeypatch.setattr(tr, "distance_loss", spy)
    final = train(cfg, tmp_path / "run", progress=False)
    assert shapes == [(2, 1, 32, 64)] * 2
    state = load_checkpoint(final)
    assert (state["model_config"]["height"], state["model_config"]["width"]) == (64, 128)
    assert state["run_config"]["train"]["canonical_scale"] == 0.5
    camera, _ = canonical_cameras(load_model_from(final, torch.device("cpu")))
    assert (camera.height, camera.width) == (64, 128)


def test_crop_needs_an_erp_fova_model_without_graphs(tiny_data, tmp_path):
    cfg = _cfg(tiny_data, tmp_path, steps=1, crop="true")
    cube = replace(cfg, model=replace(cfg.model, canonical="cube", height=32, width=32))
    with pytest.raises(ConfigError, match="train.crop needs a FovaDepth ERP model"):
        train(cube, tmp_path / "cube", progress=False)
    assert not (tmp_path / "cube").exists()


def test_resume_reproduces_the_uninterrupted_run_bit_for_bit(tiny_data, tmp_path):
    full = _cfg(tiny_data, tmp_path, steps=4, checkpoint_every=100)
    straight = train(full, tmp_path / "a", progress=False)
    half = replace(full, train=replace(full.train, steps=2))
    first = load_checkpoint(train(half, tmp_path / "b", progress=False))["train_seconds"]
    resumed = train(full, tmp_path / "b", resume=True, progress=False)
    a, b = _weights(straight), _weights(resumed)
    assert load_checkpoint(resumed)["step"] == 4
    assert load_checkpoint(resumed)["train_seconds"] > first > 0  # the loop time of both segments
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_the_weight_average_is_the_ramped_exponential_average_of_every_steps_weights():
    net = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    average = WeightAverage(net, decay=0.9)
    expected = {k: v.double().clone() for k, v in net.state_dict().items()}
    gen = torch.Generator().manual_seed(0)
    for n in range(30):
        for p in net.parameters():
            p.data.add_(torch.randn(p.shape, generator=gen))
        net.train()(torch.randn(4, 3, generator=gen))  # moves the batch-norm statistics too
        d = min(0.9, (1 + n) / (10 + n))
        for k, v in net.state_dict().items():
            if v.is_floating_point():
                expected[k] = d * expected[k] + (1 - d) * v.double()
            else:
                expected[k] = v.clone()
        average.update(net)
    got = average.average.state_dict()
    assert int(got["1.num_batches_tracked"]) == 30
    for k, v in expected.items():
        assert torch.allclose(got[k].double(), v.double(), rtol=1e-5, atol=1e-6), k
    assert not torch.allclose(got["0.weight"], net.state_dict()["0.weight"])  # an average, not a copy
    with pytest.raises(ValueError, match="decay"):
        WeightAverage(net, decay=1.0)
    with pytest.raises(ValueError, match="state entries"):
        average.update(torch.nn.Linear(3, 2))


def test_a_run_with_a_weight_average_resumes_bit_for_bit_and_predicts_with_the_average(tiny_data, tmp_path):
    full = _cfg(tiny_data, tmp_path, steps=4, checkpoint_every=100, ema=0.5)
    straight = load_checkpoint(train(full, tmp_path / "a", progress=False))
    half = replace(full, train=replace(full.train, steps=2))
    train(half, tmp_path / "b", progress=False)
    resumed = load_checkpoint(train(full, tmp_path / "b", resume=True, progress=False))
    assert straight["ema"]["updates"] == resumed["ema"]["updates"] == 4
    for key, value in straight["ema"]["weights"].items():
        assert torch.equal(value, resumed["ema"]["weights"][key]), key
    model = load_model(straight)
    for key, value in model.state_dict().items():
        assert torch.equal(value, straight["ema"]["weights"][key]), key
    weight = next(k for k, v in straight["model"].items() if v.is_floating_point() and v.dim() == 4)
    assert not torch.equal(straight["model"][weight], straight["ema"]["weights"][weight])
    with pytest.raises(ConfigError, match="ema"):
        _cfg(tiny_data, tmp_path, ema=1.5)


def test_an_optimiser_state_saved_by_a_cuda_run_resumes_on_the_cpu_with_this_runs_flags():
    """A CUDA run saves a fused (maybe capturable) AdamW, a CPU run resumes it as foreach with
    its step counters on the CPU, and continues exactly as an uninterrupted CPU run would."""
    torch.manual_seed(0)
    start = torch.randn(5, 3)
    grads = [torch.randn(5, 3) for _ in range(4)]

    def run(opt, p, steps):
        for g in steps:
            p.grad = g.clone()
            opt.step()

    cpu = _adamw_flags(torch.device("cpu"), graphs=False)
    assert cpu == {"fused": False, "foreach": True, "capturable": False}
    assert _adamw_flags(torch.device("cuda"), graphs=True) == {"fused": True, "foreach": False, "capturable": True}
    p_ref = torch.nn.Parameter(start.clone())
    ref = torch.optim.AdamW([p_ref], lr=1e-2, **cpu)
    run(ref, p_ref, grads)

    p_a = torch.nn.Parameter(start.clone())
    saved_by_cuda = torch.optim.AdamW([p_a], lr=1e-2, fused=True)  # fused exists on the CPU too
    run(saved_by_cuda, p_a, grads[:2])
    p_b = torch.nn.Parameter(p_a.detach().clone())
    resumed = torch.optim.AdamW([p_b], lr=1e-2, **cpu)
    resumed.load_state_dict(saved_by_cuda.state_dict())
    assert resumed.param_groups[0]["fused"]  # what load_state_dict alone keeps
    _set_adamw_flags(resumed, cpu, torch.device("cpu"))
    group = resumed.param_groups[0]
    assert (group["fused"], group["foreach"], group["capturable"]) == (False, True, False)
    assert resumed.state[p_b]["step"].device.type == "cpu"
    run(resumed, p_b, grads[2:])
    torch.testing.assert_close(p_b.detach(), p_ref.detach(), rtol=1e-6, atol=1e-7)


def test_a_time_budget_fits_the_schedule_to_the_steps_it_allows(tiny_data, tmp_path, monkeypatch):
    import types

    import fova_warp.training as tr

    # a clock that advances 0.05 s per training step (20 steps/s, after 3 slow warm-up steps):
    # the fitted step count is then exact rather than this machine's
    steps = [0]
    original = tr.distance_loss

    def counting_loss(out, gt, **kw):
        steps[0] += 1
        return original(out, gt, **kw)

    clock = lambda: 0.05 * steps[0] + 0.5 * min(steps[0], 3)  # noqa: E731
    monkeypatch.setattr(tr, "distance_loss", counting_loss)
    monkeypatch.setattr(tr, "time", types.SimpleNamespace(monotonic=clock, strftime=time.strftime))
    cfg = _cfg(tiny_data, tmp_path, steps=10_000, checkpoint_every=10_000, log_every=1)
    cfg = replace(cfg, train=replace(cfg.train, max_minutes=0.1), optim=replace(cfg.optim, milestones=(0.5,)))
    state = load_checkpoint(train(cfg, tmp_path / "run", progress=False))
    planned = state["planned_steps"]  # kept for --resume
    # 6 s budget, 20 steps/s after the warm-up: at step 13 (2.15 s gone) 13 + int(0.97 * 3.85 * 20)
    # = 87, milestone 44; re-fitted at 26 (2.8 s gone) to 26 + int(0.97 * 3.2 * 20) = 88, milestone
    # 44; at 52 the milestone has fired, so the plan stays
    assert planned == 88 and state["step"] == planned == steps[0]
    lr = _scalars(tmp_path / "run")["train/lr"]  # after step k: the rate of step k + 1
    half = round(0.5 * planned)
    assert lr[half - 1] == pytest.approx(3e-4) and lr[half] == pytest.approx(3e-4 * cfg.optim.gamma)


def test_a_slow_machine_trains_the_minimum_steps_and_says_how_long_that_takes(tiny_data, tmp_path, monkeypatch, capsys):
    import types

    import fova_warp.training as tr

    steps = [0]
    original = tr.distance_loss

    def counting_loss(out, gt, **kw):
        steps[0] += 1
        return original(out, gt, **kw)

    clock = lambda: 0.05 * steps[0] + 0.5 * min(steps[0], 3)  # noqa: E731  (20 steps/s, as above)
    monkeypatch.setattr(tr, "distance_loss", counting_loss)
    monkeypatch.setattr(tr, "time", types.SimpleNamespace(monotonic=clock, strftime=time.strftime))
    cfg = _cfg(tiny_data, tmp_path, steps=10_000, checkpoint_every=10_000, log_every=1)
    budget = replace(cfg.train, max_minutes=0.1, min_steps=150)
    cfg = replace(cfg, train=budget, optim=replace(cfg.optim, milestones=(0.5,)))
    state = load_checkpoint(train(cfg, tmp_path / "run", progress=False))
    # 88 steps fit the 6 s (the test above); the plan is 150, and the clock, past 6 s from step
    # 90 on, does not cut it: at step 13, 2.15 s gone, 137 more steps at 20/s end at 9.0 s
    assert state["planned_steps"] == state["step"] == steps[0] == 150
    out = capsys.readouterr()
    assert "87 of 10000 steps fit at this machine's rate, fewer than train.min_steps=150" in out.out + out.err
    assert re.search(r"training takes 150 steps, about 0\.[12] minutes at this rate", out.out + out.err)
    lr = _scalars(tmp_path / "run")["train/lr"]
    assert lr[74] == pytest.approx(3e-4) and lr[75] == pytest.approx(3e-4 * cfg.optim.gamma)


def test_the_fitted_plan_lies_between_min_steps_and_steps(monkeypatch):
    import types

    import fova_warp.training as tr

    # 10 steps/s measured from step 3 at t=1 to step 13 at t=2; 60 s budget, 58 s left
    monkeypatch.setattr(tr, "time", types.SimpleNamespace(monotonic=lambda: 2.0))
    fit = lambda **train: tr._fit_budget(  # noqa: E731
        compose("small", overrides=[f"train.{k}={v}" for k, v in {"max_minutes": 1, **train}.items()]),
        13,
        (3, 1.0),
        0.0,
        1,
        torch.device("cpu"),
    )
    assert fit(min_steps="null") == (575, 575, pytest.approx((2.0 + 562 / 10) / 60))  # 13 + int(0.97 * 58 * 10)
    assert fit(min_steps=800) == (800, 575, pytest.approx((2.0 + 787 / 10) / 60))
    assert fit(min_steps=800, steps=700) == (700, 575, pytest.approx((2.0 + 687 / 10) / 60))
    assert fit(min_steps=800, steps=500) == (500, 500, pytest.approx((2.0 + 487 / 10) / 60))


def test_min_steps_must_be_positive_and_is_capped_by_the_steps():
    with pytest.raises(ConfigError, match=r"config.train: min_steps must be >= 1 or null, got 0"):
        compose("small", overrides=["train.min_steps=0"])
    assert compose("small", overrides=["train.steps=100"]).train.min_steps == 800  # plans 100 at most


def test_an_ablation_gives_every_run_the_steps_its_first_run_fitted_to_the_budget(tiny_data, tmp_path):
    from fova_warp.ablation import run_ablation

    cfg = _cfg(tiny_data, tmp_path, steps=10_000, checkpoint_every=10_000)
    cfg = replace(cfg, train=replace(cfg.train, max_minutes=0.05))
    run_ablation(cfg, "era", [0])
    (root,) = tmp_path.glob("ablation-era-*")
    states = {p.parent.parent.name: load_checkpoint(p) for p in root.glob("*/checkpoints/last.pt")}
    assert sorted(states) == ["with_ERA-seed0", "without_ERA-seed0"]
    first, second = states["with_ERA-seed0"], states["without_ERA-seed0"]
    assert 0 < first["step"] < 10_000 and second["step"] == first["step"]
    assert second["run_config"]["train"]["max_minutes"] is None
    assert second["run_config"]["train"]["era"] is False


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tiny_data, tmp_path, monkeypatch):
    import fova_warp.training as tr

    cfg = _cfg(tiny_data, tmp_path, steps=2, checkpoint_every=1)
    train(cfg, tmp_path / "run", progress=False)
    good = _weights(tmp_path / "run" / "checkpoints" / "last.pt")
    original = tr.distance_loss

    def poisoned(out, gt, **kw):  # a NaN in the ground truth of one batch, as a corrupt file would give
        loss, parts = original(out, gt, **kw)
        return loss * float("nan"), parts

    monkeypatch.setattr(tr, "distance_loss", poisoned)
    longer = replace(cfg, train=replace(cfg.train, steps=4))
    with pytest.raises(TrainingStopped, match="non-finite"):
        train(longer, tmp_path / "run", resume=True, progress=False)
    after = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    assert after["step"] == 2
    assert all(torch.equal(good[k], after["model"][k]) for k in good)


def _train_cli(capsys, *argv: str) -> tuple[int, str]:
    """`python -m fova_warp.train ARGV` in this process: (exit code, stderr)."""
    from fova_warp.train import main

    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def _tiny_sets(tiny_data: Path, runs_dir: Path, *overrides: str) -> list[str]:
    sets = ["model.height=32", "model.width=64", "model.num_hypotheses=8", f"data.train=folder:{tiny_data}"]
    sets += ["data.test=[]", "train.max_minutes=null", "train.checkpoint_every=1", f"runs_dir={runs_dir}", *overrides]
    return [a for text in sets for a in ("--set", text)]


def test_a_diverging_learning_rate_keeps_a_sane_checkpoint_and_the_suggested_resume_recovers(
    tiny_data, tmp_path, capsys
):
    import re

    from fova_warp.models import build_model, load_model
    from fova_warp.training import weight_bound

    # from the start: the first update blows the weights up, and no checkpoint may keep them
    rc, err = _train_cli(
        capsys, "--no-eval", *_tiny_sets(tiny_data, tmp_path / "fresh", "optim.lr=1e30", "train.steps=2")
    )
    assert rc == 2 and "not sane" in err and "start a new run with a lower learning rate" in err, err
    assert not list((tmp_path / "fresh").glob("*/checkpoints/last.pt"))

    milestones = "optim.milestones=[0.5, 1.0]"  # steps 1 and 2
    rc, err = _train_cli(capsys, "--no-eval", *_tiny_sets(tiny_data, tmp_path / "runs", "train.steps=2", milestones))
    assert rc == 0, err
    (run,) = (tmp_path / "runs").iterdir()
    last = run / "checkpoints" / "last.pt"
    good = load_checkpoint(last)
    # a resume that raises the rate diverges; the step-2 checkpoint stays, and the message names
    # the command that continues it at the rate it was raised from
    rc, err = _train_cli(capsys, "--resume", run, "--no-eval", "--set", "optim.lr=1e30", "--set", "train.steps=4")
    assert rc == 2 and "not sane" in err, err
    kept = load_checkpoint(last)
    assert kept["step"] == 2 and all(torch.equal(good["model"][k], kept["model"][k]) for k in good["model"])
    cfg = run_config_from_dict(kept["run_config"])
    torch.manual_seed(cfg.train.seed)
    bound = weight_bound(build_model(cfg.model))
    assert max(float(p.detach().abs().max()) for p in load_model(last).parameters()) < bound
    command = re.search(r"python -m fova_warp\.train (--resume \S+ --set optim\.lr=\S+)", err)
    assert command is not None, err
    assert command.group(1) == f"--resume {run} --set optim.lr=0.0003"

    rc, err = _train_cli(capsys, *command.group(1).split(), "--no-eval", "--set", "train.steps=3")
    assert rc == 0, err
    rc, err = _train_cli(capsys, "--resume", run, "--no-eval", "--set", "optim.lr=1e-4", "--set", "train.steps=4")
    assert rc == 0, err
    state = load_checkpoint(last)
    assert state["step"] == 4
    assert state["history"] == [
        {"step": 2, "key": "train.steps", "old": 2, "new": 3},
        {"step": 3, "key": "optim.lr", "old": 3e-4, "new": 1e-4},
        {"step": 3, "key": "train.steps", "old": 3, "new": 4},
    ]
    # the new base rate under the schedule: the first run's milestones (steps 1 and 2) have passed
    assert [g["lr"] for g in state["optimizer"]["param_groups"]] == [pytest.approx(1e-4 * cfg.optim.gamma**2)]
    assert state["run_config"]["optim"]["lr"] == 1e-4
    assert all(torch.isfinite(t).all() for t in state["model"].values() if t.is_floating_point())


def test_a_resume_may_not_change_the_length_of_a_run_that_fitted_it_to_its_time_budget(tiny_data, tmp_path):
    cfg = _cfg(tiny_data, tmp_path, steps=1, checkpoint_every=1)
    last = train(cfg, tmp_path / "run", progress=False)
    state = load_checkpoint(last)
    save_checkpoint({**state, "planned_steps": 1}, last)  # as a run cut to its budget leaves it
    longer = replace(cfg, train=replace(cfg.train, steps=3))
    with pytest.raises(ConfigError, match=r"train.steps: this run fitted its schedule .* \(1 steps\)"):
        train(longer, tmp_path / "run", resume=True, progress=False)
    assert load_checkpoint(last)["step"] == 1


def _launch(tiny_data: Path, run_dir: Path, steps: int) -> subprocess.Popen:
    args = [
        sys.executable, "-m", "fova_warp.train", "--no-eval", "--set", "model.height=32", "--set", "model.width=64",
        "--set", "model.num_hypotheses=8", "--set", f"data.train=folder:{tiny_data}", "--set", "data.test=[]",
        "--set", f"train.steps={steps}", "--set", "train.checkpoint_every=1", "--set", f"runs_dir={run_dir}",
    ]  # fmt: skip
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_for_checkpoint(run_root: Path, proc: subprocess.Popen, timeout: float = 240.0) -> Path:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = list(run_root.glob("*/checkpoints/last.pt"))
        if found:
            return found[0]
        if proc.poll() is not None:
            raise AssertionError(f"training exited early:\n{proc.stdout.read()}")
        time.sleep(0.2)
    raise AssertionError("no checkpoint appeared")


@pytest.mark.slow
def test_sigterm_checkpoints_and_exits_cleanly_and_sigkill_leaves_a_loadable_checkpoint(tiny_data, tmp_path):
    proc = _launch(tiny_data, tmp_path / "term", steps=1000)
    _wait_for_checkpoint(tmp_path / "term", proc)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out
    assert "SIGTERM: checkpoint at step" in out
    ckpt = next((tmp_path / "term").glob("*/checkpoints/last.pt"))
    step = load_checkpoint(ckpt)["step"]
    assert 1 <= step < 1000

    proc = _launch(tiny_data, tmp_path / "kill", steps=1000)
    _wait_for_checkpoint(tmp_path / "kill", proc)
    proc.kill()
    proc.communicate(timeout=60)
    ckpt = next((tmp_path / "kill").glob("*/checkpoints/last.pt"))
    state = load_checkpoint(ckpt)
    assert state["step"] >= 1
    # the kill may land inside a write and leave its temporary file (nothing can remove it then);
    # the next save of last.pt, as a resume makes, clears every such leftover
    (ckpt.parent / "last.pt.killed.tmp").write_bytes(b"partial")
    save_checkpoint(state, ckpt)
    assert not list(ckpt.parent.glob("*.tmp"))
    assert load_checkpoint(ckpt)["step"] == state["step"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _init_gloo(rank: int, world: int, port: int) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world))
    os.environ["LOCAL_RANK"] = str(rank)
    torch.set_num_threads(1)


def _ddp_worker(rank: int, world: int, port: int, cfg, run_dir: str) -> None:
    _init_gloo(rank, world, port)
    try:
        train(cfg, Path(run_dir), progress=False)
    finally:
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


def _first_step_gradients(cfg, rank: int, world: int) -> tuple[float, dict[str, torch.Tensor]]:
    """The loss and the parameter gradients of training step 0 as `train()` takes it on `rank` of
    `world` processes (this rank's EpochOrder slice, the canonical warp, the loss, the DDP
    wrapping), with the model and its inputs in float64."""
    from fova_warp.data.registry import open_dataset
    from fova_warp.models import build_model
    from fova_warp.pipeline import canonical_camera
    from fova_warp.runtime import init_distributed
    from fova_warp.training import EpochOrder, distribute, rank_batch, step_loss

    got_rank, got_world, local_rank = init_distributed()
    assert (got_rank, got_world) == (rank, world)
    device = torch.device("cpu")
    torch.manual_seed(cfg.train.seed)  # the same initial weights in every process, as train() seeds
    dataset = open_dataset(cfg.data.train, cfg.data, split="train", rank=rank, world=world)
    order = EpochOrder(len(dataset), cfg.train.batch_size, cfg.train.seed, rank, world)
    camera = canonical_camera(cfg.model.canonical, cfg.model.height, cfg.model.width)
    model = build_model(cfg.model).double()
    net = distribute(model, device, local_rank, world)
    assert isinstance(net, torch.nn.parallel.DistributedDataParallel) == (world > 1)
    generator = torch.Generator().manual_seed(0)  # unused: no ERA, no jitter
    canon = rank_batch(dataset, order, 0, cfg, camera, generator, device, dtype=torch.float64)
    assert canon.images.shape[0] == cfg.train.batch_size // world
    loss, _ = step_loss(net, canon, freeze_bn=cfg.train.freeze_bn, amp_dtype=None)
    loss.backward()
    grads = {n: p.grad.detach().clone() for n, p in model.named_parameters() if p.grad is not None}
    return loss.item(), grads


def _gradient_worker(rank: int, world: int, port: int, cfg, out: str) -> None:
    _init_gloo(rank, world, port)
    try:
        loss, grads = _first_step_gradients(cfg, rank, world)
        torch.save({"loss": loss, "grads": grads}, Path(out) / f"rank{rank}.pt")
    finally:
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_ddp_gradients_of_two_processes_are_the_single_process_gradient_of_the_global_batch(
    tiny_data, tmp_path, monkeypatch
):
    """What DDP must guarantee, to float64 rounding on any CPU and thread count: two gloo
    processes of one sample each all-reduce the gradient of the 2-sample global batch that one
    process computes (the loss is a mean over samples, so the mean of the ranks' gradients), and
    their losses average to its loss. Step 0 only: the later weights follow from the gradients,
    and Adam's update amplifies rounding of near-zero gradients to a full step either way."""
    # ERA and jitter draw from per-rank generators, and batch norm in training mode normalises
    # each rank's own batch: off, so that both runs compute the same function of the same samples.
    cfg = _cfg(tiny_data, tmp_path, batch_size=2, era="false", freeze_bn="true", amp="false")
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    loss_one, grads_one = _first_step_gradients(cfg, 0, 1)
    mp.spawn(_gradient_worker, args=(2, _free_port(), cfg, str(tmp_path)), nprocs=2, join=True)
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
    assert ranks[0]["loss"] != ranks[1]["loss"]  # the ranks saw different samples
    # distance_loss sums in float32 (log_l1 casts): the mean of the ranks' losses meets the
    # global batch's to the float32 rounding of that mean (2^-24 relative; a few ulps here)
    assert (ranks[0]["loss"] + ranks[1]["loss"]) / 2 == pytest.approx(loss_one, rel=2**-21, abs=0)
    for r in ranks:
        assert r["grads"].keys() == grads_one.keys()
    one = torch.cat([g.flatten() for g in grads_one.values()])
    norm = float(one.norm())
    assert norm > 0
    for r in ranks:  # the all-reduce leaves every rank the same averaged gradient
        ddp = torch.cat([r["grads"][k].flatten() for k in grads_one])
        # float64 rounding of a sum of ~1e5 terms stays below 1e-16 * 1e5 of the gradient's size;
        # a wrong reduction or a wrong sample is off by the gradient's own size
        err = float((ddp - one).norm())
        assert err <= 1e-10 * norm, f"|g_ddp - g_single| = {err:.3e} vs |g_single| = {norm:.3e}"


@pytest.mark.slow
def test_a_two_process_ddp_run_completes_and_writes_a_checkpoint_that_loads(tiny_data, tmp_path):
    from fova_warp.models import load_model

    cfg = _cfg(tiny_data, tmp_path, steps=2, batch_size=2, checkpoint_every=100)
    mp.spawn(_ddp_worker, args=(2, _free_port(), cfg, str(tmp_path / "two")), nprocs=2, join=True)
    ckpt = tmp_path / "two" / "checkpoints" / "last.pt"
    assert load_checkpoint(ckpt)["step"] == 2
    model = load_model(ckpt)
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_config_errors_name_the_key(tiny_data, tmp_path):
    with pytest.raises(ConfigError, match="valid keys"):
        compose("small", overrides=["train.stepz=3"])
    with pytest.raises(ConfigError, match="model"):
        compose("small", overrides=["model.height=33"])
    with pytest.raises(ConfigError, match=r"config.train: max_minutes must be > 0"):
        compose("small", overrides=["train.max_minutes=0"])
    with pytest.raises(ConfigError, match=r"config.train: steps must be >= 1"):
        compose("small", overrides=["train.steps=0"])
    with pytest.raises(ConfigError, match=r"canonical_scale must be finite and > 0"):
        compose("small", overrides=["train.canonical_scale=0"])
    # the scaled size keeps the stride and the aspect: 256x512 -> 192x384, paper-erp 384x1024 -> 288x768
    small = compose("small").training_model()
    assert (small.height, small.width) == (192, 384)
    paper = compose("paper-erp", overrides=["train.canonical_scale=0.75"]).training_model()
    assert (paper.height, paper.width) == (288, 768)
    assert compose("paper-erp").training_model() == compose("paper-erp").model
    cfg = _cfg(tiny_data, tmp_path, batch_size=64)
    with pytest.raises(ConfigError, match="batch_size"):
        train(cfg, tmp_path / "x", progress=False)
