"""One inference path: predict and evaluate agree on a pair; release files and ours in every command."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from factories import untrained_checkpoint, write_pair, write_view
from test_release import formula_state_dict

from fova_warp.data.folder import FolderDataset
from fova_warp.data.prerender import build_preset
from fova_warp.evaluate import main as evaluate_main
from fova_warp.evaluation import evaluate_dataset, load_model_from
from fova_warp.metrics import depth_metrics
from fova_warp.models import build_model
from fova_warp.predict import main as predict_main
from fova_warp.prediction import predict
from fova_warp.run_config import compose

SMALL = ["model.height=32", "model.width=64", "model.num_hypotheses=16", "data.test=[]", "eval.figures=0"]


@pytest.fixture(scope="module")
def pair(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("pair")
    return build_preset("fisheye-test", root / "data", num=1, width=64, height=64, progress=False)


def _our_checkpoint(path: Path, normalise: bool) -> Path:
    return untrained_checkpoint(path, [*SMALL, f"train.normalise_baseline={str(normalise).lower()}"])


@pytest.mark.parametrize("normalise", [False, True], ids=["metric", "baseline-normalised"])
def test_predict_and_evaluate_give_the_same_abs_rel_on_a_pair(pair, tmp_path, normalise):
    ckpt = _our_checkpoint(tmp_path / "c.pt", normalise)
    model = load_model_from(ckpt, torch.device("cpu"))
    assert model.normalise_baseline is normalise
    cfg = compose("small", overrides=SMALL)  # the opposite default must not leak in: the model carries its own
    cfg = replace(cfg, train=replace(cfg.train, normalise_baseline=not normalise))
    row = evaluate_dataset(model, cfg, f"folder:{pair}", torch.device("cpu"), progress=False)["rows"][0]
    sample = FolderDataset(pair)[0]
    views = [(sample.images[k], sample.cameras[k], sample.cam_to_world[k].double()) for k in range(2)]
    result = predict(model, views)
    gt = sample.distances[0, 0].float()[None, None]
    abs_rel = float(depth_metrics(result["distance"][None, None], gt)["abs_rel"])
    assert abs(abs_rel - row["abs_rel"]) < 1e-3, (abs_rel, row["abs_rel"])
    flipped = predict(model, views, normalise=not normalise)["distance"]
    assert not torch.allclose(flipped, result["distance"], equal_nan=True)  # the setting matters


def test_predict_cli_writes_every_output_at_a_chosen_canonical_size(pair, tmp_path):
    ckpt = _our_checkpoint(tmp_path / "c.pt", False)
    sample = FolderDataset(pair)[0]
    ref, src = write_pair(tmp_path / "views", sample)
    out = tmp_path / "out"
    args = ["--checkpoint", str(ckpt), "--ref", *ref, "--src", *src, "--device", "cpu"]
    assert predict_main([*args, "--out", str(out), "--canonical-size", "64", "128", "--depth", "z"]) == 0
    for name in ("z_depth.npy", "z_depth_mm.png", "z_depth_color.png", "valid.png", "confidence.npy", "points.ply"):
        assert (out / name).is_file(), name
    meta = json.loads((out / "outputs.json").read_text())
    assert meta["canonical_size"] == [64, 128] and meta["depth"] == "z_depth"
    assert meta["baseline_normalised"] is False
    conf = np.load(out / "confidence.npy")
    ok = np.isfinite(conf)
    assert ok.mean() > 0.5 and (conf[ok] >= 1 / 16 - 1e-5).all() and (conf[ok] <= 1 + 1e-5).all()
    z = np.load(out / "z_depth.npy")
    mm = cv2.imread(str(out / "z_depth_mm.png"), cv2.IMREAD_UNCHANGED)
    good = np.isfinite(z)
    np.testing.assert_allclose(mm[good] / 1000.0, np.clip(z[good], 0, 65.535), atol=1e-3)
    assert (cv2.imread(str(out / "valid.png"), cv2.IMREAD_UNCHANGED) > 0).sum() == good.sum()


def test_predict_checks_out_and_images_before_loading_the_model(pair, tmp_path, capsys):
    sample = FolderDataset(pair)[0]
    ref, src = write_pair(tmp_path, sample)
    taken = tmp_path / "taken"
    taken.write_text("x")
    missing_ckpt = ["--checkpoint", str(tmp_path / "none.pt")]
    assert predict_main([*missing_ckpt, "--ref", *ref, "--src", *src, "--out", str(taken)]) == 2
    assert "is an existing file" in capsys.readouterr().err
    folder_image = [str(tmp_path), *ref[1:]]
    assert predict_main([*missing_ckpt, "--ref", *folder_image, "--src", *src, "--out", str(tmp_path / "o")]) == 2
    assert "not a file" in capsys.readouterr().err
    jpg = tmp_path / "cut.jpg"
    ok, data = cv2.imencode(".jpg", (sample.images[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8))
    jpg.write_bytes(data.tobytes()[: len(data) // 2])
    assert predict_main([*missing_ckpt, "--ref", str(jpg), *ref[1:], "--src", *src, "--out", str(tmp_path / "o")]) == 2
    assert "cut.jpg" in capsys.readouterr().err


def _release_file(path: Path) -> Path:
    torch.save({"state_dict": dict(formula_state_dict("erp-2image")), "epoch": 0}, path)
    return path


@pytest.mark.slow
def test_a_release_checkpoint_runs_in_predict_and_evaluate(pair, tmp_path):
    ckpt = _release_file(tmp_path / "erp_scannet.ckpt")
    sample = FolderDataset(pair)[0]
    ref, src = write_pair(tmp_path, sample)
    cmd = [sys.executable, "-m", "fova_warp.predict", "--checkpoint", str(ckpt), "--ref", *ref, "--src", *src]
    cmd += ["--out", str(tmp_path / "out"), "--canonical-size", "64", "128", "--device", "cpu"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    meta = json.loads((tmp_path / "out" / "outputs.json").read_text())
    assert meta["baseline_normalised"] is True and meta["canonical_size"] == [64, 128]
    assert np.isfinite(np.load(tmp_path / "out" / "distance.npy")).mean() > 0.5
    args = ["--checkpoint", str(ckpt), "--data", f"folder:{pair}", "--device", "cpu", "--out", str(tmp_path / "ev")]
    assert evaluate_main(args) == 0
    assert (tmp_path / "ev" / f"eval-folder_{str(pair).replace('/', '_')}" / "metrics.json").is_file()


def test_evaluate_runs_a_checkpoint_at_a_chosen_canonical_size(pair, tmp_path):
    ckpt = _our_checkpoint(tmp_path / "c.pt", False)
    cfg = compose("small", overrides=SMALL)
    for size in [(32, 64), (64, 128)]:
        out = tmp_path / f"ev{size[0]}"
        args = ["--checkpoint", str(ckpt), "--data", f"folder:{pair}", "--device", "cpu", "--out", str(out)]
        assert evaluate_main([*args, "--canonical-size", *map(str, size)]) == 0
        (metrics,) = out.glob("eval-*/metrics.json")
        got = json.loads(metrics.read_text())[f"folder:{pair}"]["coarse"]["abs_rel"]
        model = load_model_from(ckpt, torch.device("cpu"), canonical_size=size)
        expected = evaluate_dataset(model, cfg, f"folder:{pair}", torch.device("cpu"), progress=False)
        assert got == pytest.approx(expected["summary"]["coarse"]["abs_rel"], rel=1e-6), size


def test_device_cuda_without_a_gpu_names_the_option(tmp_path, capsys):
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    args = ["--checkpoint", "x", "--data", "folder:y", "--device", "cuda"]
    ckpt = _our_checkpoint(tmp_path / "c.pt", False)
    args[1] = str(ckpt)
    assert evaluate_main(args) == 2
    assert "no CUDA device is available; use --device cpu" in capsys.readouterr().err


def test_help_prints_no_cuda_driver_warning():
    run = subprocess.run([sys.executable, "-m", "fova_warp.predict", "--help"], capture_output=True, text=True)
    assert run.returncode == 0
    assert "CUDA driver" not in run.stdout + run.stderr
    assert "repeat --src" in run.stdout and "confidence" in run.stdout


def test_init_from_names_the_differing_model_fields(tmp_path):
    from fova_warp.schema import ConfigError
    from fova_warp.training import load_initial_weights

    ckpt = _release_file(tmp_path / "erp_scannet.ckpt")
    cfg = compose("small", overrides=SMALL)
    with pytest.raises(ConfigError, match=r"model\.num_hypotheses: run 16, file 48"):
        load_initial_weights(build_model(cfg.model), ckpt)
    ours = _our_checkpoint(tmp_path / "c.pt", False)
    model = build_model(cfg.model)
    load_initial_weights(model, ours)
    saved = torch.load(ours, weights_only=True)["model"]
    assert all(torch.equal(v, saved[k]) for k, v in model.state_dict().items())


@pytest.mark.slow
def test_train_init_from_a_release_file_runs_a_step(pair, tmp_path):
    from fova_warp.train import main as train_main

    ckpt = _release_file(tmp_path / "erp_scannet.ckpt")
    release = ["model.num_hypotheses=48", "model.d_min=0.1", "model.d_max=1000.0", "model.feature_mixing=false"]
    release += ["model.refine=true", "model.view_weighting=mean", "model.release_compat=true", "model.estimate=mean"]
    sets = [*SMALL, *release, f"data.train=folder:{pair}", "train.steps=1", "train.batch_size=1", "train.era=false"]
    sets += ["train.crop=false"]  # the release's function has no footprint windows
    sets += ["train.max_minutes=null", "optim.milestones=[]", f"runs_dir={tmp_path / 'runs'}", "train.device=cpu"]
    args = ["--init-from", str(ckpt), "--no-eval", *[a for s in sets for a in ("--set", s)]]
    assert train_main(args) == 0
    (last,) = (tmp_path / "runs").glob("*/checkpoints/last.pt")
    assert torch.load(last, weights_only=True)["step"] == 1


def test_match_resolution_follows_the_reference_camera_and_rounds_to_the_stride():
    from fova_warp.cameras import Pinhole
    from fova_warp.prediction import matched_canonical_size

    cam = Pinhole(50.0, 50.0, 31.5, 23.5, 64, 48)  # 1/50 rad per pixel at the centre
    assert matched_canonical_size(cam, "erp", 32, 64) == (160, 320)  # 2 pi * 50 = 314 -> 320, half as high
    assert matched_canonical_size(cam, "cube", 64, 64) == (64, 64)  # pi / 2 * 50 = 78.5 -> 64
    wide = Pinhole(5.0, 5.0, 31.5, 23.5, 64, 48)
    assert matched_canonical_size(wide, "erp", 32, 64) == (32, 32)  # never below one stride


def test_sources_behind_the_reference_get_a_warning(pair, tmp_path, capsys):
    ckpt = _our_checkpoint(tmp_path / "c.pt", False)
    sample = FolderDataset(pair)[0]
    ref_pose = torch.eye(4, dtype=torch.float64)
    behind = torch.eye(4, dtype=torch.float64)
    behind[2, 3] = -0.5  # half a metre behind the reference's image plane
    ref = write_view(tmp_path, "ref", sample.images[0], sample.cameras[0], ref_pose)
    src = write_view(tmp_path, "src", sample.images[1], sample.cameras[1], behind)
    argv = ["--checkpoint", str(ckpt), "--ref", *ref, "--src", *src, "--out", str(tmp_path / "o"), "--device", "cpu"]
    assert predict_main(argv) == 0
    assert "lie behind the reference camera" in capsys.readouterr().err


def test_predict_match_resolution_runs_at_the_matched_size(pair, tmp_path):
    from fova_warp.prediction import matched_canonical_size

    ckpt = _our_checkpoint(tmp_path / "c.pt", False)
    sample = FolderDataset(pair)[0]
    ref, src = write_pair(tmp_path, sample)
    out = tmp_path / "o"
    argv = ["--checkpoint", str(ckpt), "--ref", *ref, "--src", *src, "--out", str(out), "--match-resolution"]
    assert predict_main([*argv, "--device", "cpu"]) == 0
    expected = matched_canonical_size(sample.cameras[0], "erp", 32, 64)
    assert json.loads((out / "outputs.json").read_text())["canonical_size"] == list(expected)


def test_cube_model_confidence_covers_its_prediction(pair):
    cfg = compose("small-cube", overrides=["model.height=32", "model.width=32", "model.num_hypotheses=16"])
    model = build_model(cfg.model).eval()
    sample = FolderDataset(pair)[0]
    result = predict(model, [(sample.images[k], sample.cameras[k], sample.cam_to_world[k].double()) for k in range(2)])
    conf, dist = result["confidence"], result["distance"]
    assert torch.isfinite(dist).float().mean() > 0.5
    # defined where the distance is: the coarse and refined warps may differ at the view's edge only
    assert (torch.isfinite(conf) == torch.isfinite(dist)).float().mean() > 0.98
    assert bool(((conf[torch.isfinite(conf)] >= 1 / 16 - 1e-5) & (conf[torch.isfinite(conf)] <= 1 + 1e-5)).all())
