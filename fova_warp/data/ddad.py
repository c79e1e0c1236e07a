"""DDAD in the resized export the paper used (FoVA-Depth's `resize_ddad.py` output).

Layout::

    ROOT/<scene:06d>/scene_<hash>.json          DGP scene: data[] with id.name, id.timestamp and,
                                                for cameras, datum.image.filename / .pose
    ROOT/<scene>/calibration/<hash>.json        names[], intrinsics[] ({fx, fy, cx, cy} at 1936x1216)
    ROOT/<scene>/rgb/<CAMERA_xx>/<stamp>.jpg    resized to 968x608
    ROOT/<scene>/depth/<CAMERA_xx>/<stamp>.npz  arrays "values": (N,) z-depth in metres and
                                                "xy": (N, 2) uint16 (column, row) at 1936x1216
                                                (or <stamp>.npy: a structured array with fields
                                                "values" and "xy" (2,), or the same .npz archive)

The export script writes each depth file as a pickled dict in a .npy; pickle is never loaded
here (unpickling a data file runs code it names), so such a file is refused by name. Convert
an export you trust once, e.g. for each file p:
`d = np.load(p, allow_pickle=True)[()]; np.savez(p.with_suffix(".npz"), values=d["values"], xy=d["xy"])`.

Each of the six cameras is its own monocular sequence; the source is the frame within the next
5 closest to 1 m away, a third view the same backwards (the paper's protocol). Sparse LiDAR
points are rescaled to the image, rounded, and the nearest point wins where several land in
one pixel; z-depth is converted to distance; pixels without a point are NaN. Scene numbers:
train 0-149, val/test 150-199 (only the scenes present are used).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from fova_warp.data.folder import DatasetFileError, load_npy, read_image
from fova_warp.data.loading import View, check_loader_args, resize_view, sample_from_views
from fova_warp.data.pairs import quaternion_to_matrix, rigid, temporal_groups
from fova_warp.data.sample import Sample, depth_to_distance

CAMERAS = ("CAMERA_01", "CAMERA_05", "CAMERA_06", "CAMERA_07", "CAMERA_08", "CAMERA_09")
FULL_SIZE = (1216, 1936)  # (height, width) the intrinsics and LiDAR coordinates refer to
SPLITS = {"train": range(0, 150), "val": range(150, 200), "test": range(150, 200)}


_CONVERT_TO = "an .npz with arrays 'values' (N,) and 'xy' (N, 2) (see fova_warp.data.ddad)"


def _depth_file(folder: Path, stem: str) -> Path:
    """<stem>.npz if there is one, else <stem>.npy."""
    npz = folder / f"{stem}.npz"
    return npz if npz.is_file() else folder / f"{stem}.npy"


def dgp_pose(p: dict) -> np.ndarray:
    """DGP pose {translation: {x, y, z}, rotation: {qw, qx, qy, qz}} -> (4, 4) float64."""
    r, t = p["rotation"], p["translation"]
    R = quaternion_to_matrix([r["qx"], r["qy"], r["qz"], r["qw"]])
    return rigid(R, [t["x"], t["y"], t["z"]])


def _time_key(t: str) -> tuple:
    """DGP timestamps are RFC 3339 strings (sorted as text) or integers (sorted as numbers)."""
    return (0, int(t), "") if t.isdigit() else (1, 0, t)


def _load_json(path: Path, what: str) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise DatasetFileError(f"{what}: cannot read {path}: {e}") from e


class DDADDataset(torch.utils.data.Dataset):
    """DDAD temporal groups as `Sample`s (2 or 3 views, one camera's sequence each).

    root: the resized export (layout in the module docstring). split: "train" (scenes 0-149) or
    "val"/"test" (150-199). scenes: explicit scene numbers instead. cameras: which of the six.
    size: optional (height, width) to resize to.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        views: int = 2,
        scenes: list[int] | None = None,
        cameras: tuple[str, ...] = CAMERAS,
        size: tuple[int, int] | None = None,
        nominal: float = 1.0,
        look_ahead: int = 5,
    ) -> None:
        self.root, self.split, self.views, self.size = check_loader_args(
            root, "DDAD root", split, tuple(SPLITS), views, (2, 3), size
        )
        wanted = list(SPLITS[split]) if scenes is None else list(scenes)
        present = [s for s in wanted if (self.root / f"{s:06d}").is_dir()]
        if not present:
            raise FileNotFoundError(f"DDAD root: expected scene folders like {self.root / f'{wanted[0]:06d}'}")
        self.sequences: list[dict] = []  # {scene, camera, K, frames: [(stem, T)]}
        self.samples: list[tuple[int, list[int]]] = []
        for s in present:
            for seq in self._scene_sequences(self.root / f"{s:06d}", cameras):
                k = len(self.sequences)
                self.sequences.append(seq)
                pos = np.array([T[:3, 3] for _, T in seq["frames"]]).reshape(-1, 3)
                self.samples.extend((k, g) for g in temporal_groups(pos, self.views, nominal, look_ahead))

    @staticmethod
    def _scene_sequences(scene_dir: Path, cameras: tuple[str, ...]) -> list[dict]:
        scene_json = sorted(scene_dir.glob("scene_*.json"))
        if not scene_json:
            raise FileNotFoundError(f"DDAD scene: expected {scene_dir / 'scene_<hash>.json'}")
        calib = sorted((scene_dir / "calibration").glob("*.json"))
        if not calib:
            raise FileNotFoundError(f"DDAD scene: expected {scene_dir / 'calibration' / '<hash>.json'}")
        data = _load_json(scene_json[0], f"scene {scene_dir.name}")
        cal = _load_json(calib[0], f"scene {scene_dir.name}")
        try:
            intrinsics = {n: k for n, k in zip(cal["names"], cal["intrinsics"], strict=True)}
            frames: dict[str, list[tuple[str, str, np.ndarray]]] = {c: [] for c in cameras}
            for d in data["data"]:
                name = d["id"]["name"]
                if name not in frames or "image" not in d["datum"]:
                    continue
                img = d["datum"]["image"]
                stem = Path(img["filename"]).stem
                frames[name].append((str(d["id"]["timestamp"]), stem, dgp_pose(img["pose"])))
        except (KeyError, TypeError, ValueError) as e:
            raise DatasetFileError(
                f"scene {scene_dir.name}: unexpected DGP json layout ({e!r}) in {scene_json[0]}"
            ) from e
        out = []
        for cam in cameras:
            if not frames[cam]:
                continue
            if cam not in intrinsics:
                raise DatasetFileError(f"scene {scene_dir.name}: {calib[0]} has no intrinsics for {cam}")
            seq = sorted(frames[cam], key=lambda f: _time_key(f[0]))
            # the export skips frames it could not write: keep those whose image and depth exist
            keep = [
                (stem, T)
                for _, stem, T in seq
                if (scene_dir / "rgb" / cam / f"{stem}.jpg").is_file()
                and _depth_file(scene_dir / "depth" / cam, stem).is_file()
            ]
            k = intrinsics[cam]
            K = (float(k["fx"]), float(k["fy"]), float(k["cx"]), float(k["cy"]))
            out.append({"scene": scene_dir.name, "camera": cam, "K": K, "frames": keep, "dir": scene_dir})
        return out

    def __len__(self) -> int:
        return len(self.samples)

    def _view(self, seq: dict, stem: str, T: np.ndarray, sample: str) -> View:
        from fova_warp.cameras import Pinhole

        d = seq["dir"]
        image = read_image(d / "rgb" / seq["camera"] / f"{stem}.jpg", sample)
        h, w = image.shape[1:]
        sy, sx = h / FULL_SIZE[0], w / FULL_SIZE[1]
        fx, fy, cx, cy = seq["K"]
        cam = Pinhole(fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5, w, h)
        dpath = _depth_file(d / "depth" / seq["camera"], stem)
        sparse = load_npy(dpath, sample, convert_to=_CONVERT_TO, fields=True)
        try:
            xy = np.asarray(sparse["xy"], np.float64).reshape(-1, 2)
            values = np.asarray(sparse["values"], np.float64).reshape(-1)
        except (KeyError, TypeError, IndexError, ValueError) as e:
            raise DatasetFileError(
                f"sample {sample!r}: {dpath}: expected arrays 'xy' and 'values' ({e!r}); {_CONVERT_TO}"
            ) from e
        if xy.shape[0] != values.shape[0]:
            raise DatasetFileError(f"sample {sample!r}: {dpath}: {xy.shape[0]} points but {values.shape[0]} values")
        col = np.clip(np.round((xy[:, 0] + 0.5) * sx - 0.5), 0, w - 1).astype(np.int64)
        row = np.clip(np.round((xy[:, 1] + 0.5) * sy - 0.5), 0, h - 1).astype(np.int64)
        depth = np.full(h * w, np.inf)
        ok = np.isfinite(values) & (values > 0)
        np.minimum.at(depth, row[ok] * w + col[ok], values[ok])  # the nearest point per pixel
        depth = torch.from_numpy(np.where(np.isfinite(depth), depth, np.nan).reshape(h, w).astype(np.float32))
        distance = depth_to_distance(depth, cam)[None]
        return View(*resize_view(image, distance, cam, self.size), T)

    def __getitem__(self, index: int) -> Sample:
        k, group = self.samples[index]
        seq = self.sequences[k]
        stems = [seq["frames"][i][0] for i in group]
        name = f"{seq['scene']}/{seq['camera']}/{stems[0]}"
        views = [self._view(seq, *seq["frames"][i], name) for i in group]
        return sample_from_views(views, name)
