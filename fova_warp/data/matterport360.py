"""Matterport360 (Rey-Area, Yuan, Richardt 2022): ERP RGB-D, test-only in the paper.

Layout::

    ROOT/<scene>/<name>_rgb.png     equirectangular RGB
    ROOT/<scene>/<name>_depth.dpt   float32 tag 202021.25, int32 width, int32 height, then
                                    height x width float32 (little-endian): distance in metres
    ROOT/<scene>/<name>_pose.txt    tx ty tz qx qy qz qw: camera centre and camera-to-world
                                    rotation of a Blender camera (x right, y up, z backward)

Poses become OpenCV cameras by right-multiplying diag(1, -1, -1, 1). Groups are every pair
i < j of a scene (in name order) whose centres are less than 2 m apart (triplets: pairwise).
The authors' protocol masks the top and bottom 142 rows of image (black) and distance (NaN):
the band is counted on the files as stored, before any resize, which then scales it with
the image. Distances below 1e-6 are unknown (NaN).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import torch

from fova_warp.data.folder import DatasetFileError, read_image
from fova_warp.data.loading import View, check_loader_args, check_pose, expect_path, resize_view, sample_from_views
from fova_warp.data.pairs import pairs_within, quaternion_to_matrix, rigid
from fova_warp.data.sample import Sample

DPT_TAG = 202021.25
POLE_BAND_ROWS = 142
BLENDER_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
TEST_SCENES = (
    "2t7WUuJeko7", "5ZKStnWn8Zo", "ARNzJeq3xxb", "fzynW3qQPVF", "jtcxE69GiFV", "pa4otMbVnkk",
    "q9vSo1VnCiC", "rqfALeAoiTq", "UwV83HsGsw3", "wc2JMjhGNzB", "WYY7iVyf5p8", "YFuZgdQ5vWj",
    "yqstnuAEVhm", "YVUC4YcDtcY", "gxdoqLR6rwA", "gYvKGZ5eRqb", "RPmz2sHmrrY", "Vt2qJdWjCF2",
)  # fmt: skip


def read_dpt(path: str | Path, sample: str = "") -> np.ndarray:
    """A `.dpt` depth file -> (H, W) float32; DatasetFileError naming the file if it is not one."""
    path = Path(path)
    where = f"sample {sample!r}: " if sample else ""
    if not path.is_file():
        raise DatasetFileError(f"{where}missing file {path}")
    raw = path.read_bytes()
    if len(raw) < 12:
        raise DatasetFileError(f"{where}corrupt .dpt file {path}: {len(raw)} bytes, shorter than its header")
    tag, width, height = struct.unpack("<fii", raw[:12])
    if tag != np.float32(DPT_TAG):
        raise DatasetFileError(f"{where}{path} is not a .dpt file (tag {tag!r}, expected {DPT_TAG})")
    if not (0 < width < 100000 and 0 < height < 100000) or len(raw) != 12 + 4 * width * height:
        raise DatasetFileError(
            f"{where}corrupt .dpt file {path}: header says {width}x{height}, payload is {len(raw) - 12} bytes"
        )
    return np.frombuffer(raw, dtype="<f4", offset=12).reshape(height, width).astype(np.float32)


def write_dpt(path: str | Path, depth: np.ndarray) -> None:
    """(H, W) float array -> `.dpt` file (the format read_dpt reads)."""
    d = np.asarray(depth, dtype="<f4")
    Path(path).write_bytes(struct.pack("<fii", DPT_TAG, d.shape[1], d.shape[0]) + d.tobytes())


def read_pose(path: Path, sample: str = "") -> np.ndarray:
    """`_pose.txt` (tx ty tz qx qy qz qw) -> OpenCV cam_to_world (4, 4) float64."""
    if not path.is_file():
        raise DatasetFileError(f"sample {sample!r}: missing file {path}")
    try:
        v = np.array(path.read_text().split(), dtype=np.float64)
    except ValueError as e:
        raise DatasetFileError(f"sample {sample!r}: corrupt pose file {path}: {e}") from e
    if v.size != 7 or not np.all(np.isfinite(v)) or np.linalg.norm(v[3:]) < 1e-9:
        raise DatasetFileError(f"sample {sample!r}: {path}: expected 'tx ty tz qx qy qz qw', got {v.tolist()}")
    return check_pose(rigid(quaternion_to_matrix(v[3:]), v[:3]) @ BLENDER_TO_OPENCV, path, sample)


class Matterport360Dataset(torch.utils.data.Dataset):
    """Matterport360 pairs (or triplets) within `max_distance` metres as `Sample`s.

    root: the dataset root (layout in the module docstring). split: "test" (the 18 test
    scenes present under root), "train" (the other scene folders) or "all"; scenes: an explicit
    list instead. pole_band_rows: rows masked at the top and bottom, on the stored files.
    size: optional (height, width) to resize to after masking (the paper's network: 384x1024).
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "test",
        views: int = 2,
        scenes: list[str] | None = None,
        max_distance: float = 2.0,
        pole_band_rows: int = POLE_BAND_ROWS,
        size: tuple[int, int] | None = None,
    ) -> None:
        self.root, self.split, self.views, self.size = check_loader_args(
            root, "Matterport360 root", split, ("test", "train", "val", "all"), views, (2, 3), size
        )
        if not isinstance(pole_band_rows, int) or pole_band_rows < 0:
            raise ValueError(f"pole_band_rows: expected an int >= 0, got {pole_band_rows!r}")
        self.pole_band_rows = pole_band_rows
        folders = sorted(p.name for p in self.root.iterdir() if p.is_dir() and any(p.glob("*_pose.txt")))
        if scenes is not None:
            names = list(scenes)
        elif split == "test":
            names = [s for s in TEST_SCENES if s in folders]
        elif split == "all":
            names = folders
        else:
            names = [s for s in folders if s not in TEST_SCENES]
        if not names:
            want = scenes[0] if scenes else (TEST_SCENES[0] if split == "test" else "<scene>")
            raise FileNotFoundError(f"Matterport360 root: expected scene folders like {self.root / want}")
        self.groups: list[tuple[str, list[str]]] = []
        for scene in names:
            d = expect_path(self.root / scene, "Matterport360 scene")
            frames = sorted(p.name[: -len("_pose.txt")] for p in d.glob("*_pose.txt"))
            if not frames:
                raise FileNotFoundError(f"Matterport360 scene: expected files like {d / '<name>_pose.txt'}")
            centres = np.stack([read_pose(d / f"{f}_pose.txt", f"{scene}/{f}")[:3, 3] for f in frames])
            self.groups.extend((scene, [frames[i] for i in g]) for g in pairs_within(centres, max_distance, views))

    def __len__(self) -> int:
        return len(self.groups)

    def _view(self, scene: str, frame: str, sample: str) -> View:
        from fova_warp.cameras import Equirect

        d = self.root / scene
        image = read_image(d / f"{frame}_rgb.png", sample)
        dist = read_dpt(d / f"{frame}_depth.dpt", sample)
        h, w = image.shape[1:]
        if dist.shape != (h, w):
            raise DatasetFileError(
                f"sample {sample!r}: {d / f'{frame}_depth.dpt'} is {dist.shape[1]}x{dist.shape[0]}, its image {w}x{h}"
            )
        if 2 * self.pole_band_rows >= h:
            raise DatasetFileError(
                f"sample {sample!r}: {d / f'{frame}_rgb.png'} has {h} rows, "
                f"too few for {self.pole_band_rows}-row pole bands"
            )
        distance = torch.from_numpy(np.where(dist >= 1e-6, dist, np.nan).astype(np.float32))[None]
        b = self.pole_band_rows
        if b:
            image[:, :b] = 0.0
            image[:, h - b :] = 0.0
            distance[:, :b] = float("nan")
            distance[:, h - b :] = float("nan")
        T = read_pose(d / f"{frame}_pose.txt", sample)
        return View(*resize_view(image, distance, Equirect(w, h), self.size), T)

    def __getitem__(self, index: int) -> Sample:
        scene, frames = self.groups[index]
        name = f"{scene}/{frames[0]}-" + "-".join(frames[1:])
        views = [self._view(scene, f, name) for f in frames]
        return sample_from_views(views, name)
