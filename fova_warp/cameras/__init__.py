"""Camera models (pixel intrinsics in, normalised coordinates inside) and calibration files."""

from .base import Camera
from .equirect import Equirect
from .pinhole import Pinhole

__all__ = ["Camera", "Equirect", "Pinhole"]
