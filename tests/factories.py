"""Input factories the tests and the benchmarks share (bench/ imports these, never the other way
round): random rotations and poses, feature maps, the cube-face table of docs/conventions.md, and
the files a prediction reads (a view's image, calibration and pose; an untrained checkpoint).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from fova_warp.cameras import save_camera
from fova_warp.checkpoint import save_checkpoint
from fova_warp.models import build_model
from fova_warp.run_config import compose, to_dict

# rows: image x, image y, optical axis of faces +X, -X, +Y, -Y, +Z, -Z (docs/conventions.md's table)
FACE_AXES_LIST = [
    [[0, 0, -1], [0, 1, 0], [1, 0, 0]],
    [[0, 0, 1], [0, 1, 0], [-1, 0, 0]],
    [[1, 0, 0], [0, 0, -1], [0, 1, 0]],
    [[1, 0, 0], [0, 0, 1], [0, -1, 0]],
    [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
    [[-1, 0, 0], [0, 1, 0], [0, 0, -1]],
]


def face_axes(dtype=torch.float64, device="cpu") -> torch.Tensor:
    """(6, 3, 3) the cube-face table as a tensor: face, (image x, image y, optical axis), xyz."""
    return torch.tensor(FACE_AXES_LIST, dtype=dtype, device=device)


def face_axes_np() -> np.ndarray:
    """(6, 3, 3) float64 the cube-face table as a numpy array."""
    return np.array(FACE_AXES_LIST, dtype=np.float64)


def random_rotations(n: int, gen: torch.Generator) -> torch.Tensor:
    """(n, 3, 3) float64 uniform random rotations (QR of a Gaussian, signs fixed, det +1) from `gen`."""
    q, r = torch.linalg.qr(torch.randn(n, 3, 3, dtype=torch.float64, generator=gen))
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1))[:, None, :]
    return q * torch.det(q)[:, None, None]


def random_rotations_np(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3, 3) float64 uniform random rotations from a numpy generator (a reflection's first
    column flipped)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def random_pose(
    b: int, v: int, gen: torch.Generator, rotate: bool = True, shift: float = 0.3, device="cpu"
) -> torch.Tensor:
    """(B, V, 4, 4) float64 src_from_ref: a random rotation (unless not `rotate`) and a
    translation of length `shift` in a random direction."""
    pose = torch.eye(4, dtype=torch.float64).repeat(b, v, 1, 1)
    if rotate:
        pose[:, :, :3, :3] = random_rotations(b * v, gen).reshape(b, v, 3, 3)
    t = torch.randn(b, v, 3, dtype=torch.float64, generator=gen)
    pose[:, :, :3, 3] = shift * t / t.norm(dim=-1, keepdim=True)
    return pose.to(device)


def turned_pose(
    b: int,
    angles: Sequence[float],
    axis: Sequence[float] = (0.3, 1.0, 0.2),
    direction: Sequence[float] = (1.0, 0.2, 0.1),
    shift: float = 0.3,
    device="cpu",
) -> torch.Tensor:
    """(B, V, 4, 4) float64 src_from_ref, V = len(angles): view j turned angles[j] rad about `axis`
    (Rodrigues) and moved `shift` along `direction` (both normalised), the same for every sample.
    With angles (1.1,), the pose of the sweep's user-layout benchmark."""
    k = torch.tensor(axis, dtype=torch.float64)
    k = k / k.norm()
    cross = torch.zeros(3, 3, dtype=torch.float64)
    cross[0, 1], cross[0, 2], cross[1, 2] = -k[2], k[1], -k[0]
    cross = cross - cross.T
    move = torch.tensor(direction, dtype=torch.float64)
    pose = torch.eye(4, dtype=torch.float64).repeat(b, len(angles), 1, 1)
    for j, a in enumerate(angles):
        pose[:, j, :3, :3] = torch.eye(3, dtype=torch.float64) + math.sin(a) * cross + (1 - math.cos(a)) * cross @ cross
    pose[:, :, :3, 3] = shift * move / move.norm()
    return pose.to(device)


def features(
    cube: bool, b: int, v: int, c: int, h: int, w: int, dtype, gen, channels_last: bool = False, device="cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random reference and source features, ERP (B, C, H, W) / (B, V, C, H, W) or cube
    (B, 6, C, W, W) / (B, V, 6, C, W, W); `channels_last`: the same values in channels-last
    memory (what a channels_last network produces)."""
    shape_r = (b, 6, c, w, w) if cube else (b, c, h, w)
    ref = torch.randn(shape_r, generator=gen).to(device, dtype)
    src = torch.randn((b, v, *shape_r[1:]), generator=gen).to(device, dtype)
    if channels_last:
        if cube:
            ref = ref.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
            src = src.permute(0, 1, 2, 4, 5, 3).contiguous().permute(0, 1, 2, 5, 3, 4)
        else:
            ref = ref.contiguous(memory_format=torch.channels_last)
            src = src.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
    return ref, src


def masked_case(cube: bool, v: int, gen: torch.Generator, hw: tuple[int, int], device="cpu") -> tuple:
    """(pose, ref64, src64, mask) of one masked sweep check (B=2, C=128): a random pose, float64
    features and a source mask holding about 80 % of the pixels."""
    h, w = hw
    pose = random_pose(2, v, gen, device=device)
    ref64, src64 = features(cube, 2, v, 128, h, w, torch.float64, gen, device=device)
    mshape = (2, v, 6, w, w) if cube else (2, v, h, w)
    mask = torch.rand(mshape, generator=gen).to(device) > 0.2
    return pose, ref64, src64, mask


def write_view(folder: Path, name: str, image: torch.Tensor, camera, pose: torch.Tensor) -> list[str]:
    """One view as predict's --ref/--src reads it: `image` (3, H, W) in [0, 1] as folder/name.png,
    `camera` as name.yaml, the 4x4 `pose` as name_pose.txt; -> those three paths."""
    img = (image.permute(1, 2, 0).numpy()[..., ::-1] * 255 + 0.5).astype(np.uint8)
    cv2.imwrite(str(folder / f"{name}.png"), img)
    save_camera(camera, folder / f"{name}.yaml")
    np.savetxt(folder / f"{name}_pose.txt", pose.numpy())
    return [str(folder / f"{name}.png"), str(folder / f"{name}.yaml"), str(folder / f"{name}_pose.txt")]


def untrained_checkpoint(path: Path, overrides: Sequence[str]) -> Path:
    """The checkpoint at `path` of the "small" run configuration under `overrides`, its model's
    weights drawn after torch.manual_seed(0) (the same file every time)."""
    cfg = compose("small", overrides=overrides)
    torch.manual_seed(0)
    model = build_model(cfg.model)
    return save_checkpoint({"run_config": to_dict(cfg), **model.checkpoint_state()}, path)


def write_pair(folder: Path, sample) -> tuple[list[str], list[str]]:
    """A Sample's first two views under `folder` (made if missing) as predict's --ref and --src
    files, each with its own camera and cam_to_world pose; -> (ref paths, src paths)."""
    folder.mkdir(parents=True, exist_ok=True)
    ref = write_view(folder, "ref", sample.images[0], sample.cameras[0], sample.cam_to_world[0])
    return ref, write_view(folder, "src", sample.images[1], sample.cameras[1], sample.cam_to_world[1])
