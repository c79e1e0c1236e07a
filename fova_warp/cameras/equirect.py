"""Equirectangular (ERP) camera over the full sphere (docs/conventions.md: u = lon/pi, v = 2 theta/pi - 1)."""

from __future__ import annotations

import numpy as np

from fova_warp.kernels import cameras as K

from .base import Camera, check_size


class Equirect(Camera):
    """Equirect(width, height): row 0 looks up (-y), the centre column forward (+z)."""

    name = "equirectangular"
    model_id = int(K.MODEL_ERP)

    def _row(self) -> np.ndarray:
        return np.zeros(K.NUM_PARAMS)

    def resized(self, width: int, height: int) -> Equirect:
        return Equirect(check_size("width", width), check_size("height", height))
