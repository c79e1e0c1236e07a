"""ScanNet in the Normal-Assisted-Stereo layout the paper trained on (pairs from its lists).

Layout (what Normal-Assisted-Stereo's `scannet.tar.gz` + `new_orders.zip` unpack to)::

    ROOT/new_orders/train/trainnew_orders_v.list    one pair per line: ./<scene>/<frame>.<ext> <frame>
    ROOT/new_orders/test/testnew_orders_v.list
    ROOT/train/<scene>/color/<frame>.jpg            (the test list's scenes live in ROOT/val/)
    ROOT/train/<scene>/depth/<frame>.npy            z-depth in millimetres, 0 = unknown
    ROOT/train/<scene>/pose/<frame>.txt             4x4 cam_to_world
    ROOT/train/<scene>/intrinsic/intrinsic_depth.txt  4x4 (top-left 3x3 = K at the depth resolution)

A list line's first token names the scene (its first path component after `./`) and the
reference frame (the file name up to its first '.'); the second token is the source frame.
Depth is converted to distance along the ray; zeros become NaN (the released code kept them,
which the reference notes call a bug). Colour images not at the depth resolution are resized
to it, since K describes the depth camera.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from fova_warp.data.folder import DatasetFileError, load_npy, read_image
from fova_warp.data.loading import (
    View,
    check_loader_args,
    check_pose,
    expect_path,
    read_matrix,
    resize_view,
    sample_from_views,
)
from fova_warp.data.sample import Sample, depth_to_distance

SPLITS = {"train": ("train", "train"), "val": ("test", "val"), "test": ("test", "val")}  # split -> (list, folder)


def parse_pair_line(line: str, path: Path, number: int) -> tuple[str, str, str]:
    """One list line -> (scene, reference frame, source frame)."""
    parts = line.split()
    if len(parts) < 2:
        raise DatasetFileError(f"{path}: line {number}: expected '<./scene/frame.ext> <frame>', got {line!r}")
    ref = parts[0][2:] if parts[0].startswith("./") else parts[0]
    pieces = [p for p in ref.split("/") if p]
    if len(pieces) < 2:
        raise DatasetFileError(f"{path}: line {number}: cannot find scene and frame in {parts[0]!r}")
    return pieces[0], pieces[-1].split(".")[0], parts[1].split(".")[0]


class ScanNetDataset(torch.utils.data.Dataset):
    """ScanNet pairs: `Sample`s of 2 views (the lists hold one source per reference).

    root: the dataset root (layout in the module docstring). split: "train", or "val"/"test"
    (the test list, scenes under val/ as the released code does). size: optional (height, width)
    to resize to (the paper: (240, 320)).
    """

    def __init__(self, root: str | Path, split: str = "train", views: int = 2, size: tuple[int, int] | None = None):
        self.root, self.split, self.views, self.size = check_loader_args(
            root, "ScanNet root", split, tuple(SPLITS), views, (2,), size
        )
        list_name, self.folder = SPLITS[split]
        lst = expect_path(self.root / "new_orders" / list_name / f"{list_name}new_orders_v.list", "ScanNet pair list")
        expect_path(self.root / self.folder, "ScanNet scene folder")
        self.pairs = [
            parse_pair_line(line, lst, k + 1)
            for k, line in enumerate(lst.read_text().splitlines())
            if line.strip() and not line.startswith("#")
        ]
        self.pairs.sort()
        self._intrinsics: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.pairs)

    def scene_dir(self, scene: str) -> Path:
        return self.root / self.folder / scene

    def _camera(self, scene: str, h: int, w: int, sample: str):
        from fova_warp.cameras import Pinhole

        if scene not in self._intrinsics:
            path = self.scene_dir(scene) / "intrinsic" / "intrinsic_depth.txt"
            self._intrinsics[scene] = read_matrix(path, (4, 4), sample)[:3, :3]
        K = self._intrinsics[scene]
        return Pinhole(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h)

    def _view(self, scene: str, frame: str, sample: str) -> View:
        d = self.scene_dir(scene)
        depth_mm = load_npy(d / "depth" / f"{frame}.npy", sample)
        if depth_mm.ndim != 2:
            raise DatasetFileError(
                f"sample {sample!r}: {d / 'depth' / f'{frame}.npy'}: expected (H, W), got {depth_mm.shape}"
            )
        h, w = depth_mm.shape
        image = read_image(d / "color" / f"{frame}.jpg", sample)
        if tuple(image.shape[1:]) != (h, w):
            img = cv2.resize(image.permute(1, 2, 0).numpy(), (w, h), interpolation=cv2.INTER_AREA)
            image = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).contiguous()
        cam = self._camera(scene, h, w, sample)
        depth = torch.from_numpy(depth_mm.astype(np.float32) / np.float32(1000.0))
        distance = depth_to_distance(depth, cam)[None]
        pose_path = d / "pose" / f"{frame}.txt"
        T = check_pose(read_matrix(pose_path, (4, 4), sample), pose_path, sample)
        return View(*resize_view(image, distance, cam, self.size), T)

    def __getitem__(self, index: int) -> Sample:
        scene, ref, src = self.pairs[index]
        name = f"{scene}/{ref}"
        views = [self._view(scene, f, name) for f in (ref, src)]
        return sample_from_views(views, name)
