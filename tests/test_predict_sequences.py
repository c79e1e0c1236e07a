"""python -m fova_warp.predict --folder / --colmap: every frame as reference with its nearest
overlapping frames as sources, one model load, per-frame outputs and a merged PLY."""

from __future__ import annotations

import numpy as np
import pytest
from factories import untrained_checkpoint
from test_predict_formats import SMALL, _quaternion

from fova_warp.data.prerender import build_preset
from fova_warp.predict import main
from fova_warp.sequences import Frame, folder_frames, nearest_sources


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    root = tmp_path_factory.mktemp("seq")
    data = build_preset("indoor-pinhole-train", root / "data", num=2, width=64, height=48, progress=False)
    return data, untrained_checkpoint(root / "c.pt", SMALL)


def test_nearest_sources_by_baseline_among_overlapping_views():
    class Cam:
        width, height = 8, 6

    def frame(x: float, facing: float) -> Frame:
        pose = np.eye(4)
        pose[0, 3] = x
        pose[2, 2] = pose[0, 0] = facing  # facing -1: a half turn about y, looking the other way
        return Frame(f"f{x}", None, Cam(), pose)

    frames = [frame(0.0, 1), frame(0.5, 1), frame(0.2, -1), frame(2.0, 1), frame(0.0, 1)]
    near = nearest_sources(frames, 2)
    assert near[0] == [1, 3]  # frame 2 looks away, frame 4 shares the centre
    assert near[2] == []
    with pytest.raises(ValueError, match="--sources must be >= 1"):
        nearest_sources(frames, 0)


def test_predict_folder_writes_every_frame_and_a_merged_ply(capture, tmp_path):
    data, ckpt = capture
    out = tmp_path / "out"
    args = ["--checkpoint", str(ckpt), "--folder", str(data), "--sources", "1", "--merged-ply", "--device", "cpu"]
    assert main([*args, "--out", str(out)]) == 0
    frames = folder_frames(data)
    for f in frames:
        assert (out / f.name / "distance.npy").is_file(), f.name
    header = (out / "merged.ply").read_bytes()[:200].decode(errors="replace")
    count = int(header.split("element vertex ")[1].split()[0])
    assert count == sum(int(np.isfinite(np.load(out / f.name / "distance.npy")).sum()) for f in frames)


def test_predict_colmap_model_of_the_same_frames(capture, tmp_path):
    data, ckpt = capture
    frames = folder_frames(data)
    model = tmp_path / "colmap"
    (model / "images").mkdir(parents=True)
    cams, imgs = [], []
    for k, f in enumerate(frames):
        c = f.camera
        cams.append(f"{k + 1} PINHOLE {c.width} {c.height} {c.fx!r} {c.fy!r} {c.cx + 0.5!r} {c.cy + 0.5!r}")
        w2c = np.linalg.inv(f.cam_to_world)
        values = " ".join(repr(float(v)) for v in (*_quaternion(w2c[:3, :3]), *w2c[:3, 3]))
        imgs += [f"{k + 1} {values} {k + 1} {f.image.name}", ""]
        (model / "images" / f.image.name).write_bytes(f.image.read_bytes())
    (model / "cameras.txt").write_text("\n".join(cams) + "\n")
    (model / "images.txt").write_text("\n".join(imgs) + "\n")
    out = tmp_path / "out"
    assert main(["--checkpoint", str(ckpt), "--colmap", str(model), "--sources", "1", "--out", str(out)]) == 0
    folder_out = tmp_path / "folder-out"
    assert main(["--checkpoint", str(ckpt), "--folder", str(data), "--sources", "1", "--out", str(folder_out)]) == 0
    for f in frames:
        np.testing.assert_allclose(
            np.load(out / f.name / "distance.npy"), np.load(folder_out / f.name / "distance.npy"), rtol=1e-4, atol=1e-5
        )
