"""python -m fova_warp.predict on the files people have: an OpenCV FileStorage calibration with
world_to_cam pose matrices, and a COLMAP text model of two cameras; both give the distances of
our own YAML calibration and cam_to_world poses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from factories import untrained_checkpoint, write_pair

from fova_warp.data.folder import FolderDataset
from fova_warp.data.prerender import build_preset
from fova_warp.predict import main

SMALL = ["model.height=32", "model.width=64", "model.num_hypotheses=16"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("formats")
    data = build_preset("indoor-pinhole-train", root / "data", num=1, width=64, height=48, progress=False)
    ckpt = untrained_checkpoint(root / "c.pt", SMALL)
    sample = FolderDataset(data)[0]
    views = root / "views"
    ref, src = write_pair(views, sample)
    args = ["--ref", *ref, "--src", *src]
    out = root / "yaml-out"
    assert main(["--checkpoint", str(ckpt), *args, "--out", str(out), "--device", "cpu"]) == 0
    return sample, views, ckpt, np.load(out / "distance.npy")


def _quaternion(rot: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (w > 0 branch; the test rotations are far from a half turn)."""
    w = np.sqrt(max(1.0 + np.trace(rot), 1e-12)) / 2
    return np.array(
        [w, (rot[2, 1] - rot[1, 2]) / (4 * w), (rot[0, 2] - rot[2, 0]) / (4 * w), (rot[1, 0] - rot[0, 1]) / (4 * w)]
    )


def test_opencv_filestorage_calibration_and_world_to_cam_poses(setup, tmp_path):
    sample, views, ckpt, expected = setup
    args = []
    for k, name in enumerate(("ref", "src")):
        cam = sample.cameras[k]
        fs = cv2.FileStorage(str(tmp_path / f"{name}_calib.yml"), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", cam.width)
        fs.write("image_height", cam.height)
        fs.write("camera_matrix", np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1]], dtype=np.float64))
        fs.write("distortion_coefficients", np.zeros((1, 5)))
        fs.release()
        np.savetxt(tmp_path / f"{name}_w2c.txt", np.linalg.inv(sample.cam_to_world[k].numpy()))
        args += ["--ref" if k == 0 else "--src", str(views / f"{name}.png"), str(tmp_path / f"{name}_calib.yml")]
        args += [str(tmp_path / f"{name}_w2c.txt")]
    out = tmp_path / "out"
    common = ["--checkpoint", str(ckpt), *args, "--device", "cpu"]
    assert main([*common, "--out", str(out), "--pose-convention", "world_to_cam"]) == 0
    np.testing.assert_allclose(np.load(out / "distance.npy"), expected, rtol=1e-4, atol=1e-5)


def test_colmap_model_with_two_cameras(setup, tmp_path, capsys):
    sample, views, ckpt, expected = setup
    model = tmp_path / "colmap"
    model.mkdir()
    cams, imgs = ["# CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]"], ["# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"]
    for k, name in enumerate(("ref", "src")):
        cam = sample.cameras[k]
        cams.append(f"{k + 1} PINHOLE {cam.width} {cam.height} {cam.fx!r} {cam.fy!r} {cam.cx + 0.5!r} {cam.cy + 0.5!r}")
        w2c = np.linalg.inv(sample.cam_to_world[k].numpy())
        q, t = _quaternion(w2c[:3, :3]), w2c[:3, 3]
        imgs += [f"{k + 1} " + " ".join(repr(float(v)) for v in (*q, *t)) + f" {k + 1} {name}.png", ""]
    (model / "cameras.txt").write_text("\n".join(cams) + "\n")
    (model / "images.txt").write_text("\n".join(imgs) + "\n")
    args = []
    for k, name in enumerate(("ref", "src")):
        args += ["--ref" if k == 0 else "--src", str(views / f"{name}.png"), str(model / "cameras.txt")]
        args += [str(model / "images.txt")]
    out = tmp_path / "out"
    assert main(["--checkpoint", str(ckpt), *args, "--out", str(out), "--device", "cpu"]) == 0
    np.testing.assert_allclose(np.load(out / "distance.npy"), expected, rtol=1e-4, atol=1e-5)
    # --camera-id picks one camera for every view; an id the file lacks is named
    assert main(["--checkpoint", str(ckpt), *args, "--out", str(tmp_path / "o2"), "--camera-id", "7"]) == 2
    assert "no COLMAP camera with id 7" in capsys.readouterr().err
