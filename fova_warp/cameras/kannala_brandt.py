"""Kannala-Brandt fisheye (OpenCV's cv2.fisheye, k1..k4): theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8).

theta is the angle from the optical axis, up to pi: fields of view past 180 degrees work.
"""

from __future__ import annotations

import math

import numpy as np

from fova_warp.kernels import cameras as K

from .base import AffineCamera, check_finite_all, check_max_angle, radial_fold


def theta_d(theta: float, k: tuple[float, ...]) -> float:
    t2 = theta * theta
    return theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))


class KannalaBrandt(AffineCamera):
    """KannalaBrandt(fx, fy, cx, cy, width, height, k1=0, k2=0, k3=0, k4=0, max_angle=None).

    The field of view is theta <= theta_max = min(pi, max_angle, the angle where theta_d stops
    increasing); pixels with theta_d > theta_d(theta_max) do not unproject.
    """

    name = "kannala_brandt"
    model_id = int(K.MODEL_KB)
    fields = ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4", "max_angle")
    optional = {"k1": 0.0, "k2": 0.0, "k3": 0.0, "k4": 0.0, "max_angle": None}

    def __init__(self, fx, fy, cx, cy, width, height, k1=0.0, k2=0.0, k3=0.0, k4=0.0, max_angle=None):
        super().__init__(fx, fy, cx, cy, width, height)
        self.k1, self.k2, self.k3, self.k4 = check_finite_all(k1=k1, k2=k2, k3=k3, k4=k4)
        self.max_angle = None if max_angle is None else check_max_angle(max_angle)
        k = (self.k1, self.k2, self.k3, self.k4)
        self.theta_max = min(math.pi, check_max_angle(max_angle), radial_fold(list(k)))
        self.theta_d_max = theta_d(self.theta_max, k)

    def _row(self) -> np.ndarray:
        row = self._affine_row()
        row[4:10] = (self.k1, self.k2, self.k3, self.k4, self.theta_max, self.theta_d_max)
        return row
