"""Camera models (pixel intrinsics in, normalised coordinates inside) and calibration files."""

from .base import Camera
from .double_sphere import DoubleSphere
from .equirect import Equirect
from .kannala_brandt import KannalaBrandt
from .mei import Mei
from .ocam import OCam
from .pinhole import Pinhole
from .radtan import RadTan

__all__ = ["Camera", "DoubleSphere", "Equirect", "KannalaBrandt", "Mei", "OCam", "Pinhole", "RadTan"]
