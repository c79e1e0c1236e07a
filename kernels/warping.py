"""Warping an image from one camera model into another with a rotation (paper Eq. 1).

For each destination pixel: unproject through the destination camera (or take a cube texel's
direction), rotate into the source camera with `dst_to_src`, project with the source camera and
sample there (plain images border-clamped, ERP wrapping, cube seamless). Where the ray leaves the
source's field of view or image, the output is NaN and `valid` False. Forward and a hand-written
backward (scatter to the source image). One thread per destination pixel, channel loop inside.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from . import sampling as smp
from . import spherical as sph
from .cameras import MODEL_ERP, camera_project, camera_unproject

wp.set_module_options({"enable_backward": False})  # backward kernels are written by hand

# Model id standing for a cube map, which is not in the camera dispatch (its geometry is
# kernels/spherical.py). Layout of a cube image: planes b * 6 + face.
MODEL_CUBE = wp.constant(-1)


@wp.func
def _widen(v: wp.vec4i):
    return smp.vec8i(v[0], v[1], v[2], v[3], 0, 0, 0, 0)


@wp.func
def _widen_w(v: Any):
    z = type(v[0])(0.0)
    return smp.vec8_like(v[0], v[0], v[1], v[2], v[3], z, z, z, z)


@wp.func
def dst_ray(model: int, prm: wp.array(dtype=Any), face: int, i: int, j: int, h: int, w: int, s: Any):
    """Destination pixel (row i, column j) -> (unit direction, valid)."""
    if model == MODEL_CUBE:
        return wp.normalize(sph.cube_texel_to_dir(face, j, i, w, s)), True
    one = type(s)(1.0)
    two = type(s)(2.0)
    uv = sph.vec2_like(s, (two * type(s)(j) + one) / type(s)(w) - one, (two * type(s)(i) + one) / type(s)(h) - one)
    return camera_unproject(model, prm, uv)


@wp.func
def src_taps(model: int, prm: wp.array(dtype=Any), p: Any, h: int, w: int, nearest: int):
    """Direction in the source camera -> (ok, count, faces, xs, ys, weights) of its texels.

    `faces` are cube faces for a cube source and 0 otherwise.
    """
    if model == MODEL_CUBE:
        return smp.cube_taps(p, w, nearest)
    uv, dist, ok = camera_project(model, prm, p)
    z8 = smp.vec8i(0, 0, 0, 0, 0, 0, 0, 0)
    if model == MODEL_ERP:
        ok_e, count_e, xs_e, ys_e, w_e = smp.erp_taps(uv, w, h, nearest)
        return ok and ok_e, count_e, z8, _widen(xs_e), _widen(ys_e), _widen_w(w_e)
    one = type(p[0])(1.0)
    inside = wp.abs(uv[0]) <= one and wp.abs(uv[1]) <= one  # NaN (invalid) fails too
    ok_i, count_i, xs_i, ys_i, w_i = smp.image_taps(uv, w, h, nearest)
    return ok and inside and ok_i, count_i, z8, _widen(xs_i), _widen(ys_i), _widen_w(w_i)


@wp.func
def warp_taps(
    src_model: int,
    src_prm: wp.array2d(dtype=Any),
    src_size: wp.vec2i,
    dst_model: int,
    dst_prm: wp.array2d(dtype=Any),
    dst_to_src: wp.array(dtype=Any),
    plane: int,
    i: int,
    j: int,
    dst_size: wp.vec2i,
    nearest: int,
):
    """Destination texel (plane, i, j) of sample b = plane // (6 or 1), through row b of the
    parameters and rotations; sizes are (H, W) -> (ok, count, source planes, xs, ys, weights)."""
    nf = 1
    if dst_model == MODEL_CUBE:
        nf = 6
    b = plane // nf
    rot = dst_to_src[b]
    d, ok_d = dst_ray(dst_model, dst_prm[b], plane % nf, i, j, dst_size[0], dst_size[1], rot[0, 0])
    ok, count, fs, xs, ys, wts = src_taps(src_model, src_prm[b], rot * d, src_size[0], src_size[1], nearest)
    base = b
    if src_model == MODEL_CUBE:
        base = b * 6
    planes = fs + smp.vec8i(base, base, base, base, base, base, base, base)
    return ok and ok_d, count, planes, xs, ys, wts


@wp.kernel
def warp_image_fwd(
    src: wp.array4d(dtype=Any),
    src_model: int,
    src_prm: wp.array2d(dtype=Any),
    dst_model: int,
    dst_prm: wp.array2d(dtype=Any),
    dst_to_src: wp.array(dtype=Any),
    nearest: int,
    row0: int,
    # outputs
    out: wp.array4d(dtype=Any),
    valid: wp.array3d(dtype=wp.bool),
):
    """src (B or B*6, C, H, W), dst_to_src (B,) mat33 -> out (B or B*6, C, H', W'), valid (.., H', W').
    A launch covers destination rows row0 .. row0 + dim[1] - 1 (the op splits the rows over CPU
    threads; one launch from row 0 on CUDA)."""
    q, i, j = wp.tid()
    i = row0 + i
    src_size = wp.vec2i(src.shape[2], src.shape[3])
    dst_size = wp.vec2i(out.shape[2], out.shape[3])
    ok, count, planes, xs, ys, wts = warp_taps(
        src_model, src_prm, src_size, dst_model, dst_prm, dst_to_src, q, i, j, dst_size, nearest
    )
    valid[q, i, j] = ok
    for c in range(out.shape[1]):
        out[q, c, i, j] = smp.gather_taps(src, 0, planes, xs, ys, wts, count, ok, c)


@wp.kernel
def warp_image_bwd(
    grad_out: wp.array4d(dtype=Any),
    src_model: int,
    src_prm: wp.array2d(dtype=Any),
    dst_model: int,
    dst_prm: wp.array2d(dtype=Any),
    dst_to_src: wp.array(dtype=Any),
    nearest: int,
    # outputs
    grad_src: wp.array4d(dtype=Any),
):
    q, i, j = wp.tid()
    src_size = wp.vec2i(grad_src.shape[2], grad_src.shape[3])
    dst_size = wp.vec2i(grad_out.shape[2], grad_out.shape[3])
    ok, count, planes, xs, ys, wts = warp_taps(
        src_model, src_prm, src_size, dst_model, dst_prm, dst_to_src, q, i, j, dst_size, nearest
    )
    if ok:
        for c in range(grad_out.shape[1]):
            smp.scatter_taps(grad_src, 0, planes, xs, ys, wts, count, c, grad_out[q, c, i, j])


for _s, _m in ((wp.float32, wp.mat33f), (wp.float64, wp.mat33d)):
    _a2 = wp.array2d(dtype=_s)
    _a4 = wp.array4d(dtype=_s)
    _r = wp.array(dtype=_m)
    wp.overload(warp_image_fwd, {"src": _a4, "src_prm": _a2, "dst_prm": _a2, "dst_to_src": _r, "out": _a4})
    wp.overload(warp_image_bwd, {"grad_out": _a4, "src_prm": _a2, "dst_prm": _a2, "dst_to_src": _r, "grad_src": _a4})
