"""One image in the canonical representations, the library behind `python -m fova_warp.viz`: a
labelled test pattern on the sphere, a ~190 degree fisheye that sees it, the warps into the ERP
and the cube cross (with and without an ERA rotation), and PNG writing.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import torch

from fova_warp.cameras import Cube, Equirect, KannalaBrandt, load_camera
from fova_warp.data.folder import decode_image_file
from fova_warp.figures import cube_cross
from fova_warp.ops.warping import era_rotations, warp_image, warp_to_canonical

INVALID_GREY = 0.18

_LABELS = (  # text, longitude, latitude (degrees; latitude up)
    ("FRONT", 0, 8),
    ("RIGHT", 90, 8),
    ("BACK", 180, 8),
    ("LEFT", -90, 8),
    ("UP", 0, 55),
    ("DOWN", 0, -55),
)


def checker_pattern_erp(height: int, width: int) -> np.ndarray:
    """(3, H, W) float32 RGB in [0, 1]: a labelled colour checker on the sphere, as an ERP.

    Hue follows longitude, brightness alternates on a 15 degree checker, white lines every 30
    degrees, a red equator and a green forward meridian; FRONT/RIGHT/BACK/LEFT/UP/DOWN labels
    sit at those directions (DESIGN.md's ERP: row 0 up, centre column forward, right is +x).
    """
    u = (2 * np.arange(width) + 1) / width - 1
    v = (2 * np.arange(height) + 1) / height - 1
    lon = np.degrees(u * np.pi)[None, :].repeat(height, 0)
    lat = np.degrees(-v * np.pi / 2)[:, None].repeat(width, 1)
    checker = ((np.floor(lon / 15) + np.floor(lat / 15)) % 2).astype(np.float32)
    hsv = np.stack(
        [((lon + 180) / 360 * 179.0), np.full_like(lon, 170.0), 255 * (0.62 + 0.33 * checker)], axis=-1
    ).astype(np.uint8)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).astype(np.float32) / 255
    line = 0.35 * 360 / width  # line half-width in degrees, about a pixel at this size
    grid = (np.abs((lon + 15) % 30 - 15) < line) | (np.abs((lat + 15) % 30 - 15) < line)
    rgb[grid] = 0.95
    rgb[np.abs(lat) < 1.5 * line] = (0.9, 0.1, 0.1)
    rgb[np.abs(lon) < 1.5 * line] = (0.1, 0.8, 0.2)
    img = np.ascontiguousarray((rgb * 255).astype(np.uint8))
    scale = height / 256
    for text, lo, la in _LABELS:
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, max(1, round(2 * scale)))
        x = int(round((lo / 180 + 1) / 2 * width)) % width - tw // 2
        y = int(round((1 - la / 90) / 2 * height)) + th // 2
        for dx in (0, width, -width):  # BACK straddles the seam
            cv2.putText(img, text, (x + dx, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), max(1, round(2 * scale)))
    return img.transpose(2, 0, 1).astype(np.float32) / 255


def fisheye_190(size: int) -> KannalaBrandt:
    """A square ~190 degree Kannala-Brandt fisheye whose image circle touches the borders."""
    half_fov = math.radians(95.0)
    k1 = -0.02  # a little barrel distortion, as real lenses have
    rd = half_fov * (1 + k1 * half_fov**2)
    f = (size / 2) / rd
    c = (size - 1) / 2
    return KannalaBrandt(f, f, c, c, size, size, k1=k1, max_angle=half_fov)


def write_png(path: Path, rgb: np.ndarray) -> Path:
    """(3, H, W) float RGB in [0, 1] (NaN = invalid, drawn grey) -> an 8-bit PNG at `path`."""
    img = np.where(np.isnan(rgb), INVALID_GREY, rgb)
    img = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8).transpose(1, 2, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return path


def load_input(image_path: str | Path, calib_path: str | Path) -> tuple[torch.Tensor, object]:
    """An image file and its calibration -> `(1, 3, H, W)` float32 RGB and its camera.

    DatasetFileError names an unreadable or truncated image, CalibrationError a malformed
    calibration; an image whose size is not the calibration's is refused (ValueError naming both
    sizes), as `predict` refuses it: a calibration of another resolution may be of another camera.
    """
    bgr = decode_image_file(Path(image_path), flags=cv2.IMREAD_COLOR)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255
    camera = load_camera(calib_path)
    h, w = rgb.shape[:2]
    if (camera.width, camera.height) != (w, h):
        raise ValueError(
            f"image {image_path} is {h}x{w} (H, W) but its calibration {calib_path} is "
            f"{camera.height}x{camera.width}; resize the calibration with camera.resized(...)"
        )
    return torch.from_numpy(rgb.transpose(2, 0, 1).copy())[None], camera


# The largest ERP height: the test pattern is a (2 size, 4 size) ERP whose working arrays take
# about 50 bytes a pixel (a process peaks near 1 GB at 1024, some 2 GB at 2048: memory grows with
# the square of the size), and a larger view shows nothing a screen could.
MAX_SIZE = 2048


def check_view_size(size: int) -> None:
    """ValueError unless `size` (the ERP height) is an even integer in [4, MAX_SIZE]."""
    if isinstance(size, bool) or not isinstance(size, int) or size < 4 or size % 2 or size > MAX_SIZE:
        raise ValueError(
            f"size must be an even integer in [4, {MAX_SIZE}] (the ERP height; memory grows with its "
            f"square, some 2 GB at {MAX_SIZE}), got {size!r}"
        )


def synthetic_input(size: int) -> tuple[torch.Tensor, object]:
    """The labelled sphere pattern seen by `fisheye_190(size)`: `(1, 3, size, size)` and the camera."""
    check_view_size(size)
    pattern = torch.from_numpy(checker_pattern_erp(2 * size, 4 * size))[None]
    camera = fisheye_190(size)
    fisheye, _ = warp_image(pattern, Equirect(4 * size, 2 * size), camera)
    return fisheye, camera


def write_canonical_views(image: torch.Tensor, camera: object, out: Path, *, size: int, seed: int = 0) -> list[Path]:
    """`image (1, 3, H, W)` from `camera` -> input.png, erp.png and cube.png (a cross), and their
    `_era` twins under one random ERA rotation seeded by `seed`; returns the paths written.
    The ERP is `size` x 2 `size`, the cube faces `size` / 2."""
    check_view_size(size)
    written = [write_png(out / "input.png", image[0].numpy())]
    pose = torch.eye(4, dtype=torch.float64)[None]
    era = era_rotations(1, generator=torch.Generator().manual_seed(seed))
    erp, cube = Equirect(2 * size, size), Cube(size // 2)
    for suffix, rot in (("", None), ("_era", era)):
        view = warp_to_canonical(image, None, camera, pose, erp, rot)
        written.append(write_png(out / f"erp{suffix}.png", view.image[0].numpy()))
        view = warp_to_canonical(image, None, camera, pose, cube, rot)
        written.append(write_png(out / f"cube{suffix}.png", cube_cross(view.image[0].numpy())))
    return written
