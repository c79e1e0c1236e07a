"""The 360MVSNet-style baseline: pyramid shapes, forward and backward with finite gradients for
both feature extractors, its presets (with and without ERA), input and config checks."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from test_model import all_valid, box_room

from fova_warp.losses import distance_loss
from fova_warp.models import ModelConfig, build_model, load_model
from fova_warp.models.mvsnet360 import PYRAMID_CHANNELS, FCNPyramid, MVSNet360, ResNetPyramid
from fova_warp.nets import ErpPadding
from fova_warp.run_config import compose, to_dict
from fova_warp.schema import ConfigError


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


def test_comparison_gives_every_method_the_same_data_budget_and_size():
    from fova_warp.comparison import DEFAULT_METHODS, METHODS, comparison_rows, format_table, method_config

    cfgs = {m: method_config(m, steps=7, device="cpu", max_samples=3) for m in METHODS}
    for cfg in cfgs.values():
        assert (cfg.train.steps, cfg.train.batch_size, cfg.train.seed, cfg.train.max_minutes) == (7, 2, 0, None)
        assert (cfg.data.train, cfg.data.test, cfg.eval.max_samples) == (
            "synthetic:indoor-pinhole-train",
            ("synthetic:erp-test",),
            3,
        )
        size = (cfg.model.height, cfg.model.width)
        assert size == ((64, 64) if cfg.model.canonical == "cube" else (128, 256))
        assert cfg.training_model() == cfg.model  # every method trains at the shared size too
        assert cfg.train.era == (cfg.name not in ("360mvsnet-fcn", "360mvsnet-resnet"))
    assert cfgs["360mvsnet-fcn"].model.mvsnet_features == "fcn"
    assert cfgs["ours-erp"].model.architecture == "fova" and cfgs["cascade-erp"].model.architecture == "cascade"
    keys = ("abs_rel", "sq_rel", "rmse", "delta1", "delta2", "delta3")
    metrics = {"coarse": dict.fromkeys(keys, 0.5), "refined": {**dict.fromkeys(keys, 0.25), "delta1": 0.9}}
    results = {m: {"metrics": {"t": metrics}} for m in DEFAULT_METHODS}
    rows = comparison_rows(results, "t")
    labels = [label for label, _ in rows]
    assert labels[:3] == ["360MVSNet-FCN", "360MVSNet-ResNet", "360MVSNet-ResNet-ERA"] and labels[-1].endswith("+R")
    table = format_table(rows).splitlines()
    assert table[0].startswith("| Method | AbsRel") and len(table) == 2 + len(rows)
    # lower is better for the errors, higher for the deltas
    assert table[-1].split(" | ")[1:5] == ["**0.250**", "**0.250**", "**0.250**", "**0.900**"]
    assert table[2].split(" | ")[1:6] == ["0.500", "0.500", "0.500", "0.500", "**0.500**"]


def test_an_interrupted_method_stops_the_whole_comparison(monkeypatch, tmp_path, capsys):
    import fova_warp.training as train_module
    from fova_warp import compare

    calls = []

    def interrupted(cfg, run_dir, **kwargs):
        calls.append(cfg.name)
        raise train_module.TrainingInterrupted(f"SIGINT: checkpoint at step 3 in {run_dir}")

    monkeypatch.setattr(train_module, "train", interrupted)
    rc = compare.main(["--budget-steps", "5", "--device", "cpu", "--runs-dir", str(tmp_path)])
    assert rc == 0 and len(calls) == 1
    assert "comparison stopped" in capsys.readouterr().out
    assert not list(tmp_path.glob("compare-*/compare.md"))


def _fake_part(root, names, images=3, **config_kwargs):
    """A comparison part as run_compare writes it, with made-up metrics (the merge reads only files)."""
    from fova_warp.comparison import method_config, write_comparison
    from fova_warp.run_config import to_dict

    keys = ("abs_rel", "sq_rel", "rmse", "delta1", "delta2", "delta3")
    results = {}
    for i, name in enumerate(names):
        m = dict.fromkeys(keys, 0.1 * (i + 1))
        summary = {"coarse": m, "refined": m, "constant": m, "constant_distance_m": 2.0, "num_images": images}
        cfg = method_config(name, device="cpu", **config_kwargs)
        results[name] = {"preset": name, "config": to_dict(cfg), "parameters": 1, "train_s": 1.0,
                         "metrics": {"synthetic:erp-test": summary}}  # fmt: skip
    write_comparison(root, results, ["synthetic:erp-test"])
    return root


def test_comparison_parts_merge_into_one_table_and_refuse_other_budgets(tmp_path, capsys):
    from fova_warp import compare

    a = _fake_part(tmp_path / "a", ["ours-erp", "360mvsnet-fcn"], steps=7)
    b = _fake_part(tmp_path / "b", ["ours-cube"], steps=7)
    rc = compare.main(["--merge", str(a), str(b / "compare.json"), "--runs-dir", str(tmp_path / "out")])
    assert rc == 0
    (merged,) = (tmp_path / "out").glob("compare-*-merged")
    # the paper's order: baselines first, whichever part they came from
    assert list(json.loads((merged / "compare.json").read_text())) == ["360mvsnet-fcn", "ours-cube", "ours-erp"]
    table = (merged / "compare.md").read_text()
    assert table.index("360MVSNet-FCN") < table.index("Ours Cube") < table.index("Ours ERP")
    other_budget = _fake_part(tmp_path / "c", ["cascade-erp"], steps=9)
    other_size = _fake_part(tmp_path / "d", ["cascade-erp"], steps=7, size="medium")
    cube_other_size = _fake_part(tmp_path / "e", ["cascade-cube"], steps=7, size="medium")  # vs an ERP part
    fewer_images = _fake_part(tmp_path / "f", ["cascade-erp"], images=2, steps=7)
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "compare.json").write_text('{"ours-erp": {"metrics": {}}}')
    cases = [
        (other_budget, "train.steps: 9 vs 7"),
        (other_size, "size: 'medium' vs 'small'"),
        (cube_other_size, "size"),
        (fewer_images, "images: 2 vs 3"),
        (tmp_path / "g", "not a compare.json"),
        (tmp_path / "none", "no compare.json"),
    ]
    for part, why in cases:
        capsys.readouterr()
        assert compare.main(["--merge", str(a), str(part), "--runs-dir", str(tmp_path / "out")]) == 2
        assert why in capsys.readouterr().err


def test_an_interrupted_comparison_resumes_keeping_finished_methods(monkeypatch, tmp_path, capsys):
    # Control flow only (training and evaluation are exercised by their own tests): the fake
    # training writes what the real one leaves behind — config.yaml, and a checkpoint on SIGTERM.
    import yaml

    import fova_warp.evaluation as evaluate_module
    import fova_warp.training as train_module
    from fova_warp import compare
    from fova_warp.checkpoint import save_checkpoint
    from fova_warp.run_config import to_dict

    calls = []

    def fake_train(cfg, run_dir, resume=False, progress=True):
        calls.append((cfg.name, resume))
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
        if cfg.name == "ours-erp" and not resume:  # an hour of training before the signal
            save_checkpoint({"step": 3, "train_seconds": 3600.0}, run_dir / "checkpoints" / "last.pt")
            raise train_module.TrainingInterrupted(f"SIGTERM: checkpoint at step 3 in {run_dir}")
        return run_dir / "final.pt"

    keys = ("abs_rel", "sq_rel", "rmse", "delta1", "delta2", "delta3")
    m = dict.fromkeys(keys, 0.5)
    summary = {"coarse": m, "refined": m, "constant": m, "constant_distance_m": 2.0, "num_images": 3}
    monkeypatch.setattr(train_module, "train", fake_train)
    monkeypatch.setattr(evaluate_module, "load_model_from", lambda final, dev: torch.nn.Linear(2, 2))
    monkeypatch.setattr(evaluate_module, "evaluate_dataset", lambda *a, **k: {"summary": summary})
    args = ["--budget-steps", "5", "--device", "cpu", "--runs-dir", str(tmp_path), "--methods", "360mvsnet-fcn"]
    args += ["ours-erp"]
    assert compare.main(args) == 0
    assert "--resume" in capsys.readouterr().out
    (root,) = tmp_path.glob("compare-*")
    assert list(json.loads((root / "compare.json").read_text())) == ["360mvsnet-fcn"]
    moved = tmp_path / "elsewhere" / root.name  # a comparison folder may be moved before it resumes
    moved.parent.mkdir()
    root = root.rename(moved)
    assert compare.main([*args, "--resume", str(root)]) == 0
    assert calls == [("360mvsnet-fcn", False), ("ours-erp", False), ("ours-erp", True)]
    results = json.loads((root / "compare.json").read_text())
    assert list(results) == ["360mvsnet-fcn", "ours-erp"]
    assert results["ours-erp"]["train_s"] >= 3600.0  # the interrupted segment counts too
    assert "Ours ERP" in (root / "compare.md").read_text()
    # other options than the interrupted command's: refused, naming the setting
    other = ["--budget-steps", "6", *args[2:], "--resume", str(root)]
    assert compare.main(other) == 2
    assert "train.steps" in capsys.readouterr().err
    assert compare.main([*args, "--resume", str(tmp_path / "none")]) == 2
