"""Folders and sequences for `python -m fova_warp.predict --folder / --colmap`: the frames of a
fova-folder dataset or a COLMAP text model, and for each frame as reference its nearest frames
(by baseline, among those whose view overlaps) as sources.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from fova_warp.cameras import Equirect, load_camera
from fova_warp.cameras.formats import read_colmap_model
from fova_warp.data.folder import IMAGE_EXTENSIONS, read_frames, read_meta
from fova_warp.prediction import predict, read_image, world_points, write_outputs, write_ply


@dataclass(frozen=True)
class Frame:
    """One frame of a sequence: its name, image file, camera and (4, 4) float64 cam_to_world."""

    name: str
    image: Path
    camera: object
    cam_to_world: np.ndarray


def folder_frames(root: str | Path) -> list[Frame]:
    """Every frame of frames.txt of a fova-folder dataset (fova_warp.data.folder's layout); groups.txt is not needed."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"--folder {root} is not a folder")
    read_meta(root)
    cameras: dict[str, object] = {}
    out = []
    for name, (cam, pose) in read_frames(root / "frames.txt").items():
        if cam not in cameras:
            cameras[cam] = load_camera(root / "cameras" / f"{cam}.yaml")
        found = [root / "images" / f"{name}{ext}" for ext in IMAGE_EXTENSIONS]
        image = next((p for p in found if p.is_file()), found[0])  # a missing one is named when read
        out.append(Frame(name, image, cameras[cam], pose))
    return out


def colmap_frames(root: str | Path) -> list[Frame]:
    """Every image of a COLMAP text model: `root` holds cameras.txt, images.txt and images/ (or
    the images beside the text files)."""
    root = Path(root)
    model = read_colmap_model(root)
    images = root / "images" if (root / "images").is_dir() else root
    frames = []
    for name, entry in model.images.items():
        path = images / name
        if not path.is_file():
            raise FileNotFoundError(f"--colmap {root}: images.txt names {name!r} but there is no {path}")
        frames.append(Frame(Path(name).stem, path, model.cameras[entry.camera_id], entry.cam_to_world))
    return frames


def nearest_sources(frames: list[Frame], k: int) -> list[list[int]]:
    """For each frame, the indices of its `k` nearest other frames by baseline (camera centre
    distance) whose view overlaps: the optical axes less than 90 degrees apart (any frame for a
    360-degree camera), same image size, a centre apart from the reference's. Fewer where fewer
    qualify; a frame with none gets an empty list."""
    if k < 1:
        raise ValueError(f"--sources must be >= 1, got {k}")
    centres = np.stack([f.cam_to_world[:3, 3] for f in frames])
    axes = np.stack([f.cam_to_world[:3, 2] for f in frames])
    out = []
    for i, ref in enumerate(frames):
        dist = np.linalg.norm(centres - centres[i], axis=1)
        candidates = []
        for j in np.argsort(dist, kind="stable"):
            other = frames[j]
            if j == i or dist[j] <= 1e-9 * max(1.0, float(dist.max())):
                continue
            if (other.camera.width, other.camera.height) != (ref.camera.width, ref.camera.height):
                continue
            wide = isinstance(ref.camera, Equirect) or isinstance(other.camera, Equirect)
            if not wide and float(axes[i] @ axes[j]) <= 0:
                continue
            candidates.append(int(j))
            if len(candidates) == k:
                break
        out.append(candidates)
    return out


def predict_sequence(
    model: torch.nn.Module,
    frames: list[Frame],
    out: Path,
    *,
    sources: int = 2,
    depth: str = "distance",
    png_scale: float = 1.0,
    merged_ply: bool = False,
    progress: bool = True,
    extra: dict | None = None,
) -> list[str]:
    """Each frame as reference with its `nearest_sources`, one model: `prediction.write_outputs`
    into `out/<frame>/`, and with `merged_ply` every frame's points in `out/merged.ply`. Returns
    the frames predicted (a frame without a qualifying source is skipped with a note)."""
    neighbours = nearest_sources(frames, sources)
    images: dict[int, torch.Tensor] = {}

    def view(j: int) -> tuple[torch.Tensor, object, torch.Tensor]:
        if j not in images:
            images[j] = read_image(frames[j].image)
        return images[j], frames[j].camera, torch.from_numpy(frames[j].cam_to_world)

    done, points, colors = [], [], []
    for i in tqdm(range(len(frames)), desc="predict", unit="frame", disable=not progress):
        if not neighbours[i]:
            print(f"note: frame {frames[i].name} has no source frame with an overlapping view; skipped")
            continue
        views = [view(i), *(view(j) for j in neighbours[i])]
        result = predict(model, views)
        names = [frames[j].name for j in neighbours[i]]
        write_outputs(
            out / frames[i].name, result, *views[0], depth=depth, png_scale=png_scale,
            extra={**(extra or {}), "sources": names},
        )  # fmt: skip
        if merged_ply:
            p, c = world_points(result, *views[0])
            points.append(p)
            colors.append(c)
        done.append(frames[i].name)
        for j in list(images):  # keep only the images the next frames may reuse
            if j < i - 2 * sources:
                del images[j]
    if merged_ply:
        pts = np.concatenate(points) if points else np.empty((0, 3), np.float32)
        cols = np.concatenate(colors) if colors else np.empty((0, 3), np.uint8)
        write_ply(out / "merged.ply", pts, cols)
    return done
