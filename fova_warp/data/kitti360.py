"""KITTI-360's side fisheyes (image_02 / image_03), with Velodyne scans as sparse ground truth.

Layout (KITTI-360's own)::

    ROOT/calibration/image_02.yaml            OpenCV YAML (%YAML:1.0), MEI model
    ROOT/calibration/calib_cam_to_pose.txt    image_00: .. image_03: 12 numbers each (3x4 camera -> IMU)
    ROOT/calibration/calib_cam_to_velo.txt    12 numbers (3x4 camera 0 -> Velodyne), for the scans
    ROOT/data_poses/<drive>/poses.txt         per line: frame index, 12 numbers (3x4 IMU -> world)
    ROOT/data_2d_raw/<drive>/image_02/data_rgb/<frame:010d>.png
    ROOT/data_3d_raw/<drive>/velodyne_points/data/<frame:010d>.bin   optional, float32 x y z r

cam_to_world = pose(frame) . cam_to_pose[image_02]. Frames are those with a pose and an image,
in poses.txt order (its first column is the frame index; the released FoVA code read the
indices from cam0_to_world.txt instead, assuming the two files' rows align). Groups: the frame
within the next 5 nearest to 1 m away, a third view the same backwards. Where a frame's scan
exists it is projected into the fisheye (nearest point per pixel; 0.5-80 m; no ego-motion
correction within the sweep) as sparse distance; otherwise the distances are all NaN.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from fova_warp.data.folder import DatasetFileError, read_image
from fova_warp.data.loading import View, check_loader_args, expect_path, resize_view, sample_from_views
from fova_warp.data.pairs import from_3x4, temporal_groups
from fova_warp.data.sample import Sample

LIDAR_RANGE = (0.5, 80.0)


def read_cam_to_pose(path: Path) -> dict[str, np.ndarray]:
    """calib_cam_to_pose.txt -> {"image_00": (4, 4), ...}."""
    out = {}
    for k, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        key, _, rest = line.partition(":")
        try:
            out[key.strip()] = from_3x4(np.array(rest.split(), np.float64))
        except ValueError as e:
            raise DatasetFileError(f"{path}: line {k + 1}: expected '<camera>: 12 numbers' ({e})") from e
    return out


def read_poses(path: Path) -> tuple[list[int], list[np.ndarray]]:
    """poses.txt -> (frame indices, (4, 4) IMU-to-world poses)."""
    frames, poses = [], []
    for k, line in enumerate(path.read_text().splitlines()):
        v = line.split()
        if not v:
            continue
        if len(v) != 13:
            raise DatasetFileError(f"{path}: line {k + 1}: expected a frame index and 12 numbers, got {len(v)} fields")
        try:
            frames.append(int(float(v[0])))
            poses.append(from_3x4(np.array(v[1:], np.float64)))
        except ValueError as e:
            raise DatasetFileError(f"{path}: line {k + 1}: {e}") from e
    return frames, poses


def project_scan(points: np.ndarray, camera, cam_from_velo: np.ndarray, d_range=LIDAR_RANGE) -> np.ndarray:
    """Velodyne points (N, >=3) -> (H, W) float32 sparse distance in `camera` (NaN where none).

    The nearest point wins where several land in one pixel.
    """
    p = np.asarray(points, np.float64)[:, :3]
    pc = p @ cam_from_velo[:3, :3].T + cam_from_velo[:3, 3]
    pix, dist, valid = camera.project(torch.from_numpy(pc))
    pix, dist, valid = pix.numpy(), dist.numpy(), valid.numpy()
    h, w = camera.height, camera.width
    ok = valid & (dist >= d_range[0]) & (dist <= d_range[1])
    col = np.round((pix[ok, 0] + 1) * w / 2 - 0.5).astype(np.int64)
    row = np.round((pix[ok, 1] + 1) * h / 2 - 0.5).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.full(h * w, np.inf)
    np.minimum.at(out, row[inside] * w + col[inside], dist[ok][inside])
    return np.where(np.isfinite(out), out, np.nan).reshape(h, w).astype(np.float32)


class Kitti360Dataset(torch.utils.data.Dataset):
    """KITTI-360 fisheye groups (2 or 3 views) as `Sample`s.

    root: the KITTI-360 root (layout in the module docstring). split: "test"/"all" (every drive
    with poses); drives: explicit drive names instead. camera: "image_02" or "image_03".
    lidar: project Velodyne scans as ground truth where present. max_angle: optional cap on
    the fisheye's field of view (radians; FoVA-Depth used pi/2). size: optional (height, width).
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "test",
        views: int = 2,
        drives: list[str] | None = None,
        camera: str = "image_02",
        lidar: bool = True,
        max_angle: float | None = None,
        size: tuple[int, int] | None = None,
        nominal: float = 1.0,
        look_ahead: int = 5,
    ) -> None:
        from fova_warp.cameras import read_kitti360_fisheye

        self.root, self.split, self.views, self.size = check_loader_args(
            root, "KITTI-360 root", split, ("test", "all", "train", "val"), views, (2, 3), size
        )
        if camera not in ("image_02", "image_03"):
            raise ValueError(f"camera: expected 'image_02' or 'image_03', got {camera!r}")
        self.cam_name = camera
        calib = self.root / "calibration"
        self.camera = read_kitti360_fisheye(
            expect_path(calib / f"{camera}.yaml", "KITTI-360 calibration"), max_angle=max_angle
        )
        c2p_path = expect_path(calib / "calib_cam_to_pose.txt", "KITTI-360 calibration")
        c2p = read_cam_to_pose(c2p_path)
        for key in ("image_00", camera):
            if key not in c2p:
                raise DatasetFileError(f"{c2p_path}: no entry for {key}")
        self.cam_to_pose = c2p[camera]
        self.lidar = lidar
        self.cam_from_velo = None
        velo = calib / "calib_cam_to_velo.txt"
        if lidar and velo.is_file():
            cam0_to_velo = from_3x4(np.array(velo.read_text().split(), np.float64))
            self.cam_from_velo = np.linalg.inv(self.cam_to_pose) @ c2p["image_00"] @ np.linalg.inv(cam0_to_velo)
        poses_dir = expect_path(self.root / "data_poses", "KITTI-360 poses")
        names = sorted(p.name for p in poses_dir.iterdir() if (p / "poses.txt").is_file()) if drives is None else drives
        if not names:
            raise FileNotFoundError(f"KITTI-360 poses: expected {poses_dir / '<drive>' / 'poses.txt'}")
        self.sequences: list[tuple[str, list[tuple[int, np.ndarray]]]] = []
        self.samples: list[tuple[int, list[int]]] = []
        for drive in names:
            ppath = expect_path(poses_dir / drive / "poses.txt", "KITTI-360 poses")
            expect_path(self.image_dir(drive), "KITTI-360 images")
            frames = [
                (f, P @ self.cam_to_pose)
                for f, P in zip(*read_poses(ppath), strict=True)
                if (self.image_dir(drive) / f"{f:010d}.png").is_file()
            ]
            k = len(self.sequences)
            self.sequences.append((drive, frames))
            pos = np.array([T[:3, 3] for _, T in frames]).reshape(-1, 3)
            self.samples.extend((k, g) for g in temporal_groups(pos, self.views, nominal, look_ahead))

    def image_dir(self, drive: str) -> Path:
        return self.root / "data_2d_raw" / drive / self.cam_name / "data_rgb"

    def scan_path(self, drive: str, frame: int) -> Path:
        return self.root / "data_3d_raw" / drive / "velodyne_points" / "data" / f"{frame:010d}.bin"

    def __len__(self) -> int:
        return len(self.samples)

    def _view(self, drive: str, frame: int, T: np.ndarray, sample: str) -> View:
        image = read_image(self.image_dir(drive) / f"{frame:010d}.png", sample)
        cam = self.camera
        if tuple(image.shape[1:]) != (cam.height, cam.width):
            raise DatasetFileError(
                f"sample {sample!r}: {self.image_dir(drive) / f'{frame:010d}.png'} is "
                f"{image.shape[2]}x{image.shape[1]}, the calibration says {cam.width}x{cam.height}"
            )
        distance = torch.full((1, cam.height, cam.width), float("nan"))
        scan = self.scan_path(drive, frame)
        if self.cam_from_velo is not None and scan.is_file():
            raw = scan.read_bytes()
            if len(raw) % 16:
                raise DatasetFileError(f"sample {sample!r}: corrupt scan {scan}: {len(raw)} bytes is not N x 4 float32")
            pts = np.frombuffer(raw, dtype="<f4").reshape(-1, 4)
            distance = torch.from_numpy(project_scan(pts, cam, self.cam_from_velo))[None]
        return View(*resize_view(image, distance, cam, self.size), T)

    def __getitem__(self, index: int) -> Sample:
        k, group = self.samples[index]
        drive, frames = self.sequences[k]
        name = f"{drive}/{self.cam_name}/{frames[group[0]][0]:010d}"
        views = [self._view(drive, *frames[i], name) for i in group]
        return sample_from_views(views, name)
