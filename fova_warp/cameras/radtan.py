"""OpenCV radial-tangential camera (k1, k2, p1, p2, k3), as cv2.projectPoints, for z > 0."""

from __future__ import annotations

import math

import numpy as np

from fova_warp.kernels import cameras as K

from .base import RADIUS_CAP, AffineCamera, check_finite_all, check_max_angle, radtan_fold


class RadTan(AffineCamera):
    """RadTan(fx, fy, cx, cy, width, height, k1=0, k2=0, p1=0, p2=0, k3=0, max_angle=None).

    The field of view is a bound on the undistorted radius r = |(x/z, y/z)|: where the
    distortion first folds in some direction (its Jacobian stops being positive; beyond, the
    image folds back over itself), r = RADIUS_CAP (89.4 degrees), or `max_angle` (radians from
    the axis), whichever comes first.
    """

    name = "radtan"
    model_id = int(K.MODEL_RADTAN)
    fields = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "max_angle")
    optional = {"k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0, "max_angle": None}

    def __init__(self, fx, fy, cx, cy, width, height, k1=0.0, k2=0.0, p1=0.0, p2=0.0, k3=0.0, max_angle=None):
        super().__init__(fx, fy, cx, cy, width, height)
        self.k1, self.k2, self.p1, self.p2, self.k3 = check_finite_all(k1=k1, k2=k2, p1=p1, p2=p2, k3=k3)
        self.max_angle = None if max_angle is None else check_max_angle(max_angle)
        r_max = radtan_fold(self.k1, self.k2, self.k3, self.p1, self.p2, RADIUS_CAP)
        if self.max_angle is not None and self.max_angle < math.pi / 2:
            r_max = min(r_max, math.tan(self.max_angle))
        self.r_max = r_max

    def _row(self) -> np.ndarray:
        row = self._affine_row()
        row[4:10] = (self.k1, self.k2, self.p1, self.p2, self.k3, self.r_max)
        return row
