"""`python -m fova_warp.viz`: look at an image in the canonical representations (ERP, cube cross).

With --image and --calib it warps that photo; with no arguments it builds a labelled test pattern
on the sphere, renders it through a ~190 degree Kannala-Brandt fisheye, and warps that fisheye
image back into the ERP and the cube, with and without a random ERA rotation. PNGs are written
with cv2. Invalid pixels (outside the camera's field of view) are drawn dark grey.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from fova_warp.cameras import Cube, Equirect, KannalaBrandt
from fova_warp.ops.warping import era_rotations, warp_image, warp_to_canonical

INVALID_GREY = 0.18

# Cube-cross cells (row, column) of faces +X, -X, +Y, -Y, +Z, -Z: left, front, right, back in
# the middle row, up above front and down below it. Faces are upright views, so none is flipped.
CROSS_CELLS = ((1, 2), (1, 0), (2, 1), (0, 1), (1, 1), (1, 3))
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


def cube_cross(cube: np.ndarray, background: float = 1.0) -> np.ndarray:
    """(6, C, W, W) cube -> (C, 3W, 4W) unfolded cross (faces as in CROSS_CELLS)."""
    _, c, w, _ = cube.shape
    out = np.full((c, 3 * w, 4 * w), background, dtype=cube.dtype)
    for face, (r, col) in enumerate(CROSS_CELLS):
        out[:, r * w : (r + 1) * w, col * w : (col + 1) * w] = cube[face]
    return out


def write_png(path: Path, rgb: np.ndarray) -> Path:
    """(3, H, W) float RGB in [0, 1] (NaN = invalid, drawn grey) -> an 8-bit PNG at `path`."""
    img = np.where(np.isnan(rgb), INVALID_GREY, rgb)
    img = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8).transpose(1, 2, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
    return path


def _load_input(image_path: str, calib_path: str) -> tuple[torch.Tensor, object]:
    from fova_warp.cameras import load_camera

    bgr = cv2.imread(image_path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise SystemExit(f"--image: cannot read {image_path}")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255
    camera = load_camera(calib_path)
    h, w = rgb.shape[:2]
    if (camera.width, camera.height) != (w, h):
        camera = camera.resized(w, h)  # normalised intrinsics: the same rays at the image's size
    return torch.from_numpy(rgb.transpose(2, 0, 1).copy())[None], camera


def _synthetic_input(size: int) -> tuple[torch.Tensor, object]:
    pattern = torch.from_numpy(checker_pattern_erp(2 * size, 4 * size))[None]
    camera = fisheye_190(size)
    fisheye, _ = warp_image(pattern, Equirect(4 * size, 2 * size), camera)
    return fisheye, camera


def main(argv: Sequence[str] | None = None) -> list[Path]:
    """Run the command line; returns the PNG paths written."""
    p = argparse.ArgumentParser(prog="python -m fova_warp.viz", description=__doc__.split("\n\n")[0])
    p.add_argument("--image", help="input image (any format cv2 reads)")
    p.add_argument("--calib", help="its calibration file (fova_warp.cameras.load_camera)")
    p.add_argument("--out", default="viz", help="output folder (default: ./viz)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random ERA rotation")
    p.add_argument("--size", type=int, default=256, help="ERP height; the ERP is 2x as wide, cube faces size/2")
    args = p.parse_args(argv)
    if (args.image is None) != (args.calib is None):
        p.error("--image and --calib go together")
    if args.size < 4 or args.size % 2:
        p.error("--size must be an even integer >= 4")
    out = Path(args.out)
    if args.image is None:
        image, camera = _synthetic_input(args.size)
    else:
        image, camera = _load_input(args.image, args.calib)
    written = [write_png(out / "input.png", image[0].numpy())]
    pose = torch.eye(4, dtype=torch.float64)[None]
    era = era_rotations(1, generator=torch.Generator().manual_seed(args.seed))
    erp, cube = Equirect(2 * args.size, args.size), Cube(args.size // 2)
    for suffix, rot in (("", None), ("_era", era)):
        view = warp_to_canonical(image, None, camera, pose, erp, rot)
        written.append(write_png(out / f"erp{suffix}.png", view.image[0].numpy()))
        view = warp_to_canonical(image, None, camera, pose, cube, rot)
        written.append(write_png(out / f"cube{suffix}.png", cube_cross(view.image[0].numpy())))
    for path in written:
        print(path)
    return written


if __name__ == "__main__":
    main()
