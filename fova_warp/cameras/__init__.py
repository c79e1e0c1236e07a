"""Camera models (pixel intrinsics in, normalised coordinates inside) and calibration files.

Image cameras (`Camera` subclasses) run the Warp dispatch of `fova_warp.kernels.cameras`;
`Cube` and `Sphere` are direction cameras computed in torch. `calibration` documents the file
format and the readers.
"""

from .base import Camera
from .calibration import (
    CAMERA_MODELS,
    CalibrationError,
    camera_from_dict,
    load_camera,
    read_colmap_cameras,
    read_intrinsics_matrix,
    read_kitti360_fisheye,
    read_ocamcalib,
    save_camera,
)
from .cube import Cube
from .double_sphere import DoubleSphere
from .equirect import Equirect
from .kannala_brandt import KannalaBrandt
from .mei import Mei
from .ocam import OCam
from .pinhole import Pinhole
from .radtan import RadTan
from .sphere import Sphere

__all__ = [
    "CAMERA_MODELS",
    "CalibrationError",
    "Camera",
    "Cube",
    "DoubleSphere",
    "Equirect",
    "KannalaBrandt",
    "Mei",
    "OCam",
    "Pinhole",
    "RadTan",
    "Sphere",
    "camera_from_dict",
    "load_camera",
    "read_colmap_cameras",
    "read_intrinsics_matrix",
    "read_kitti360_fisheye",
    "read_ocamcalib",
    "save_camera",
]
