"""Unified camera model with distortion (Mei; KITTI-360's fisheyes): xi, k1, k2, p1, p2.

A point goes onto the unit sphere, then through a pinhole displaced by xi along -z:
m = (x, y) / (z + xi); m is distorted like OpenCV's radial-tangential model (k3 = 0), then
pixel = (gamma1 mx + u0, gamma2 my + v0). gamma1, gamma2, u0, v0 are passed as fx, fy, cx, cy.
"""

from __future__ import annotations

import math

import numpy as np

from fova_warp.kernels import cameras as K

from .base import RADIUS_CAP, AffineCamera, check_finite, check_finite_all, check_max_angle, radtan_fold


def lift_z(m: float, xi: float) -> float:
    """z of the unit-sphere point whose undistorted radius is m (the near-side root)."""
    a = (xi + math.sqrt(max(0.0, 1.0 + (1.0 - xi * xi) * m * m))) / (m * m + 1.0)
    return a - xi


def sphere_radius(theta: float, xi: float) -> float:
    """Undistorted radius m of a point at angle theta from the axis (inf where z + xi <= 0)."""
    den = math.cos(theta) + xi
    return math.sin(theta) / den if den > 0 else math.inf


class Mei(AffineCamera):
    """Mei(fx, fy, cx, cy, width, height, xi, k1=0, k2=0, p1=0, p2=0, max_angle=None); xi >= 0.

    The field of view ends where the projection stops being one-to-one: cos(theta) > -xi for
    xi <= 1, cos(theta) >= -1/xi for xi > 1 (the sphere folds), where the distortion of m
    first folds (see RadTan), at |m| = RADIUS_CAP, or at `max_angle`, whichever comes first.
    """

    name = "mei"
    model_id = int(K.MODEL_MEI)
    fields = ("fx", "fy", "cx", "cy", "xi", "k1", "k2", "p1", "p2", "max_angle")
    optional = {"k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0, "max_angle": None}

    def __init__(self, fx, fy, cx, cy, width, height, xi, k1=0.0, k2=0.0, p1=0.0, p2=0.0, max_angle=None):
        super().__init__(fx, fy, cx, cy, width, height)
        self.xi = check_finite("xi", xi)
        if self.xi < 0.0:
            raise ValueError(f"xi must be >= 0 for the unified (Mei) model, got {xi!r}")
        self.k1, self.k2, self.p1, self.p2 = check_finite_all(k1=k1, k2=k2, p1=p1, p2=p2)
        self.max_angle = None if max_angle is None else check_max_angle(max_angle)
        xi = self.xi
        theta_sphere = math.acos(-xi) if xi <= 1.0 else math.acos(-1.0 / xi)
        theta_cap = min(theta_sphere, check_max_angle(max_angle))
        self.m_max = min(radtan_fold(self.k1, self.k2, 0.0, self.p1, self.p2, RADIUS_CAP), sphere_radius(theta_cap, xi))
        self.theta_max = math.acos(max(-1.0, min(1.0, lift_z(self.m_max, xi))))

    def _row(self) -> np.ndarray:
        row = self._affine_row()
        row[4:11] = (self.xi, self.k1, self.k2, self.p1, self.p2, math.cos(self.theta_max), self.m_max)
        return row
