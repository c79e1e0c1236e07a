"""python -m fova_warp.predict on a rendered fisheye pair: every file, and distances that beat a constant."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from factories import write_pair

from fova_warp.data.folder import FolderDataset
from fova_warp.data.prerender import build_preset
from fova_warp.predict import main
from fova_warp.prediction import read_pose
from fova_warp.run_config import compose
from fova_warp.training import train


@pytest.fixture(scope="module")
def fisheye_pair(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("fisheye")
    return build_preset("fisheye-test", root / "data", num=1, width=64, height=64, progress=False)


@pytest.mark.slow
def test_predict_writes_every_file_and_beats_the_constant_after_brief_training(fisheye_pair, tmp_path):
    # Train briefly on the pair itself: the test checks the prediction path end to end (files,
    # calibrations, poses, canonical warp and back), not generalisation. On the very pair it was
    # fitted to, the expectation the loss trained is the calibrated estimate (the geometric mean,
    # always the lower, reads it short).
    cfg = compose(
        "small",
        overrides=[
            "model.height=32", "model.width=64", "model.num_hypotheses=16", f"data.train=folder:{fisheye_pair}",
            "data.test=[]", "data.color_jitter=0.0", "optim.milestones=[]", "optim.lr=1.0e-3", "train.era=false",
            "train.steps=60", "train.batch_size=1", "train.max_minutes=null", "train.checkpoint_every=1000",
            "model.estimate=mean",
            f"runs_dir={tmp_path}",
        ],
    )  # fmt: skip
    ckpt = train(cfg, tmp_path / "run", progress=False)
    sample = FolderDataset(fisheye_pair)[0]
    ref, src = write_pair(tmp_path / "views", sample)
    out = tmp_path / "out"
    assert main(["--checkpoint", str(ckpt), "--ref", *ref, "--src", *src, "--out", str(out)]) == 0
    for name in ("distance.npy", "distance_mm.png", "distance_color.png", "points.ply", "canonical_distance.npy"):
        assert (out / name).is_file(), name
    pred = np.load(out / "distance.npy")
    gt = sample.distances[0, 0].numpy()
    assert pred.shape == gt.shape
    mm = cv2.imread(str(out / "distance_mm.png"), cv2.IMREAD_UNCHANGED)
    assert mm.dtype == np.uint16
    ok = np.isfinite(gt) & np.isfinite(pred) & (gt > 0)
    assert ok.mean() > 0.5
    np.testing.assert_allclose(mm[ok] / 1000.0, np.clip(pred[ok], 0, 65.535), atol=1e-3)
    abs_rel = np.mean(np.abs(pred[ok] - gt[ok]) / gt[ok])
    grid = np.geomspace(gt[ok].min(), gt[ok].max(), 200)
    best_constant = min(np.mean(np.abs(c - gt[ok]) / gt[ok]) for c in grid)
    print(f"predict AbsRel {abs_rel:.3f} vs best constant {best_constant:.3f}")
    assert abs_rel < best_constant
    assert (out / "points.ply").read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")


def test_predict_rejects_a_corrupt_image_and_a_bad_pose(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    from fova_warp.prediction import read_image

    with pytest.raises(ValueError, match=r"cannot read image .*bad.png \(corrupt or not an image\)"):
        read_image(bad)
    pose = tmp_path / "pose.txt"
    pose.write_text("1 0 0\n0 1 0\n")
    with pytest.raises(ValueError, match="pose.txt holds 6 numbers"):
        read_pose(pose)
    pose.write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(ValueError, match="not orthonormal"):
        read_pose(pose)
