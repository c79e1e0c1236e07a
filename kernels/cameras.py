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
convergence test (residual or step at the working precision) under an iteration cap
(NEWTON_MAX_ITERS): the 1-D ones (KB unprojection, OCam projection) keep a bracket and fall back
to bisection, so they always converge inside the field of view; the 2-D radial-tangential
undistortion (RADTAN, MEI) is accepted only where its residual reaches the working precision.
The `*_iters` variants also return the number of iterations taken.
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
POLY_LEN = wp.constant(10)  # coefficients of the 1-D root finder (KB's theta_d is degree 9)


# ------------------------------------------------------------------------------------ helpers


@wp.func
def machine_eps(s: Any):
    """Unit roundoff of s's type: 3 (4/3 - 1) - 1 is +-eps in any IEEE binary format."""
    t = type(s)(4.0) / type(s)(3.0)
    return wp.abs((t - type(s)(1.0)) * type(s)(3.0) - type(s)(1.0))


@wp.func
def edge_slack(s: Any):
    """1 + relative slack on field-of-view bounds, so that points rounded across the edge stay
    valid (and are treated as on it): 64 units of roundoff."""
    return type(s)(1.0) + type(s)(64.0) * machine_eps(s)


@wp.func
def invalid_pixel(s: Any):
    return vec2_like(s, wp.nan, wp.nan)


@wp.func
def invalid_dir(s: Any):
    return vec3_like(s, wp.nan, wp.nan, wp.nan)


@wp.func
def affine_to_pixel(prm: wp.array(dtype=Any), x: Any, y: Any):
    """Normalised image-plane point -> normalised pixel through slots 0-3 (fx, fy, cx, cy)."""
    return vec2_like(x, prm[0] * x + prm[2], prm[1] * y + prm[3])


@wp.func
def pixel_to_affine(prm: wp.array(dtype=Any), uv: Any):
    return vec2_like(uv[0], (uv[0] - prm[2]) / prm[0], (uv[1] - prm[3]) / prm[1])


@wp.func
def poly_eval(c: Any, n: int, x: Any):
    """sum_{k<n} c[k] x^k, its derivative, and sum |c[k] x^k| (the rounding scale), by Horner."""
    f = type(x)(0.0)
    df = type(x)(0.0)
    scale = type(x)(0.0)
    ax = wp.abs(x)
    for j in range(n):
        k = n - 1 - j
        df = df * x + f
        f = f * x + c[k]
        scale = scale * ax + wp.abs(c[k])
    return f, df, scale


@wp.func
def poly_root_increasing(c: Any, n: int, lo: Any, hi: Any, x0: Any):
    """Root of p(x) = sum_{k<n} c[k] x^k in [lo, hi], p increasing there, p(lo) <= 0 <= p(hi).

    Newton from x0, kept inside a shrinking bracket; stops when the residual or the step reaches
    the working precision. -> (root, iterations).
    """
    eps = machine_eps(x0)
    zero = type(x0)(0.0)
    x = wp.clamp(x0, lo, hi)
    a = lo
    b = hi
    done = bool(False)  # noqa: UP018  (Warp: a loop-carried variable must be declared dynamic)
    iters = int(0)  # noqa: UP018
    f_hi, _d, _s = poly_eval(c, n, hi)
    if f_hi <= zero:  # the root is at the bracket's end (or rounded just past it)
        x = hi
        done = True
    for _it in range(NEWTON_MAX_ITERS):
        if not done:
            f, df, scale = poly_eval(c, n, x)
            if wp.abs(f) <= type(x0)(2.0) * eps * scale:
                done = True
            else:
                if f > zero:
                    b = x
                else:
                    a = x
                # a Newton step that overshoots the bracket goes to the end it overshot (from
                # there a convex or concave p converges without overshooting); bisect if x is
                # that end already
                xn = type(x0)(0.5) * (a + b)
                if df > zero:
                    xn_newton = x - f / df
                    if xn_newton >= a and xn_newton <= b:
                        xn = xn_newton
                    elif xn_newton > b and x != b:
                        xn = b
                    elif xn_newton < a and x != a:
                        xn = a
                step = wp.abs(xn - x)
                x = xn
                iters += 1
                if step <= type(x0)(4.0) * eps * wp.abs(x) or b - a <= type(x0)(4.0) * eps * wp.abs(b):
                    done = True
    return x, iters


@wp.func
def radtan_distort(x: Any, y: Any, k1: Any, k2: Any, p1: Any, p2: Any, k3: Any):
    """OpenCV's radial-tangential distortion of an image-plane point."""
    two = type(x)(2.0)
    r2 = x * x + y * y
    radial = type(x)(1.0) + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + two * p1 * x * y + p2 * (r2 + two * x * x)
    yd = y * radial + p1 * (r2 + two * y * y) + two * p2 * x * y
    return xd, yd


@wp.func
def radtan_undistort(xd: Any, yd: Any, k1: Any, k2: Any, p1: Any, p2: Any, k3: Any, r_max: Any):
    """Invert radtan_distort: the radial part alone in 1-D (bracketed on [0, r_max], where the
    radial factor increases), then 2-D Newton for the tangential terms, iterates kept within r_max.

    -> (x, y, iterations, converged); converged means the residual reached the working
    precision and the solution lies within r_max.
    """
    eps = machine_eps(xd)
    r_lim = r_max * edge_slack(xd)
    zero = type(xd)(0.0)
    one = type(xd)(1.0)
    two = type(xd)(2.0)
    target = one + wp.abs(xd) + wp.abs(yd)
    rd = wp.sqrt(xd * xd + yd * yd)
    x = xd
    y = yd
    iters = int(0)  # noqa: UP018  (Warp: a loop-carried variable must be declared dynamic)
    if rd > zero:
        c = wp.vector(length=POLY_LEN, dtype=type(xd))
        c[1] = one
        c[3] = k1
        c[5] = k2
        c[7] = k3
        # r (1 + k1 r^2 + ...) at r_max: a distorted radius beyond it has no radial solution
        rd_max, _d, _s = poly_eval(c, 8, r_lim)
        c[0] = -wp.min(rd, rd_max)
        r0, iters = poly_root_increasing(c, 8, zero, r_lim, rd)
        x = xd * r0 / rd
        y = yd * r0 / rd
    done = bool(False)  # noqa: UP018
    accept = type(xd)(64.0) * eps * target
    prev_res = type(xd)(wp.inf)
    for _it in range(NEWTON_MAX_ITERS):
        if not done:
            ex, ey = radtan_distort(x, y, k1, k2, p1, p2, k3)
            fx = ex - xd
            fy = ey - yd
            res = wp.max(wp.abs(fx), wp.abs(fy))
            # stop at the working precision, or once acceptable and no longer improving (the
            # rounding floor of float32 may sit above 8 eps)
            if res <= type(xd)(8.0) * eps * target or (res <= accept and res >= prev_res):
                done = True
            else:
                r2 = x * x + y * y
                radial = one + r2 * (k1 + r2 * (k2 + r2 * k3))
                g = two * (k1 + r2 * (two * k2 + type(xd)(3.0) * r2 * k3))  # d radial / d r2, times 2
                jxx = radial + g * x * x + two * p1 * y + type(xd)(6.0) * p2 * x
                jxy = g * x * y + two * p1 * x + two * p2 * y
                jyy = radial + g * y * y + type(xd)(6.0) * p1 * y + two * p2 * x
                det = jxx * jyy - jxy * jxy
                if det == type(xd)(0.0):
                    done = True  # singular Jacobian: the residual test below rejects the point
                else:
                    sx = (jyy * fx - jxy * fy) / det
                    sy = (jxx * fy - jxy * fx) / det
                    x = x - sx
                    y = y - sy
                    r = wp.sqrt(x * x + y * y)
                    if r > r_lim:  # stay on the side of the fold where the model is one-to-one
                        x = x * r_lim / r
                        y = y * r_lim / r
                    iters += 1
                    prev_res = res
                    if wp.max(wp.abs(sx), wp.abs(sy)) <= type(xd)(2.0) * eps * (one + r):
                        done = True
    ex, ey = radtan_distort(x, y, k1, k2, p1, p2, k3)
    res = wp.max(wp.abs(ex - xd), wp.abs(ey - yd))
    ok = res <= accept and wp.sqrt(x * x + y * y) <= r_lim
    return x, y, iters, ok


# ------------------------------------------------------------------------------------ pinhole


@wp.func
def pinhole_project(prm: wp.array(dtype=Any), p: Any):
    if not (p[2] > type(p[0])(0.0)):
        return invalid_pixel(p[0]), wp.length(p), False, 0
    return affine_to_pixel(prm, p[0] / p[2], p[1] / p[2]), wp.length(p), True, 0


@wp.func
def pinhole_unproject(prm: wp.array(dtype=Any), uv: Any):
    m = pixel_to_affine(prm, uv)
    return wp.normalize(vec3_like(uv[0], m[0], m[1], 1.0)), True, 0


# ---------------------------------------------------------------------- radial-tangential


@wp.func
def radtan_project(prm: wp.array(dtype=Any), p: Any):
    d = wp.length(p)
    if not (p[2] > type(p[0])(0.0)):
        return invalid_pixel(p[0]), d, False, 0
    x = p[0] / p[2]
    y = p[1] / p[2]
    if not (wp.sqrt(x * x + y * y) <= prm[9] * edge_slack(x)):
        return invalid_pixel(p[0]), d, False, 0
    xd, yd = radtan_distort(x, y, prm[4], prm[5], prm[6], prm[7], prm[8])
    return affine_to_pixel(prm, xd, yd), d, True, 0


@wp.func
def radtan_unproject(prm: wp.array(dtype=Any), uv: Any):
    m = pixel_to_affine(prm, uv)
    x, y, iters, ok = radtan_undistort(m[0], m[1], prm[4], prm[5], prm[6], prm[7], prm[8], prm[9])
    if not ok:
        return invalid_dir(uv[0]), False, iters
    return wp.normalize(vec3_like(uv[0], x, y, 1.0)), True, iters


# ---------------------------------------------------------------------------- Kannala-Brandt


@wp.func
def kb_project(prm: wp.array(dtype=Any), p: Any):
    d = wp.length(p)
    r = wp.sqrt(p[0] * p[0] + p[1] * p[1])
    theta = wp.atan2(r, p[2])
    if not (d > type(d)(0.0) and theta <= prm[8] * edge_slack(d)):
        return invalid_pixel(d), d, False, 0
    t2 = theta * theta
    theta_d = theta * (type(d)(1.0) + t2 * (prm[4] + t2 * (prm[5] + t2 * (prm[6] + t2 * prm[7]))))
    if r > type(d)(0.0):
        return affine_to_pixel(prm, theta_d * p[0] / r, theta_d * p[1] / r), d, True, 0
    # on the axis: the centre in front; straight behind (theta = pi) any point of the circle
    return affine_to_pixel(prm, theta_d, type(d)(0.0)), d, True, 0


@wp.func
def kb_unproject(prm: wp.array(dtype=Any), uv: Any):
    m = pixel_to_affine(prm, uv)
    theta_d = wp.length(m)
    if not (theta_d <= prm[9] * edge_slack(theta_d)):
        return invalid_dir(theta_d), False, 0
    if theta_d == type(theta_d)(0.0):
        return vec3_like(theta_d, 0.0, 0.0, 1.0), True, 0
    c = wp.vector(length=POLY_LEN, dtype=type(theta_d))
    c[0] = -wp.min(theta_d, prm[9])
    c[1] = type(theta_d)(1.0)
    c[3] = prm[4]
    c[5] = prm[5]
    c[7] = prm[6]
    c[9] = prm[7]
    theta, iters = poly_root_increasing(c, POLY_LEN, type(theta_d)(0.0), prm[8], theta_d)
    s = wp.sin(theta) / theta_d
    return vec3_like(theta_d, s * m[0], s * m[1], wp.cos(theta)), True, iters


# ------------------------------------------------------------------------ unified / MEI


@wp.func
def mei_project(prm: wp.array(dtype=Any), p: Any):
    d = wp.length(p)
    if not (d > type(d)(0.0)):
        return invalid_pixel(d), d, False, 0
    q = p / d
    if not (q[2] >= prm[9] - (edge_slack(d) - type(d)(1.0))):
        return invalid_pixel(d), d, False, 0
    den = q[2] + prm[4]
    xd, yd = radtan_distort(q[0] / den, q[1] / den, prm[5], prm[6], prm[7], prm[8], type(d)(0.0))
    return affine_to_pixel(prm, xd, yd), d, True, 0


@wp.func
def mei_unproject(prm: wp.array(dtype=Any), uv: Any):
    m = pixel_to_affine(prm, uv)
    zero = type(uv[0])(0.0)
    one = type(uv[0])(1.0)
    x, y, iters, ok = radtan_undistort(m[0], m[1], prm[5], prm[6], prm[7], prm[8], zero, prm[10])
    if not ok:
        return invalid_dir(uv[0]), False, iters
    xi = prm[4]
    r2 = x * x + y * y
    # lift onto the unit sphere: the root that keeps the point on the near side of the fold
    a = (xi + wp.sqrt(wp.max(zero, one + (one - xi * xi) * r2))) / (r2 + one)
    return wp.normalize(vec3_like(uv[0], a * x, a * y, a - xi)), True, iters


# ---------------------------------------------------------------------------- double sphere


@wp.func
def ds_project(prm: wp.array(dtype=Any), p: Any):
    d1 = wp.length(p)
    zero = type(d1)(0.0)
    if not (d1 > zero and p[2] >= (prm[6] - (edge_slack(d1) - type(d1)(1.0))) * d1):
        return invalid_pixel(d1), d1, False, 0
    xi = prm[4]
    alpha = prm[5]
    k = xi * d1 + p[2]
    d2 = wp.sqrt(p[0] * p[0] + p[1] * p[1] + k * k)
    den = alpha * d2 + (type(d1)(1.0) - alpha) * k
    if not (den > zero):
        return invalid_pixel(d1), d1, False, 0
    return affine_to_pixel(prm, p[0] / den, p[1] / den), d1, True, 0


@wp.func
def ds_unproject(prm: wp.array(dtype=Any), uv: Any):
    m = pixel_to_affine(prm, uv)
    zero = type(uv[0])(0.0)
    one = type(uv[0])(1.0)
    xi = prm[4]
    alpha = prm[5]
    r2 = m[0] * m[0] + m[1] * m[1]
    s = one - (type(uv[0])(2.0) * alpha - one) * r2
    if not (s >= one - edge_slack(s)):
        return invalid_dir(s), False, 0
    den = alpha * wp.sqrt(wp.max(s, zero)) + one - alpha
    mz = zero  # den = 0 only when alpha = 1 on the rim, where mz -> 0
    if den > zero:
        mz = (one - alpha * alpha * r2) / den
    f = (mz * xi + wp.sqrt(wp.max(zero, mz * mz + (one - xi * xi) * r2))) / (mz * mz + r2)
    dvec = wp.normalize(vec3_like(s, f * m[0], f * m[1], f * mz - xi))
    if not (dvec[2] >= prm[6] - (edge_slack(s) - one)):
        return invalid_dir(s), False, 0
    return dvec, True, 0


# ---------------------------------------------------------------------- OCamCalib (Scaramuzza)


@wp.func
def ocam_to_pixel(prm: wp.array(dtype=Any), row: Any, col: Any):
    """Calibration pixel (row, column) -> normalised (u, v)."""
    one = type(row)(1.0)
    two = type(row)(2.0)
    return vec2_like(row, (two * col + one) / prm[0] - one, (two * row + one) / prm[1] - one)


@wp.func
def ocam_project(prm: wp.array(dtype=Any), p: Any):
    d = wp.length(p)
    zero = type(d)(0.0)
    norm = wp.sqrt(p[0] * p[0] + p[1] * p[1])
    alpha = wp.atan2(norm, p[2])  # angle from the optical axis (OCam's forward is its -z)
    if not (d > zero and alpha <= prm[10] * edge_slack(d)):
        return invalid_pixel(d), d, False, 0
    if norm == zero:
        return ocam_to_pixel(prm, prm[2], prm[3]), d, True, 0
    # exact: the root of rho cos(alpha) + ss(rho) sin(alpha) = |(rho, ss(rho))| sin(phi(rho) - alpha)
    sa = wp.sin(alpha)
    ca = wp.cos(alpha)
    n_ss = int(prm[7])
    c = wp.vector(length=POLY_LEN, dtype=type(d))
    for k in range(n_ss):
        c[k] = prm[OCAM_SS + k] * sa
    c[1] += ca
    # OCamCalib's invpol (a fit of rho against its elevation alpha - pi/2) is the first guess
    t = alpha - type(d)(0.5 * wp.pi)
    rho0 = prm[9] * alpha / prm[10]
    n_inv = int(prm[8])
    if n_inv > 0:
        seed = zero
        for j in range(n_inv):
            seed = seed * t + prm[OCAM_INVPOL + n_inv - 1 - j]
        if seed >= zero and seed <= prm[9]:  # a fit may stray outside its range: then keep the linear guess
            rho0 = seed
    rho, iters = poly_root_increasing(c, wp.max(n_ss, 2), zero, prm[9], rho0)
    # OCam's sensor axes: x along rows (our y), y along columns (our x); then its affine c, d, e
    xs = p[1] / norm * rho
    ys = p[0] / norm * rho
    row = prm[4] * xs + prm[5] * ys + prm[2]
    col = prm[6] * xs + ys + prm[3]
    return ocam_to_pixel(prm, row, col), d, True, iters


@wp.func
def ocam_unproject(prm: wp.array(dtype=Any), uv: Any):
    one = type(uv[0])(1.0)
    half = type(uv[0])(0.5)
    col = ((uv[0] + one) * prm[0] - one) * half - prm[3]
    row = ((uv[1] + one) * prm[1] - one) * half - prm[2]
    inv_det = one / (prm[4] - prm[5] * prm[6])
    xs = inv_det * (row - prm[5] * col)
    ys = inv_det * (-prm[6] * row + prm[4] * col)
    rho = wp.sqrt(xs * xs + ys * ys)
    if not (rho <= prm[9] * edge_slack(rho)):
        return invalid_dir(rho), False, 0
    f = type(rho)(0.0)
    n_ss = int(prm[7])
    for j in range(n_ss):
        f = f * rho + prm[OCAM_SS + n_ss - 1 - j]
    return wp.normalize(vec3_like(rho, ys, xs, -f)), True, 0


# ---------------------------------------------------------------------------------------- ERP


@wp.func
def erp_project(prm: wp.array(dtype=Any), p: Any):
    r = wp.length(p)
    if not (r > type(p[0])(0.0)):
        return invalid_pixel(r), r, False, 0
    return erp_dir_to_uv(p), r, True, 0


@wp.func
def erp_unproject(prm: wp.array(dtype=Any), uv: Any):
    if not (wp.abs(uv[1]) <= type(uv[0])(1.0)):
        return invalid_dir(uv[0]), False, 0
    return erp_uv_to_dir(uv), True, 0


# ----------------------------------------------------------------------------------- dispatch


@wp.func
def camera_project_iters(model: int, prm: wp.array(dtype=Any), p: Any):
    """camera_project, plus the number of Newton iterations taken (0 for closed forms)."""
    if not wp.isfinite(p):
        return invalid_pixel(p[0]), wp.length(p), False, 0
    if model == MODEL_PINHOLE:
        return pinhole_project(prm, p)
    if model == MODEL_RADTAN:
        return radtan_project(prm, p)
    if model == MODEL_KB:
        return kb_project(prm, p)
    if model == MODEL_MEI:
        return mei_project(prm, p)
    if model == MODEL_DS:
        return ds_project(prm, p)
    if model == MODEL_OCAM:
        return ocam_project(prm, p)
    if model == MODEL_ERP:
        return erp_project(prm, p)
    return invalid_pixel(p[0]), wp.length(p), False, 0


@wp.func
def camera_unproject_iters(model: int, prm: wp.array(dtype=Any), uv: Any):
    """camera_unproject, plus the number of Newton iterations taken (0 for closed forms)."""
    if not wp.isfinite(uv):
        return invalid_dir(uv[0]), False, 0
    if model == MODEL_PINHOLE:
        return pinhole_unproject(prm, uv)
    if model == MODEL_RADTAN:
        return radtan_unproject(prm, uv)
    if model == MODEL_KB:
        return kb_unproject(prm, uv)
    if model == MODEL_MEI:
        return mei_unproject(prm, uv)
    if model == MODEL_DS:
        return ds_unproject(prm, uv)
    if model == MODEL_OCAM:
        return ocam_unproject(prm, uv)
    if model == MODEL_ERP:
        return erp_unproject(prm, uv)
    return invalid_dir(uv[0]), False, 0


@wp.func
def camera_project(model: int, prm: wp.array(dtype=Any), p: Any):
    """Point (vec3, camera frame) -> (normalised pixel vec2, distance |p|, valid)."""
    uv, d, ok, _iters = camera_project_iters(model, prm, p)
    return uv, d, ok


@wp.func
def camera_unproject(model: int, prm: wp.array(dtype=Any), uv: Any):
    """Normalised pixel (vec2) -> (unit direction vec3, valid)."""
    d, ok, _iters = camera_unproject_iters(model, prm, uv)
    return d, ok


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
    iterations: wp.array(dtype=wp.int32),
):
    """points (B * points_per_camera,) vec3; camera row i // points_per_camera of prm (B, NUM_PARAMS)."""
    i = wp.tid()
    b = wp.min(i // points_per_camera, prm.shape[0] - 1)  # a short prm must not read out of bounds
    uv, d, ok, it = camera_project_iters(model, prm[b], points[i])
    pixels[i] = uv
    distance[i] = d
    valid[i] = ok
    iterations[i] = it


@wp.kernel
def unproject_kernel(
    model: int,
    prm: wp.array2d(dtype=Any),
    points_per_camera: int,
    pixels: wp.array(dtype=Any),
    # outputs
    dirs: wp.array(dtype=Any),
    valid: wp.array(dtype=wp.bool),
    iterations: wp.array(dtype=wp.int32),
):
    """pixels (B * points_per_camera,) vec2 -> unit dirs vec3; row i // points_per_camera."""
    i = wp.tid()
    b = wp.min(i // points_per_camera, prm.shape[0] - 1)
    d, ok, it = camera_unproject_iters(model, prm[b], pixels[i])
    dirs[i] = d
    valid[i] = ok
    iterations[i] = it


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
