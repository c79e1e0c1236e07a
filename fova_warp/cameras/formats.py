"""Calibration files from other tools (OpenCV FileStorage, ROS camera_info, COLMAP models with
several cameras), and `load_camera`, which recognises these and `calibration`'s formats.

docs/your-own-cameras.md shows an example of each file and what it maps to.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from . import calibration
from .calibration import (
    _OCAM_MARKER,
    CalibrationError,
    _fail,
    _looks_like_colmap,
    _read_text,
    _yaml_mapping,
    read_colmap_cameras,
)
from .kannala_brandt import KannalaBrandt
from .pinhole import Pinhole
from .poses import ColmapImage, match_key, read_colmap_images
from .radtan import RadTan

# distortion model names -> our family; ROS camera_info knows only the first three
DISTORTION_MODELS = {
    "plumb_bob": "radtan",
    "rational_polynomial": "radtan",
    "equidistant": "fisheye",
    "radtan": "radtan",
    "radial-tangential": "radtan",
    "fisheye": "fisheye",
    "kannala_brandt": "fisheye",
}
ROS_DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")

# key spellings seen in OpenCV FileStorage calibration files, first one preferred
_OPENCV_KEYS = {
    "camera_matrix": ("camera_matrix", "cameraMatrix", "K"),
    "distortion": ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D"),
    "width": ("image_width", "width"),
    "height": ("image_height", "height"),
}
_KITTI360_KEYS = ("model_type", "mirror_parameters", "projection_parameters")


# --------------------------------------------------------------------------- K + coefficients -> camera


def _camera_from_opencv(
    path: Path, matrix: Any, coeffs: Any, width: Any, height: Any, family: str | None
) -> Pinhole | RadTan | KannalaBrandt:
    """OpenCV's K (3x3) and distortion coefficients -> Pinhole, RadTan or KannalaBrandt.

    `family` "radtan" (cv2.projectPoints' k1 k2 p1 p2 [k3 [k4 k5 k6 ...]]) or "fisheye"
    (cv2.fisheye's k1..k4); None: 4 coefficients are fisheye, as cv2.fisheye writes them.
    No or all-zero radtan coefficients give a Pinhole. Errors name `path`.
    """
    k = np.asarray(matrix, dtype=np.float64)
    d = np.asarray(coeffs if coeffs is not None else [], dtype=np.float64).reshape(-1)
    if k.shape != (3, 3):
        raise _fail(path, f"the camera matrix must be 3x3, got shape {k.shape}")
    if not (np.all(np.isfinite(k)) and np.all(np.isfinite(d))):
        raise _fail(path, "non-finite values in the camera matrix or distortion coefficients")
    if k[0, 1] != 0 or k[1, 0] != 0 or k[2].tolist() != [0, 0, 1]:
        raise _fail(path, f"not a pinhole camera matrix without skew: {k.tolist()}")
    size = {"width": _size(path, "image width", width), "height": _size(path, "image height", height)}
    intrinsics = {"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2], **size}
    family = family or ("fisheye" if d.size == 4 else "radtan")
    if family == "fisheye" and d.size != 4:
        raise _fail(path, f"a fisheye (equidistant) camera has 4 coefficients k1..k4, got {d.size}")
    if family == "radtan" and d.size not in (0, 4, 5, 8, 12, 14):
        raise _fail(path, f"OpenCV takes 4, 5, 8, 12 or 14 distortion coefficients, got {d.size}")
    if family == "radtan" and np.any(d[5:] != 0):
        raise _fail(
            path,
            "coefficients past k3 (rational k4..k6, thin prism, tilt) are not zero; "
            f"RadTan has k1, k2, p1, p2, k3 only: {d.tolist()}",
        )
    try:
        if family == "fisheye":
            return KannalaBrandt(**intrinsics, k1=d[0], k2=d[1], k3=d[2], k4=d[3])
        if not np.any(d):
            return Pinhole(**intrinsics)
        k1, k2, p1, p2, k3 = np.concatenate([d[:5], np.zeros(5 - min(d.size, 5))])
        return RadTan(**intrinsics, k1=k1, k2=k2, p1=p1, p2=p2, k3=k3)
    except ValueError as err:  # the camera's own checks (fx > 0, ...)
        raise _fail(path, str(err)) from None


def _size(path: Path, name: str, value: Any) -> int:
    if value is None:
        raise _fail(path, f"no {name}")
    try:
        size = float(value)
    except (TypeError, ValueError):
        raise _fail(path, f"the {name} must be a positive integer, got {value!r}") from None
    if not size.is_integer() or size <= 0:
        raise _fail(path, f"the {name} must be a positive integer, got {value!r}")
    return int(size)


def _family(path: Path, model: Any, allowed: tuple[str, ...] | None = None) -> str:
    valid = allowed or tuple(DISTORTION_MODELS)
    if str(model) not in valid:
        raise _fail(path, f"distortion model {model!r} is not supported; supported: {', '.join(valid)}")
    return DISTORTION_MODELS[str(model)]


# --------------------------------------------------------------------------- OpenCV FileStorage


def _is_opencv_storage(text: str) -> bool:
    head = text.lstrip()[:200]
    if head.startswith("<?xml") or "<opencv_storage>" in head:
        return True
    if not head.startswith("%YAML"):
        return False
    # KITTI-360's image_02.yaml also starts with %YAML: calibration's reader owns it
    return not any(line.lstrip().startswith(_KITTI360_KEYS) for line in text.splitlines())


def read_opencv_calibration(path: str | Path) -> Pinhole | RadTan | KannalaBrandt:
    """OpenCV FileStorage YAML/XML (`!!opencv-matrix`) -> Pinhole, RadTan or KannalaBrandt.

    Read through cv2.FileStorage. Keys as OpenCV's calibration samples and cv2.FileStorage
    users write them: camera_matrix (or cameraMatrix, K), distortion_coefficients (or
    dist_coeffs, distCoeffs, D), image_width/image_height (or width/height). Fisheye when
    `distortion_model` says so (fisheye, equidistant, kannala_brandt), when `fisheye_model` is
    nonzero (OpenCV's tutorial calibration app), or when there are 4 coefficients and neither
    key is present; radial-tangential otherwise (plumb_bob, radtan, rational_polynomial).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"calibration file {path} does not exist")
    fs = None
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        if not fs.isOpened():
            raise _fail(path, "cv2.FileStorage could not open it")
        root = fs.root()
        nodes = {key: _opencv_node(fs, names) for key, names in _OPENCV_KEYS.items()}
        if nodes["camera_matrix"] is None:
            raise _fail(
                path, f"no camera matrix (looked for {', '.join(_OPENCV_KEYS['camera_matrix'])}); keys: {root.keys()}"
            )
        matrix = _opencv_matrix(path, nodes["camera_matrix"])
        coeffs = None if nodes["distortion"] is None else _opencv_matrix(path, nodes["distortion"])
        width, height = (None if nodes[k] is None else _opencv_scalar(nodes[k]) for k in ("width", "height"))
        model, flag = fs.getNode("distortion_model"), fs.getNode("fisheye_model")
        family = None
        if not model.isNone():
            family = _family(path, model.string() if model.isString() else model.real())
        elif not flag.isNone():
            family = "fisheye" if flag.real() != 0 else "radtan"
    except (cv2.error, SystemError) as err:  # cv2 raises SystemError with the parse error as cause
        cause = err.__cause__ or err
        raise _fail(path, f"corrupt OpenCV FileStorage file ({str(cause).strip().splitlines()[-1]})") from None
    finally:
        if fs is not None:
            fs.release()
    return _camera_from_opencv(path, matrix, coeffs, width, height, family)


def _opencv_node(fs: cv2.FileStorage, names: tuple[str, ...]) -> cv2.FileNode | None:
    for name in names:
        node = fs.getNode(name)
        if not node.isNone():
            return node
    return None


def _opencv_matrix(path: Path, node: cv2.FileNode) -> np.ndarray:
    if node.isMap():
        return node.mat()
    if node.isSeq():
        return np.array([node.at(i).real() for i in range(node.size())])
    raise _fail(path, f"{node.name()} must be an !!opencv-matrix or a list of numbers")


def _opencv_scalar(node: cv2.FileNode) -> Any:
    return node.string() if node.isString() else node.real()


# --------------------------------------------------------------------------- ROS camera_info


def _is_ros_camera_info(text: str) -> bool:
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        return False
    return isinstance(data, dict) and "model" not in data and isinstance(data.get("camera_matrix"), dict)


def read_ros_camera_info(path: str | Path) -> Pinhole | RadTan | KannalaBrandt:
    """ROS camera_info YAML (camera_calibration_parsers' layout) -> Pinhole, RadTan or KannalaBrandt.

    Uses image_width, image_height, camera_matrix and distortion_model + distortion_coefficients
    (plumb_bob: k1 k2 t1 t2 k3; rational_polynomial: the same + k4 k5 k6, which must be 0;
    equidistant: k1..k4). The camera is the raw image's: rectification_matrix and
    projection_matrix (the rectified image's) are not used.
    """
    path = Path(path)
    data = _yaml_mapping(path, _read_text(path), "not a ROS camera_info YAML", "expected a mapping", "YAML error: ")
    missing = [k for k in ("image_width", "image_height", "camera_matrix") if k not in data]
    if missing:
        raise _fail(path, f"missing key(s) {missing} (ROS camera_info layout)")
    matrix = _ros_matrix(path, data, "camera_matrix", (3, 3))
    coeffs = _ros_matrix(path, data, "distortion_coefficients", None) if "distortion_coefficients" in data else None
    model = data.get("distortion_model", "plumb_bob" if coeffs is None or not np.any(coeffs) else None)
    if model is None:
        raise _fail(path, f"distortion_coefficients without a distortion_model ({', '.join(ROS_DISTORTION_MODELS)})")
    family = _family(path, model, ROS_DISTORTION_MODELS)
    return _camera_from_opencv(path, matrix, coeffs, data["image_width"], data["image_height"], family)


def _ros_matrix(path: Path, data: dict[str, Any], key: str, shape: tuple[int, int] | None) -> np.ndarray:
    node = data[key]
    if not isinstance(node, dict) or not {"rows", "cols", "data"} <= node.keys():
        raise _fail(path, f"{key} must be a mapping with rows, cols and data")
    rows, cols, values = node["rows"], node["cols"], node["data"]
    try:
        values = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise _fail(path, f"{key}.data must be a list of numbers, got {values!r}") from None
    if not (isinstance(rows, int) and isinstance(cols, int)) or values.size != rows * cols:
        raise _fail(path, f"{key}: {values.size} numbers in data for rows={rows!r} x cols={cols!r}")
    if shape is not None and (rows, cols) != shape:
        raise _fail(path, f"{key} must be {shape[0]}x{shape[1]}, got {rows}x{cols}")
    return values.reshape(rows, cols)


# --------------------------------------------------------------------------- COLMAP models


@dataclass(frozen=True)
class ColmapModel:
    """A COLMAP text model: cameras by id and images by name (cam_to_world poses)."""

    cameras: dict[int, Any]
    images: dict[str, ColmapImage]
    folder: Path | None = None

    def image(self, name: str) -> ColmapImage:
        """The entry of `name` (exact, or a unique path suffix / file name, e.g. an image's path)."""
        return self.images[match_key(self.images, name, (self.folder or Path()) / "images.txt")]

    def camera(self, name: str) -> Any:
        """The camera of image `name`."""
        return self.cameras[self.image(name).camera_id]


def read_colmap_model(folder: str | Path) -> ColmapModel:
    """A folder with COLMAP's cameras.txt and images.txt -> ColmapModel; every image's camera must exist."""
    folder = Path(folder)
    for name in ("cameras.txt", "images.txt"):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder} holds no COLMAP {name} (a text model: cameras.txt, images.txt)")
    cameras = read_colmap_cameras(folder / "cameras.txt")
    images = read_colmap_images(folder / "images.txt")
    for image in images.values():
        if image.camera_id not in cameras:
            message = f"image {image.name!r} uses camera {image.camera_id}, which cameras.txt does not hold"
            raise _fail(folder / "images.txt", message)
    return ColmapModel(cameras, images, folder)


def _colmap_camera(path: Path, camera_id: int | None, image_name: str | None) -> Any:
    cameras = read_colmap_cameras(path)
    ids = ", ".join(str(i) for i in cameras)
    if image_name is not None:
        images_path = path.parent / "images.txt"
        if not images_path.is_file():
            raise _fail(path, f"image_name= needs COLMAP's images.txt beside it; there is no {images_path}")
        images = read_colmap_images(images_path)
        try:
            image = images[match_key(images, image_name, images_path)]
        except ValueError as err:
            raise CalibrationError(str(err)) from None
        if camera_id is not None and camera_id != image.camera_id:
            raise _fail(path, f"camera_id={camera_id} but image {image.name!r} uses camera {image.camera_id}")
        camera_id = image.camera_id
    if camera_id is None:
        if len(cameras) == 1:
            return next(iter(cameras.values()))
        raise _fail(
            path,
            f"holds {len(cameras)} COLMAP cameras (ids {ids}); pick one with camera_id= (CLI: --camera-id ID), "
            "or name an image with image_name= and images.txt beside cameras.txt",
        )
    if camera_id not in cameras:
        raise _fail(path, f"no COLMAP camera with id {camera_id}; ids: {ids}")
    return cameras[camera_id]


# --------------------------------------------------------------------------- every format


def load_camera(path: str | Path, *, camera_id: int | None = None, image_name: str | None = None):
    """Read a camera from any supported calibration file (format told by its content).

    Formats: ours (YAML with `model:`), OpenCV FileStorage YAML/XML, ROS camera_info YAML,
    KITTI-360 image_0x.yaml, COLMAP cameras.txt (or a folder holding it), OCamCalib
    calib_results.txt, a 3x3 K text file. `camera_id` picks a camera of a COLMAP cameras.txt
    holding several; `image_name` picks the camera of that image through the images.txt beside
    it. CalibrationError (a ValueError) names the file and the problem; FileNotFoundError if
    there is no file.
    """
    path = Path(path)
    if camera_id is not None and (isinstance(camera_id, bool) or not isinstance(camera_id, (int, np.integer))):
        raise TypeError(f"camera_id must be an int (a COLMAP CAMERA_ID), got {camera_id!r}")
    if path.is_dir():
        if not (path / "cameras.txt").is_file():
            raise FileNotFoundError(f"{path} is a folder without a COLMAP cameras.txt")
        path = path / "cameras.txt"
    text = _read_text(path)
    if _OCAM_MARKER not in text and _looks_like_colmap(text):  # calibration's order: OCamCalib first
        return _colmap_camera(path, None if camera_id is None else int(camera_id), image_name)
    if camera_id is not None or image_name is not None:
        raise _fail(path, "camera_id= and image_name= apply to COLMAP cameras.txt only")
    if _is_opencv_storage(text):
        return read_opencv_calibration(path)
    if _is_ros_camera_info(text):
        return read_ros_camera_info(path)
    return calibration.read_calibration(path)
