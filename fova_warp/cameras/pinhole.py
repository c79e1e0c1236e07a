"""Pinhole camera: pixel = (fx x/z + cx, fy y/z + cy), defined for z > 0."""

from __future__ import annotations

import numpy as np

from fova_warp.kernels import cameras as K

from .base import AffineCamera


class Pinhole(AffineCamera):
    """Pinhole(fx, fy, cx, cy, width, height): pixel intrinsics, OpenCV convention."""

    name = "pinhole"
    model_id = int(K.MODEL_PINHOLE)
    fields = ("fx", "fy", "cx", "cy")

    def _row(self) -> np.ndarray:
        return self._affine_row()
