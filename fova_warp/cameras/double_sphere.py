"""Double-sphere camera (Usenko et al. 2018): xi in [-1, 1], alpha in [0, 1], closed-form both ways."""

from __future__ import annotations

import math

import numpy as np

from fova_warp.kernels import cameras as K

from .base import AffineCamera, check_finite, check_max_angle


class DoubleSphere(AffineCamera):
    """DoubleSphere(fx, fy, cx, cy, width, height, xi, alpha, max_angle=None).

    Field of view (the paper's projection domain): z > -w2 |p| with w1 = alpha / (1 - alpha) for
    alpha <= 0.5 else (1 - alpha) / alpha, w2 = (w1 + xi) / sqrt(2 w1 xi + xi^2 + 1); capped by
    `max_angle`.
    """

    name = "double_sphere"
    model_id = int(K.MODEL_DS)
    fields = ("fx", "fy", "cx", "cy", "xi", "alpha", "max_angle")
    optional = {"max_angle": None}

    def __init__(self, fx, fy, cx, cy, width, height, xi, alpha, max_angle=None):
        super().__init__(fx, fy, cx, cy, width, height)
        self.xi = check_finite("xi", xi)
        self.alpha = check_finite("alpha", alpha)
        if not -1.0 <= self.xi <= 1.0:
            raise ValueError(f"xi must be in [-1, 1] for the double-sphere model, got {xi!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1] for the double-sphere model, got {alpha!r}")
        self.max_angle = None if max_angle is None else check_max_angle(max_angle)
        a, xi = self.alpha, self.xi
        w1 = a / (1.0 - a) if a <= 0.5 else (1.0 - a) / a
        w2 = (w1 + xi) / math.sqrt(max(2.0 * w1 * xi + xi * xi + 1.0, 1e-300))
        self.cos_max = max(-min(w2, 1.0), math.cos(check_max_angle(max_angle)))

    def _row(self) -> np.ndarray:
        row = self._affine_row()
        row[4:7] = (self.xi, self.alpha, self.cos_max)
        return row
