"""Sampling kernels of the two canonical representations: cube map at directions, ERP at (u, v).

Bilinear and nearest, forward and a hand-written backward (atomic scatter to the map). The tap
geometry lives in `cube_taps` / `erp_taps` so the forward, the backward and the warping kernels
resolve texels in exactly one way. Seams come from kernels/spherical.py (`cube_tap`,
`erp_wrap_texel`). Layouts: cube `(B*6, C, W, W)`, ERP `(B, C, H, W)`, dirs/uv `(B, N)` vectors,
output `(B, C, N)`. One thread per (b, n) with the channel loop inside (CPU kernels are serial).
"""

from __future__ import annotations

from typing import Any

import warp as wp

from . import spherical as sph

# The generated adjoints are never used (backward kernels are written by hand); skipping them
# halves compile time.
wp.set_module_options({"enable_backward": False})

vec8i = wp.types.vector(length=8, dtype=wp.int32)

# Up to 8 texels per cube sample: 4 bilinear taps, each resolved into 2 texels whose mean is its
# value (the same texel twice except past a corner, see spherical.cube_tap).
CUBE_TEXELS = wp.constant(8)
ERP_TEXELS = wp.constant(4)


@wp.func
def vec8_like(s: Any, a: Any, b: Any, c: Any, d: Any, e: Any, f: Any, g: Any, h: Any):
    return wp.vector(
        type(s)(a),
        type(s)(b),
        type(s)(c),
        type(s)(d),
        type(s)(e),
        type(s)(f),
        type(s)(g),
        type(s)(h),
        length=8,
        dtype=type(s),
    )


@wp.func
def vec4_like(s: Any, a: Any, b: Any, c: Any, d: Any):
    return wp.vector(type(s)(a), type(s)(b), type(s)(c), type(s)(d), length=4, dtype=type(s))


@wp.func
def bilinear_position(u: Any, v: Any, w: int, h: int):
    """Normalised (u, v) in [-1, 1] of a w x h grid -> (x0, y0, ax, ay): its first bilinear tap
    (x0, y0) and the fractions of the way to (x0 + 1, y0 + 1)."""
    half = type(u)(0.5)
    one = type(u)(1.0)
    px = (u + one) * half * type(u)(w) - half
    py = (v + one) * half * type(u)(h) - half
    x0 = int(wp.floor(px))
    y0 = int(wp.floor(py))
    return x0, y0, px - type(u)(x0), py - type(u)(y0)


@wp.func
def bilinear_weights(ax: Any, ay: Any):
    """The weights of taps (x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1) at fractions (ax, ay)."""
    one = type(ax)(1.0)
    return vec4_like(ax, (one - ax) * (one - ay), ax * (one - ay), (one - ax) * ay, ax * ay)


@wp.func
def cube_taps(d: Any, w: int, nearest: int):
    """Direction -> (ok, count, faces, xs, ys, weights) of the texels a cube sample reads.

    `weights` sum to 1 over the first `count` entries; `ok` is False for a zero or non-finite
    direction. Texel centres sit at normalised face coordinates (2x+1)/W - 1.
    """
    s = d[0]
    zero = type(s)(0.0)
    half = type(s)(0.5)
    one = type(s)(1.0)
    r = wp.length(d)
    z8 = vec8i(0, 0, 0, 0, 0, 0, 0, 0)
    if not (r > zero and wp.isfinite(r)):
        return False, 0, z8, z8, z8, vec8_like(s, 0, 0, 0, 0, 0, 0, 0, 0)
    face, ab = sph.cube_dir_to_face_uv(d)
    if nearest != 0:
        x, y = sph.cube_nearest_texel(face, ab, w)
        fs = vec8i(face, 0, 0, 0, 0, 0, 0, 0)
        return (
            True,
            1,
            fs,
            vec8i(x, 0, 0, 0, 0, 0, 0, 0),
            vec8i(y, 0, 0, 0, 0, 0, 0, 0),
            vec8_like(s, 1, 0, 0, 0, 0, 0, 0, 0),
        )
    x0, y0, ax, ay = bilinear_position(ab[0], ab[1], w, w)
    fa, xa, ya, fb, xb, yb = sph.cube_tap(face, x0, y0, w, s)
    fc, xc, yc, fd, xd, yd = sph.cube_tap(face, x0 + 1, y0, w, s)
    fe, xe, ye, ff, xf, yf = sph.cube_tap(face, x0, y0 + 1, w, s)
    fg, xg, yg, fh, xh, yh = sph.cube_tap(face, x0 + 1, y0 + 1, w, s)
    w00 = half * (one - ax) * (one - ay)
    w10 = half * ax * (one - ay)
    w01 = half * (one - ax) * ay
    w11 = half * ax * ay
    return (
        True,
        8,
        vec8i(fa, fb, fc, fd, fe, ff, fg, fh),
        vec8i(xa, xb, xc, xd, xe, xf, xg, xh),
        vec8i(ya, yb, yc, yd, ye, yf, yg, yh),
        vec8_like(s, w00, w00, w10, w10, w01, w01, w11, w11),
    )


@wp.func
def erp_taps(uv: Any, w: int, h: int, nearest: int):
    """Normalised ERP (u, v) -> (ok, count, xs, ys, weights) of the texels an ERP sample reads.

    u wraps with period 2; a v past a pole continues over it (v -> +-2 - v, u -> u + 1), so any
    finite (u, v) is a point of the sphere. `ok` is False for non-finite input.
    """
    s = uv[0]
    half = type(s)(0.5)
    one = type(s)(1.0)
    two = type(s)(2.0)
    z4 = wp.vec4i(0, 0, 0, 0)
    if not (wp.isfinite(uv[0]) and wp.isfinite(uv[1])):
        return False, 0, z4, z4, vec4_like(s, 0, 0, 0, 0)
    u = uv[0]
    v = uv[1]
    if v > one:
        v = two - v
        u = u + one
    elif v < -one:
        v = -two - v
        u = u + one
    v = wp.clamp(v, -one, one)
    u = u - two * wp.floor((u + one) * half)  # into [-1, 1)
    ww = type(s)(w)
    hh = type(s)(h)
    if nearest != 0:
        xn, yn = sph.erp_wrap_texel(int(wp.floor((u + one) * half * ww)), 0, w, h)
        yn = wp.clamp(int(wp.floor((v + one) * half * hh)), 0, h - 1)
        return True, 1, wp.vec4i(xn, 0, 0, 0), wp.vec4i(yn, 0, 0, 0), vec4_like(s, 1, 0, 0, 0)
    x0, y0, ax, ay = bilinear_position(u, v, w, h)
    xa, ya = sph.erp_wrap_texel(x0, y0, w, h)
    xb, yb = sph.erp_wrap_texel(x0 + 1, y0, w, h)
    xc, yc = sph.erp_wrap_texel(x0, y0 + 1, w, h)
    xd, yd = sph.erp_wrap_texel(x0 + 1, y0 + 1, w, h)
    return True, 4, wp.vec4i(xa, xb, xc, xd), wp.vec4i(ya, yb, yc, yd), bilinear_weights(ax, ay)


@wp.func
def image_taps(uv: Any, w: int, h: int, nearest: int):
    """Normalised pixel (u, v) of a plain image -> (ok, count, xs, ys, weights), border-clamped.

    Taps past the image border read the border texel (grid_sample's padding_mode="border");
    whether (u, v) lies inside the image at all is the caller's decision.
    """
    s = uv[0]
    half = type(s)(0.5)
    one = type(s)(1.0)
    z4 = wp.vec4i(0, 0, 0, 0)
    if not (wp.isfinite(uv[0]) and wp.isfinite(uv[1])):
        return False, 0, z4, z4, vec4_like(s, 0, 0, 0, 0)
    ww = type(s)(w)
    hh = type(s)(h)
    u = wp.clamp(uv[0], -one, one)  # keeps the float -> int conversion in range
    v = wp.clamp(uv[1], -one, one)
    if nearest != 0:
        xn = wp.clamp(int(wp.floor((u + one) * half * ww)), 0, w - 1)
        yn = wp.clamp(int(wp.floor((v + one) * half * hh)), 0, h - 1)
        return True, 1, wp.vec4i(xn, 0, 0, 0), wp.vec4i(yn, 0, 0, 0), vec4_like(s, 1, 0, 0, 0)
    x0, y0, ax, ay = bilinear_position(u, v, w, h)
    xa = wp.clamp(x0, 0, w - 1)
    xb = wp.clamp(x0 + 1, 0, w - 1)
    ya = wp.clamp(y0, 0, h - 1)
    yb = wp.clamp(y0 + 1, 0, h - 1)
    return True, 4, wp.vec4i(xa, xb, xa, xb), wp.vec4i(ya, ya, yb, yb), bilinear_weights(ax, ay)


# ------------------------------------------------------------------------------------ kernels


@wp.func
def gather_taps(
    grid: wp.array4d(dtype=Any), base: int, fs: Any, xs: Any, ys: Any, wts: Any, count: int, ok: bool, c: int
):
    """Channel c of a sample from its taps: sum_k wts[k] * grid[base + fs[k], c, ys[k], xs[k]];
    NaN where the sample is not `ok`. A tap of zero weight is skipped, so that a NaN neighbour
    does not poison the sample."""
    zero = type(wts[0])(0.0)
    if not ok:
        return type(zero)(wp.nan)
    acc = zero
    for k in range(count):
        if wts[k] != zero:
            acc += wts[k] * grid[base + fs[k], c, ys[k], xs[k]]
    return acc


@wp.func
def scatter_taps(
    grad: wp.array4d(dtype=Any), base: int, fs: Any, xs: Any, ys: Any, wts: Any, count: int, c: int, g: Any
):
    """The adjoint of `gather_taps` for one channel: adds wts[k] * g into each tap's texel."""
    for k in range(count):
        wp.atomic_add(grad, base + fs[k], c, ys[k], xs[k], wts[k] * g)


@wp.func
def cube_sample_taps(b: int, d: Any, w: int, h: int, nearest: int):
    """`cube_taps` of sample b's direction d in a (B*6, C, W, W) map -> (ok, count, sample b's
    first plane, faces, xs, ys, weights); h (= W) is not used."""
    ok, count, fs, xs, ys, wts = cube_taps(d, w, nearest)
    return ok, count, b * 6, fs, xs, ys, wts


@wp.func
def erp_sample_taps(b: int, uv: Any, w: int, h: int, nearest: int):
    """`erp_taps` of sample b's (u, v) in a (B, C, H, W) map -> (ok, count, sample b's plane,
    faces (all 0), xs, ys, weights)."""
    ok, count, xs, ys, wts = erp_taps(uv, w, h, nearest)
    return ok, count, b, wp.vec4i(0, 0, 0, 0), xs, ys, wts


def _sampling_kernels(taps: wp.Function) -> tuple[wp.Kernel, wp.Kernel]:
    """(forward, backward) sampling kernels of the representation whose `taps` (`cube_sample_taps`
    or `erp_sample_taps`) resolve a sample's coordinates into texels; one thread per (b, n).

    forward(grid (planes, C, H, W), coords (B, N), nearest, out (B, C, N));
    backward(grad_out (B, C, N), coords (B, N), nearest, grad (planes, C, H, W), accumulated into).
    """

    @wp.kernel(module="unique", enable_backward=False)
    def forward(
        grid: wp.array4d(dtype=Any),
        coords: wp.array2d(dtype=Any),
        nearest: int,
        # outputs
        out: wp.array3d(dtype=Any),
    ):
        b, n = wp.tid()
        ok, count, base, fs, xs, ys, wts = taps(b, coords[b, n], grid.shape[3], grid.shape[2], nearest)
        for c in range(grid.shape[1]):
            out[b, c, n] = gather_taps(grid, base, fs, xs, ys, wts, count, ok, c)

    @wp.kernel(module="unique", enable_backward=False)
    def backward(
        grad_out: wp.array3d(dtype=Any),
        coords: wp.array2d(dtype=Any),
        nearest: int,
        # outputs
        grad: wp.array4d(dtype=Any),
    ):
        b, n = wp.tid()
        ok, count, base, fs, xs, ys, wts = taps(b, coords[b, n], grad.shape[3], grad.shape[2], nearest)
        if ok:
            for c in range(grad_out.shape[1]):
                scatter_taps(grad, base, fs, xs, ys, wts, count, c, grad_out[b, c, n])

    return forward, backward


# cube: (B*6, C, W, W) maps at (B, N) vec3 directions; ERP: (B, C, H, W) maps at (B, N) vec2 (u, v)
sample_cube_fwd, sample_cube_bwd = _sampling_kernels(cube_sample_taps)
sample_erp_fwd, sample_erp_bwd = _sampling_kernels(erp_sample_taps)

for _s, _v2, _v3 in ((wp.float32, wp.vec2f, wp.vec3f), (wp.float64, wp.vec2d, wp.vec3d)):
    _a3 = wp.array3d(dtype=_s)
    _a4 = wp.array4d(dtype=_s)
    for _fwd, _bwd, _coords in ((sample_cube_fwd, sample_cube_bwd, _v3), (sample_erp_fwd, sample_erp_bwd, _v2)):
        wp.overload(_fwd, {"grid": _a4, "coords": wp.array2d(dtype=_coords), "out": _a3})
        wp.overload(_bwd, {"grad_out": _a3, "coords": wp.array2d(dtype=_coords), "grad": _a4})
