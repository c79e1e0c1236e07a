"""Camera models (pixel intrinsics in, normalised coordinates inside) and calibration files.

Image cameras (`Camera` subclasses) run the Warp dispatch of `fova_warp.kernels.cameras`;
`Cube` and `Sphere` are direction cameras computed in torch. `calibration` documents our file
format and its readers, `formats` the other tools' files, `poses` the pose files.
"""

from .base import Camera
from .calibration import (
    CAMERA_MODELS,
    CalibrationError,
    camera_from_dict,
    read_colmap_cameras,
    read_intrinsics_matrix,
    read_kitti360_fisheye,
    read_ocamcalib,
    save_camera,
)
from .cube import Cube
from .double_sphere import DoubleSphere
from .equirect import Equirect
from .formats import ColmapModel, load_camera, read_colmap_model, read_opencv_calibration, read_ros_camera_info
from .kannala_brandt import KannalaBrandt
from .mei import Mei
from .ocam import OCam
from .pinhole import Pinhole
from .poses import (
    POSE_CONVENTIONS,
    POSE_FORMATS,
    ColmapImage,
    PoseError,
    PoseWarning,
    check_sources_in_front,
    load_pose,
    load_poses,
    read_colmap_images,
)
from .radtan import RadTan
from .sphere import Sphere

__all__ = [
    "CAMERA_MODELS",
    "POSE_CONVENTIONS",
    "POSE_FORMATS",
    "CalibrationError",
    "Camera",
    "ColmapImage",
    "ColmapModel",
    "Cube",
    "DoubleSphere",
    "Equirect",
    "KannalaBrandt",
    "Mei",
    "OCam",
    "Pinhole",
    "PoseError",
    "PoseWarning",
    "RadTan",
    "Sphere",
    "camera_from_dict",
    "check_sources_in_front",
    "load_camera",
    "load_pose",
    "load_poses",
    "read_colmap_cameras",
    "read_colmap_images",
    "read_colmap_model",
    "read_intrinsics_matrix",
    "read_kitti360_fisheye",
    "read_ocamcalib",
    "read_opencv_calibration",
    "read_ros_camera_info",
    "save_camera",
]
