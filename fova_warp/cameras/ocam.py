"""OCamCalib omnidirectional camera (Scaramuzza): a pixel's ray is (x_s, y_s, ss(rho)).

In OCamCalib's own frame (x along rows, y along columns, the camera looking along -z), sensor
point (x_s, y_s) relates to the calibration pixel (row, column) by [row - xc, col - yc] =
[[c, d], [e, 1]] (x_s, y_s), and rho = |(x_s, y_s)|. We map that frame to OpenCV axes
(x = its y, y = its x, z = -its z). `project` solves the ss polynomial exactly (Newton in a
bracket); the file's `invpol` (a fit of rho against the elevation) only seeds it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fova_warp.kernels import cameras as K

from .base import Camera, check_finite, check_max_angle, check_size, smallest_positive_root


def _floats(name: str, values: Sequence[float], max_len: int, min_len: int = 0) -> tuple[float, ...]:
    try:
        out = tuple(check_finite(f"{name}[{i}]", v) for i, v in enumerate(values))
    except TypeError:
        raise ValueError(f"{name} must be a sequence of numbers, got {values!r}") from None
    if not min_len <= len(out) <= max_len:
        raise ValueError(f"{name} must hold {min_len} to {max_len} coefficients, got {len(out)}")
    return out


class OCam(Camera):
    """OCam(ss, cx, cy, width, height, c=1, d=0, e=0, invpol=(), calib_width=None, calib_height=None, max_angle=None).

    `ss` (ascending, ss[0] < 0) and `invpol` are OCamCalib's polynomials; cx, cy the centre
    (column, row) in OpenCV pixels (top-left centre 0: OCamCalib's C convention, where the file
    lists row then column). All of these are in pixels of the calibration image
    (calib_width x calib_height, default width x height); `resized` keeps them. The field of
    view ends at the image's farthest corner from the centre, where the ray angle
    atan2(rho, -ss(rho)) stops increasing, or at `max_angle`, whichever comes first.
    """

    name = "ocam"
    model_id = int(K.MODEL_OCAM)
    fields = ("ss", "cx", "cy", "c", "d", "e", "invpol", "calib_width", "calib_height", "max_angle")
    optional = {
        "c": 1.0,
        "d": 0.0,
        "e": 0.0,
        "invpol": (),
        "calib_width": None,
        "calib_height": None,
        "max_angle": None,
    }

    def __init__(
        self,
        ss,
        cx,
        cy,
        width,
        height,
        c=1.0,
        d=0.0,
        e=0.0,
        invpol=(),
        calib_width=None,
        calib_height=None,
        max_angle=None,
    ):
        super().__init__(width, height)
        self.ss = _floats("ss", ss, K.OCAM_MAX_SS, min_len=1)
        if self.ss[0] >= 0.0:
            raise ValueError(f"ss[0] must be < 0 (OCamCalib looks along -z), got {self.ss[0]!r}")
        self.invpol = _floats("invpol", invpol, K.OCAM_MAX_INVPOL)
        self.cx, self.cy = check_finite("cx", cx), check_finite("cy", cy)
        self.c, self.d, self.e = check_finite("c", c), check_finite("d", d), check_finite("e", e)
        if abs(self.c - self.d * self.e) < 1e-12:
            raise ValueError(f"the affine [[c, d], [e, 1]] must be invertible, got c={c!r}, d={d!r}, e={e!r}")
        self.calib_width = self.width if calib_width is None else check_size("calib_width", calib_width)
        self.calib_height = self.height if calib_height is None else check_size("calib_height", calib_height)
        self.max_angle = None if max_angle is None else check_max_angle(max_angle)
        self.rho_max, self.theta_max = self._field_of_view(check_max_angle(max_angle))

    def _sensor_radius(self, row: float, col: float) -> float:
        det = self.c - self.d * self.e
        xs = ((row - self.cy) - self.d * (col - self.cx)) / det
        ys = (-self.e * (row - self.cy) + self.c * (col - self.cx)) / det
        return math.hypot(xs, ys)

    def _angle(self, rho: float) -> float:
        return math.atan2(rho, -np.polynomial.polynomial.polyval(rho, self.ss))

    def _field_of_view(self, max_angle: float) -> tuple[float, float]:
        w, h = self.calib_width, self.calib_height
        corners = [(r, q) for r in (-0.5, h - 0.5) for q in (-0.5, w - 0.5)]
        rho_image = max(self._sensor_radius(r, q) for r, q in corners)
        # d/drho atan2(rho, -ss(rho)) > 0  <=>  rho ss'(rho) - ss(rho) = sum (k - 1) ss_k rho^k > 0
        rho_fold = smallest_positive_root([(k - 1) * s for k, s in enumerate(self.ss)])
        rho = min(rho_image, rho_fold)
        if self._angle(rho) > max_angle:  # bisect for the radius seen at max_angle
            lo, hi = 0.0, rho
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if self._angle(mid) < max_angle else (lo, mid)
            rho = lo
        return rho, self._angle(rho)

    def _row(self) -> np.ndarray:
        row = np.zeros(K.NUM_PARAMS)
        row[:11] = (
            self.calib_width,
            self.calib_height,
            self.cy,
            self.cx,
            self.c,
            self.d,
            self.e,
            len(self.ss),
            len(self.invpol),
            self.rho_max,
            self.theta_max,
        )
        row[K.OCAM_SS : K.OCAM_SS + len(self.ss)] = self.ss
        row[K.OCAM_INVPOL : K.OCAM_INVPOL + len(self.invpol)] = self.invpol
        return row

    def resized(self, width: int, height: int) -> OCam:
        kwargs = {k: getattr(self, k) for k in self.fields}
        return OCam(width=width, height=height, **kwargs)
