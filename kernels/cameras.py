"""Central camera models as generic float32/float64 `wp.func`s, and the model dispatch.

`camera_project(model, prm, p) -> (uv, distance, valid)` and `camera_unproject(model, prm, uv)
-> (unit direction, valid)` take one parameter row `prm` (NUM_PARAMS,) of a (B, NUM_PARAMS)
array. Pixels are normalised like grid_sample(align_corners=False); points are in OpenCV
camera axes (x right, y down, z forward); `distance` is |p|. Where `valid` is False the pixel or
direction is NaN. `valid` says the point lies in the model's field of view (the projection is
defined and one-to-one there); whether a pixel lies inside the image (|u|, |v| <= 1) is not
part of it.

Parameter rows (normalised units: fx_n = 2 fx / W, cx_n = (2 cx + 1) / W - 1, same with H for
y; slots not listed are 0). The Python classes fill the derived bounds in float64:

- PINHOLE: 0 fx, 1 fy, 2 cx, 3 cy
- RADTAN: 0-3 as pinhole, 4 k1, 5 k2, 6 p1, 7 p2, 8 k3, 9 r_max (bound on |(x/z, y/z)|)
- KB: 0-3, 4 k1, 5 k2, 6 k3, 7 k4, 8 theta_max, 9 theta_d_max = theta_d(theta_max)
- MEI: 0-3 (gamma1, gamma2, u0, v0), 4 xi, 5 k1, 6 k2, 7 p1, 8 p2, 9 cos(theta_max),
  10 m_max (bound on the undistorted radius |m|)
- DS: 0-3, 4 xi, 5 alpha, 6 cos(theta_max)
- OCAM: 0 W0, 1 H0 (calibration size), 2 xc (row), 3 yc (column) of the centre in calibration
  pixels (top-left pixel centre 0), 4 c, 5 d, 6 e, 7 n_ss, 8 n_invpol, 9 rho_max, 10 theta_max,
  OCAM_SS.. ss (OCAM_MAX_SS slots), OCAM_INVPOL.. invpol (OCAM_MAX_INVPOL slots)
- ERP: none

theta is the angle from the optical axis. Inverses without a closed form use Newton with a
convergence test (residual or step at the working precision) under an iteration cap; the 1-D
ones keep a bracket and fall back to bisection, so they always converge inside the field of view.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from .spherical import erp_dir_to_uv, erp_uv_to_dir, vec2_like, vec3_like

MODEL_PINHOLE = wp.constant(0)
MODEL_RADTAN = wp.constant(1)
MODEL_KB = wp.constant(2)
MODEL_MEI = wp.constant(3)
MODEL_DS = wp.constant(4)
MODEL_OCAM = wp.constant(5)
MODEL_ERP = wp.constant(6)

OCAM_MAX_SS = 8
OCAM_MAX_INVPOL = 24
OCAM_SS = 11
OCAM_INVPOL = OCAM_SS + OCAM_MAX_SS
NUM_PARAMS = OCAM_INVPOL + OCAM_MAX_INVPOL

NEWTON_MAX_ITERS = wp.constant(50)


# ------------------------------------------------------------------------------------ helpers


@wp.func
def nan_like(s: Any):
    return type(s)(wp.nan)


@wp.func
def invalid_pixel(s: Any):
    return vec2_like(s, nan_like(s), nan_like(s))


@wp.func
def invalid_dir(s: Any):
    return vec3_like(s, nan_like(s), nan_like(s), nan_like(s))


@wp.func
def affine_to_pixel(prm: wp.array(dtype=Any), x: Any, y: Any):
    """Normalised image-plane point -> normalised pixel through slots 0-3 (fx, fy, cx, cy)."""
    return vec2_like(x, prm[0] * x + prm[2], prm[1] * y + prm[3])


@wp.func
def pixel_to_affine(prm: wp.array(dtype=Any), uv: Any):
    return vec2_like(uv[0], (uv[0] - prm[2]) / prm[0], (uv[1] - prm[3]) / prm[1])


# ------------------------------------------------------------------------------------ pinhole


@wp.func
def pinhole_project(prm: wp.array(dtype=Any), p: Any):
    zero = type(p[0])(0.0)
    if not (p[2] > zero):
        return invalid_pixel(p[0]), wp.length(p), False
    return affine_to_pixel(prm, p[0] / p[2], p[1] / p[2]), wp.length(p), True


@wp.func
def pinhole_unproject(prm: wp.array(dtype=Any), uv: Any):
    m = pixel_to_affine(prm, uv)
    return wp.normalize(vec3_like(uv[0], m[0], m[1], type(uv[0])(1.0))), True


# ---------------------------------------------------------------------------------------- ERP


@wp.func
def erp_project(prm: wp.array(dtype=Any), p: Any):
    r = wp.length(p)
    if not (r > type(p[0])(0.0)):
        return invalid_pixel(p[0]), r, False
    return erp_dir_to_uv(p), r, True


@wp.func
def erp_unproject(prm: wp.array(dtype=Any), uv: Any):
    if not (wp.abs(uv[1]) <= type(uv[0])(1.0)):
        return invalid_dir(uv[0]), False
    return erp_uv_to_dir(uv), True


# ----------------------------------------------------------------------------------- dispatch


@wp.func
def camera_project(model: int, prm: wp.array(dtype=Any), p: Any):
    """Point (vec3, camera frame) -> (normalised pixel vec2, distance |p|, valid)."""
    if model == MODEL_PINHOLE:
        return pinhole_project(prm, p)
    if model == MODEL_ERP:
        return erp_project(prm, p)
    return invalid_pixel(p[0]), wp.length(p), False


@wp.func
def camera_unproject(model: int, prm: wp.array(dtype=Any), uv: Any):
    """Normalised pixel (vec2) -> (unit direction vec3, valid)."""
    if model == MODEL_PINHOLE:
        return pinhole_unproject(prm, uv)
    if model == MODEL_ERP:
        return erp_unproject(prm, uv)
    return invalid_dir(uv[0]), False


# ------------------------------------------------------------------------------------ kernels


@wp.kernel
def project_kernel(
    model: int,
    prm: wp.array2d(dtype=Any),
    points_per_camera: int,
    points: wp.array(dtype=Any),
    # outputs
    pixels: wp.array(dtype=Any),
    distance: wp.array(dtype=Any),
    valid: wp.array(dtype=wp.bool),
):
    """points (B * points_per_camera,) vec3; camera row i // points_per_camera of prm (B, NUM_PARAMS)."""
    i = wp.tid()
    uv, d, ok = camera_project(model, prm[i // points_per_camera], points[i])
    pixels[i] = uv
    distance[i] = d
    valid[i] = ok


@wp.kernel
def unproject_kernel(
    model: int,
    prm: wp.array2d(dtype=Any),
    points_per_camera: int,
    pixels: wp.array(dtype=Any),
    # outputs
    dirs: wp.array(dtype=Any),
    valid: wp.array(dtype=wp.bool),
):
    """pixels (B * points_per_camera,) vec2 -> unit dirs vec3; row i // points_per_camera."""
    i = wp.tid()
    d, ok = camera_unproject(model, prm[i // points_per_camera], pixels[i])
    dirs[i] = d
    valid[i] = ok


for _s, _v2, _v3 in ((wp.float32, wp.vec2f, wp.vec3f), (wp.float64, wp.vec2d, wp.vec3d)):
    wp.overload(
        project_kernel,
        {
            "prm": wp.array2d(dtype=_s),
            "points": wp.array(dtype=_v3),
            "pixels": wp.array(dtype=_v2),
            "distance": wp.array(dtype=_s),
        },
    )
    wp.overload(
        unproject_kernel,
        {"prm": wp.array2d(dtype=_s), "pixels": wp.array(dtype=_v2), "dirs": wp.array(dtype=_v3)},
    )
