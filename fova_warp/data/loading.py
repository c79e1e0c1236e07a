"""Small pieces the real-dataset loaders share: layout checks, text matrices, resizing."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from fova_warp.data.folder import DatasetFileError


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
