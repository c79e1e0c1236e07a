"""What the real-dataset loaders share: argument and layout checks, text matrices, resizing, and
the last step of every `__getitem__` (loaded views -> `Sample`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
import torch

from fova_warp.data.folder import DatasetFileError
from fova_warp.data.sample import Sample


class View(NamedTuple):
    """One frame as a loader reads it, before the group's views are stacked into a `Sample`."""

    image: torch.Tensor
    """(3, H, W) float32 in [0, 1]."""
    distance: torch.Tensor
    """(1, H, W) float32 metres along the ray, NaN where unknown."""
    camera: Any
    cam_to_world: np.ndarray
    """(4, 4) float64."""


def sample_from_views(views: Sequence[View], name: str) -> Sample:
    """Stack a group's views (reference first) into the `Sample` named `name`."""
    return Sample(
        images=torch.stack([v.image for v in views]),
        distances=torch.stack([v.distance for v in views]),
        cameras=[v.camera for v in views],
        cam_to_world=torch.from_numpy(np.stack([v.cam_to_world for v in views])),
        name=name,
    )


def check_loader_args(
    root: str | Path,
    what: str,
    split: Any,
    splits: tuple[str, ...],
    views: Any,
    allowed_views: tuple[int, ...],
    size: Any,
) -> tuple[Path, str, int, tuple[int, int] | None]:
    """The arguments every loader takes, checked in this order -> (root, split, views, size).

    what names the root in the FileNotFoundError (e.g. "DDAD root"); splits and allowed_views
    are what this loader accepts.
    """
    return (
        expect_path(Path(root), what),
        check_split(split, splits),
        check_views(views, allowed_views),
        check_size_arg(size),
    )


def expect_path(path: Path, what: str) -> Path:
    """`path` if it exists, else FileNotFoundError saying which path the layout expects."""
    if not path.exists():
        raise FileNotFoundError(f"{what}: expected {path}")
    return path


def read_matrix(path: Path, shape: tuple[int, ...], sample: str = "") -> np.ndarray:
    """Whitespace-separated numbers of a text file -> float64 array of `shape`."""
    where = f"sample {sample!r}: " if sample else ""
    if not path.is_file():
        raise DatasetFileError(f"{where}missing file {path}")
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except (ValueError, UnicodeDecodeError) as e:
        raise DatasetFileError(f"{where}corrupt file {path}: {e}") from e
    if values.size != int(np.prod(shape)):
        raise DatasetFileError(f"{where}{path}: expected {int(np.prod(shape))} numbers, found {values.size}")
    return values.reshape(shape)


def check_pose(T: np.ndarray, path: Path, sample: str = "") -> np.ndarray:
    if not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise DatasetFileError(f"sample {sample!r}: {path} is not a finite rigid pose (got {T.tolist()})")
    return T


def resize_view(image: torch.Tensor, distance: torch.Tensor | None, camera: Any, size: tuple[int, int] | None):
    """Resize one view to size = (height, width): image bilinear, distance nearest, camera rescaled."""
    if size is None or tuple(image.shape[1:]) == tuple(size):
        return image, distance, camera
    h, w = size
    img = cv2.resize(image.permute(1, 2, 0).numpy(), (w, h), interpolation=cv2.INTER_LINEAR)
    out = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).contiguous()
    if distance is not None:
        d = cv2.resize(distance[0].numpy(), (w, h), interpolation=cv2.INTER_NEAREST)
        distance = torch.from_numpy(np.ascontiguousarray(d))[None]
    return out, distance, camera.resized(w, h)


def check_size_arg(size: Any) -> tuple[int, int] | None:
    if size is None:
        return None
    if not (isinstance(size, (tuple, list)) and len(size) == 2 and all(isinstance(s, int) and s > 0 for s in size)):
        raise ValueError(f"size: expected None or (height, width) positive ints, got {size!r}")
    return int(size[0]), int(size[1])


def check_views(views: Any, allowed: tuple[int, ...]) -> int:
    if views not in allowed:
        raise ValueError(f"views: expected one of {allowed}, got {views!r}")
    return int(views)


def check_split(split: Any, allowed: tuple[str, ...]) -> str:
    if split not in allowed:
        raise ValueError(f"split: expected one of {allowed}, got {split!r}")
    return str(split)
