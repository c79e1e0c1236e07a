"""Camera calibration files: our YAML format, and readers for the files users already have.

Our format is one flat YAML mapping: `model` names the camera class, then the image size and
the constructor's arguments, pixel intrinsics in OpenCV's convention (the top-left pixel's
centre is (0, 0)). Keys a model does not take are errors; the message lists the valid ones.

```yaml
model: kannala_brandt      # pinhole | radtan | kannala_brandt | mei | double_sphere | ocam
width: 1280                #   | equirectangular | cube | sphere
height: 960
fx: 330.5                  # pixels
fy: 330.1
cx: 639.2
cy: 481.7
k1: 0.0412                 # the model's distortion keys; optional ones default to 0
k2: -0.0105
k3: 0.0021
k4: -0.0003
max_angle: 1.65            # optional, every distorted model: cap on the angle from the axis (rad)
```

Per model (optional keys in brackets):
- pinhole: fx, fy, cx, cy
- radtan: fx, fy, cx, cy, [k1, k2, p1, p2, k3, max_angle] (OpenCV's order)
- kannala_brandt: fx, fy, cx, cy, [k1, k2, k3, k4, max_angle] (OpenCV's cv2.fisheye)
- mei: fx, fy, cx, cy (gamma1, gamma2, u0, v0), xi, [k1, k2, p1, p2, max_angle]
- double_sphere: fx, fy, cx, cy, xi, alpha, [max_angle]
- ocam: ss, cx, cy, [c, d, e, invpol, calib_width, calib_height, max_angle] (OCamCalib's
  polynomials; cx, cy the column and row of the centre; all in calibration pixels)
- equirectangular: width, height; cube: width; sphere: nothing

Readers (`read_calibration` tells them apart by content; `fova_warp.cameras.load_camera` adds the
formats of `fova_warp.cameras.formats`):
- KITTI-360 `calibration/image_02.yaml` / `image_03.yaml` (`read_kitti360_fisheye`): an OpenCV
  YAML (`%YAML:1.0` first line, `key:value` without a space) holding a MEI camera. KITTI-360's
  own scripts ignore p1 and p2; so does this reader unless `use_tangential=True`.
- COLMAP `cameras.txt` (`read_colmap_cameras`): SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL,
  OPENCV, OPENCV_FISHEYE; COLMAP's principal point, in its convention with the top-left pixel's
  centre at (0.5, 0.5), is shifted by -0.5.
- OCamCalib `calib_results.txt` (`read_ocamcalib`).
- Plain pinhole intrinsics (`read_intrinsics_matrix`): a text file with the 3x3 matrix K in
  three rows, then optionally a row `width height`.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import yaml

from .cube import Cube
from .double_sphere import DoubleSphere
from .equirect import Equirect
from .kannala_brandt import KannalaBrandt
from .mei import Mei
from .ocam import OCam
from .pinhole import Pinhole
from .radtan import RadTan
from .sphere import Sphere

# The one place that maps model names to classes.
CAMERA_MODELS: dict[str, type] = {
    cls.name: cls for cls in (Pinhole, RadTan, KannalaBrandt, Mei, DoubleSphere, OCam, Equirect, Cube, Sphere)
}

# COLMAP model -> (our class, its parameter names in COLMAP's order, mapped onto ours)
COLMAP_MODELS: dict[str, tuple[type, tuple[str, ...]]] = {
    "SIMPLE_PINHOLE": (Pinhole, ("f", "cx", "cy")),
    "PINHOLE": (Pinhole, ("fx", "fy", "cx", "cy")),
    "SIMPLE_RADIAL": (RadTan, ("f", "cx", "cy", "k1")),
    "RADIAL": (RadTan, ("f", "cx", "cy", "k1", "k2")),
    "OPENCV": (RadTan, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")),
    "OPENCV_FISHEYE": (KannalaBrandt, ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4")),
}


class CalibrationError(ValueError):
    """A calibration file that cannot be read; the message names the file."""


def _fail(path: Path, message: str) -> CalibrationError:
    return CalibrationError(f"{path}: {message}")


# --------------------------------------------------------------------------- our format


def camera_from_dict(data: dict[str, Any]):
    """Mapping in our format -> camera; ValueError naming a missing/unknown model or key."""
    if "model" not in data:
        raise ValueError(f"missing key 'model'; valid models: {sorted(CAMERA_MODELS)}")
    name = data["model"]
    if name not in CAMERA_MODELS:
        raise ValueError(f"unknown model {name!r}; valid models: {sorted(CAMERA_MODELS)}")
    return CAMERA_MODELS[name].from_dict(data)


def save_camera(camera, path: str | Path) -> None:
    """Write `camera` to `path` in our YAML format (loads back with `fova_warp.cameras.load_camera`)."""
    if type(camera) not in CAMERA_MODELS.values():
        raise TypeError(f"camera must be one of {[c.__name__ for c in CAMERA_MODELS.values()]}, got {camera!r}")
    Path(path).write_text(yaml.safe_dump(camera.to_dict(), sort_keys=False))


def read_calibration(path: str | Path):
    """Read a camera from one of this module's calibration files (format told by its content);
    `fova_warp.cameras.load_camera` is the entry point that also knows `formats`' files.

    Raises CalibrationError (a ValueError) naming the file and what is wrong with it;
    FileNotFoundError if there is no file.
    """
    path = Path(path)
    text = _read_text(path)
    if text.lstrip().startswith("%YAML"):
        return read_kitti360_fisheye(path)
    if _OCAM_MARKER in text:
        return read_ocamcalib(path)
    if _looks_like_colmap(text):
        cameras = read_colmap_cameras(path)
        if len(cameras) != 1:
            raise _fail(path, f"holds {len(cameras)} COLMAP cameras; use read_colmap_cameras() to pick one")
        return next(iter(cameras.values()))
    if _looks_like_matrix(text):
        return read_intrinsics_matrix(path)
    problem = "not a calibration file we can read"
    data = _yaml_mapping(path, text, problem, "expected a YAML mapping with a 'model' key", error_label="YAML error: ")
    try:
        return camera_from_dict(data)
    except (ValueError, TypeError) as err:
        raise _fail(path, str(err)) from None


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise _fail(path, "not a text file") from None


def _yaml_mapping(path: Path, text: str, problem: str, expected: str, error_label: str = "") -> dict[str, Any]:
    """`text` parsed as a YAML mapping; else CalibrationError "<problem> (<parser error or expected>)"."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise _fail(path, f"{problem} ({error_label}{err})") from None
    if not isinstance(data, dict):
        raise _fail(path, f"{problem} ({expected})")
    return data


# --------------------------------------------------------------------------- KITTI-360


def read_kitti360_fisheye(path: str | Path, use_tangential: bool = False, max_angle: float | None = None) -> Mei:
    """KITTI-360 `image_02.yaml` / `image_03.yaml` -> Mei.

    KITTI-360's own projection (kitti360Scripts' CameraFisheye) ignores the file's p1 and p2;
    this reader does the same unless `use_tangential=True`. `max_angle` caps the field of view
    (FoVA-Depth used pi/2, the front hemisphere).
    """
    path = Path(path)
    lines = _read_text(path).splitlines()
    if not lines or not lines[0].startswith("%YAML"):
        raise _fail(path, "not an OpenCV YAML file (its first line should be '%YAML:1.0')")
    # PyYAML rejects OpenCV's '%YAML:1.0' directive and needs a space after each ':'
    body = re.sub(r":(?=\S)", ": ", "\n".join(lines[1:]))
    data = _yaml_mapping(path, body, "corrupt OpenCV YAML", "expected a mapping")
    if str(data.get("model_type", "")).upper() != "MEI":
        raise _fail(path, f"model_type must be MEI, got {data.get('model_type')!r}")
    try:
        mirror, dist, proj = (data[k] for k in ("mirror_parameters", "distortion_parameters", "projection_parameters"))
        kwargs = dict(
            fx=proj["gamma1"],
            fy=proj["gamma2"],
            cx=proj["u0"],
            cy=proj["v0"],
            width=data["image_width"],
            height=data["image_height"],
            xi=mirror["xi"],
            k1=dist["k1"],
            k2=dist["k2"],
            p1=dist["p1"] if use_tangential else 0.0,
            p2=dist["p2"] if use_tangential else 0.0,
        )
    except (KeyError, TypeError) as err:
        raise _fail(
            path,
            f"missing key {err} (KITTI-360 layout: model_type, image_width, image_height, "
            "mirror_parameters.xi, distortion_parameters.k1/k2/p1/p2, "
            "projection_parameters.gamma1/gamma2/u0/v0)",
        ) from None
    try:
        return Mei(**kwargs, max_angle=max_angle)
    except ValueError as err:
        raise _fail(path, str(err)) from None


# --------------------------------------------------------------------------- COLMAP


def _colmap_lines(text: str) -> list[list[str]]:
    return [line.split() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]


def _looks_like_colmap(text: str) -> bool:
    rows = _colmap_lines(text)
    return bool(rows) and all(len(r) >= 4 and r[0].isdigit() and r[1].isupper() for r in rows)


def read_colmap_cameras(path: str | Path) -> dict[int, Any]:
    """COLMAP `cameras.txt` -> {camera_id: camera}, principal points moved to OpenCV's convention."""
    path = Path(path)
    cameras = {}
    text = _read_text(path)
    for row in _colmap_lines(text):
        if len(row) < 4 or not row[0].isdigit():
            raise _fail(path, f"bad COLMAP camera line {' '.join(row)!r} (CAMERA_ID MODEL WIDTH HEIGHT PARAMS...)")
        if row[1] not in COLMAP_MODELS:
            raise _fail(path, f"camera {row[0]}: unsupported COLMAP model {row[1]!r}; supported: {list(COLMAP_MODELS)}")
        cls, names = COLMAP_MODELS[row[1]]
        try:
            width, height, values = int(row[2]), int(row[3]), [float(v) for v in row[4:]]
        except ValueError:
            raise _fail(path, f"camera {row[0]}: non-numeric size or parameters in {' '.join(row)!r}") from None
        if len(values) != len(names):
            raise _fail(path, f"camera {row[0]}: {row[1]} takes {len(names)} parameters {names}, got {len(values)}")
        p = dict(zip(names, values, strict=True))
        if "f" in p:
            p["fx"] = p["fy"] = p.pop("f")
        p["cx"] -= 0.5  # COLMAP puts the top-left pixel's centre at (0.5, 0.5), OpenCV at (0, 0)
        p["cy"] -= 0.5
        if int(row[0]) in cameras:
            first, again = _lines_starting(text, row[0])[:2]
            raise _fail(path, f"camera id {row[0]} is listed twice (lines {first} and {again}); ids must be unique")
        try:
            cameras[int(row[0])] = cls(width=width, height=height, **p)
        except ValueError as err:
            raise _fail(path, f"camera {row[0]}: {err}") from None
    if not cameras:
        raise _fail(path, "no cameras in this COLMAP cameras.txt")
    return cameras


def _lines_starting(text: str, camera_id: str) -> list[int]:
    """Numbers (from 1) of the lines whose first field is the camera id `camera_id`."""
    return [
        n for n, line in enumerate(text.splitlines(), 1) if line.split()[:1] and _same_id(line.split()[0], camera_id)
    ]


def _same_id(a: str, b: str) -> bool:
    return a.isdigit() and int(a) == int(b)


# --------------------------------------------------------------------------- OCamCalib

_OCAM_MARKER = "#polynomial coefficients for the DIRECT mapping function"


def read_ocamcalib(path: str | Path, max_angle: float | None = None) -> OCam:
    """OCamCalib `calib_results.txt` -> OCam (centre given there as row, column from 0)."""
    path = Path(path)
    lines = [(n, line.split()) for n, line in enumerate(_read_text(path).splitlines(), 1)]
    lines = [(n, fields) for n, fields in lines if fields and not fields[0].startswith("#")]
    try:
        numbers = [[float(v) for v in fields] for _, fields in lines]
        (row, col), (c, d, e), (height, width) = numbers[2][:2], numbers[3][:3], numbers[4][:2]
    except (ValueError, IndexError):
        raise _fail(path, "corrupt OCamCalib file (expected ss, invpol, centre, affine and size blocks)") from None
    ss, invpol = (_counted(path, name, *lines[k], numbers[k]) for k, name in enumerate(("ss", "invpol")))
    width, height = (_whole(path, lines[4][0], name, v) for name, v in (("width", width), ("height", height)))
    try:
        return OCam(ss, cx=col, cy=row, width=width, height=height, c=c, d=d, e=e, invpol=invpol, max_angle=max_angle)
    except ValueError as err:
        raise _fail(path, str(err)) from None


def _counted(path: Path, name: str, line: int, fields: list[str], values: list[float]) -> list[float]:
    """An OCamCalib polynomial row `count c0 c1 ...`: the count must be a whole number matching the list."""
    if not values[0].is_integer() or int(values[0]) != len(values) - 1:
        raise _fail(path, f"line {line}: the {name} row says {fields[0]} coefficients but lists {len(values) - 1}")
    return values[1:]


def _whole(path: Path, line: int, name: str, value: float) -> int:
    """A size read as a number: it must be a whole one (64.0 is 64; 64.7 is an error, not 64)."""
    if not (math.isfinite(value) and value.is_integer()):
        raise _fail(path, f"line {line}: {name} must be a whole number of pixels, got {value:g}")
    return int(value)


# --------------------------------------------------------------------------- plain intrinsics


def _number_rows(text: str) -> list[list[float]] | None:
    try:
        return [[float(v) for v in line.replace(",", " ").split()] for line in text.splitlines() if line.strip()]
    except ValueError:
        return None


def _looks_like_matrix(text: str) -> bool:
    rows = _number_rows(text)
    return rows is not None and len(rows) in (3, 4) and all(len(r) == 3 for r in rows[:3])


def read_intrinsics_matrix(path: str | Path, width: int | None = None, height: int | None = None) -> Pinhole:
    """Text file with K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] in three rows (OpenCV pixels),
    optionally followed by a row `width height` (else pass width and height)."""
    path = Path(path)
    rows = _number_rows(_read_text(path))
    if rows is None or len(rows) not in (3, 4) or any(len(r) != 3 for r in rows[:3]):
        raise _fail(path, "expected a 3x3 intrinsics matrix in three rows, then optionally 'width height'")
    if len(rows) == 4:
        if len(rows[3]) != 2:
            raise _fail(path, f"the size row must be 'width height', got {rows[3]}")
        line = [n for n, text in enumerate(_read_text(path).splitlines(), 1) if text.strip()][3]
        width, height = (_whole(path, line, name, v) for name, v in zip(("width", "height"), rows[3], strict=True))
    if width is None or height is None:
        raise _fail(path, "no image size: add a row 'width height' or pass width= and height=")
    (fx, skew, cx), (z0, fy, cy), last = rows[:3]
    if skew != 0 or z0 != 0 or last != [0, 0, 1]:
        raise _fail(path, f"not a pinhole intrinsics matrix without skew: {rows[:3]}")
    try:
        return Pinhole(fx, fy, cx, cy, width, height)
    except ValueError as err:
        raise _fail(path, str(err)) from None
