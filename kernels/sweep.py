"""Fused sphere-sweep cost-volume kernels (paper Sec. 3.3-3.4): forward and hand-written backward.

One thread per (sample, face, hypothesis, reference pixel): it lifts the pixel to the
hypothesis, projects the point into every source's canonical grid (ERP or cube map, the
direction math of `spherical.py`), samples the source features bilinearly and seamlessly, and
fuses them with the reference feature, channel by channel in registers. The warped
(B, V, C, D, ...) volume never exists; the output is the only large write.

Layouts (the torch glue in fova_warp/ops/sweep.py flattens into these, F = 1 for ERP, 6 for cube,
Pf = pixels per face, row-major (y, x)):
  ref (B*F, C, Pf), src (B*V*F, C, Pf), src_valid (B*V*F, Pf) uint8, rot (B*V,) mat33,
  trans (B*V,) vec3, distances (B, F, D, Pf) (any strides), out (B*Vout*F, G, D, Pf),
  valid (B*Vout*F, D, Pf) uint8, with Vout = V when per_view else 1.
Features may be float16, float32 or float64; geometry and accumulation run in float32 (float64
for float64 features, so the tests can gradcheck the real kernels). The generic and pixel kernels
take a `start` thread, so that the op can run one sweep as several CPU launches in parallel.

Those are the generic kernels (CPU and CUDA, any shape). Further down: the gwc pixel kernels (a
thread per pixel looping over the hypotheses, a channel loop per distinct source texel,
`pixel_kernels`; the CPU's choice), and for CUDA the cooperative kernels (a warp per pixel,
channels-last, `coop_kernels`) and the texel-correlation forward (gwc with G = 8,
`texel_forward`); fova_warp/ops/sweep.py picks among them.
"""

from __future__ import annotations

import functools
from typing import Any

import warp as wp

from . import spherical as sph

# Backward passes are hand-written scatter kernels (faster than generated adjoints, and free of
# Warp's dynamic-loop adjoint caveats), so no adjoint code is generated for this module.
wp.set_module_options({"enable_backward": False})

vec8i = wp.types.vector(length=8, dtype=wp.int32)

# A point closer than this to a source's centre has no direction there: that source does not see it.
MIN_SOURCE_RANGE = wp.constant(1.0e-6)


@wp.func
def ref_ray(cube: int, face: int, x: int, y: int, width: int, height: int, s: Any):
    """Unit direction through the centre of reference texel (x, y) of `face` (ERP: face 0)."""
    if cube != 0:
        return wp.normalize(sph.cube_texel_to_dir(face, x, y, width, s))
    one = type(s)(1.0)
    two = type(s)(2.0)
    u = (two * type(s)(x) + one) / type(s)(width) - one
    v = (two * type(s)(y) + one) / type(s)(height) - one
    return sph.erp_uv_to_dir(sph.vec2_like(s, u, v))


@wp.func
def source_taps(cube: int, q: Any, width: int, height: int):
    """Bilinear taps of source-frame point q (non-zero) in a width x height ERP or cube grid.

    Returns (faces, texels, weights, corner): tap k in 0..3 is (x0 + k % 2, y0 + k // 2) with
    weight weights[k]; its value is the mean of texels k and k + 4 (the same texel except where a
    cube tap falls past a face corner), `corner` says whether any tap needs both.
    """
    s = q[0]
    zero = type(s)(0.0)
    one = type(s)(1.0)
    half = type(s)(0.5)
    face = int(0)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    px = zero
    py = zero
    if cube != 0:
        f, ab = sph.cube_dir_to_face_uv(q)
        face = f
        hi = type(s)(width) - half
        px = wp.clamp((ab[0] + one) * half * type(s)(width) - half, -half, hi)
        py = wp.clamp((ab[1] + one) * half * type(s)(width) - half, -half, hi)
    else:
        uv = sph.erp_dir_to_uv(q)
        px = wp.clamp((uv[0] + one) * half * type(s)(width) - half, -half, type(s)(width) - half)
        py = wp.clamp((uv[1] + one) * half * type(s)(height) - half, -half, type(s)(height) - half)
    fx = wp.floor(px)
    fy = wp.floor(py)
    x0 = int(fx)
    y0 = int(fy)
    ax = px - fx
    ay = py - fy
    weights = wp.vector((one - ax) * (one - ay), ax * (one - ay), (one - ax) * ay, ax * ay, length=4, dtype=type(s))
    faces = vec8i()
    texels = vec8i()
    corner = bool(False)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    for k in range(4):
        tx = x0 + k % 2
        ty = y0 + k / 2
        if cube != 0:
            f1, x1, y1, f2, x2, y2 = sph.cube_tap(face, tx, ty, width, s)
            faces[k] = f1
            texels[k] = y1 * width + x1
            faces[k + 4] = f2
            texels[k + 4] = y2 * width + x2
            if f1 != f2 or x1 != x2 or y1 != y2:
                corner = True
        else:
            xx, yy = sph.erp_wrap_texel(tx, ty, width, height)
            faces[k] = 0
            texels[k] = yy * width + xx
            faces[k + 4] = 0
            texels[k + 4] = yy * width + xx
    return faces, texels, weights, corner


@wp.func
def view_taps(
    cube: int,
    rot: Any,
    trans: Any,
    point: Any,
    width: int,
    height: int,
    src_valid: wp.array2d(dtype=wp.uint8),
    row: int,
    has_valid: int,
):
    """Project `point` into one source; -> (seen, faces, texels, weights, corner)."""
    q = rot * point + trans
    r = wp.length(q)
    # A non-finite point (a bad pose or distance, which the op rejects after queuing the CUDA
    # kernels) is unseen too: its taps must stay on the grid whatever a compiler makes of NaN.
    seen = r > type(point[0])(MIN_SOURCE_RANGE) and wp.isfinite(r)
    if not seen:
        # Any direction keeps the tap arithmetic finite; the taps are never read.
        q = sph.vec3_like(point[0], 0.0, 0.0, 1.0)
    faces, texels, weights, corner = source_taps(cube, q, width, height)
    if has_valid != 0 and seen:
        for k in range(8):
            if src_valid[row + faces[k], texels[k]] == wp.uint8(0):
                seen = False
    return seen, faces, texels, weights, corner


@wp.func
def tap_sample(src: wp.array3d(dtype=Any), row: int, c: int, faces: vec8i, texels: vec8i, w: Any, corner: bool):
    """Bilinear value of channel c of the source whose first face row is `row`."""
    s = w[0]
    v = (
        w[0] * type(s)(src[row + faces[0], c, texels[0]])
        + w[1] * type(s)(src[row + faces[1], c, texels[1]])
        + w[2] * type(s)(src[row + faces[2], c, texels[2]])
        + w[3] * type(s)(src[row + faces[3], c, texels[3]])
    )
    if corner:
        v2 = (
            w[0] * type(s)(src[row + faces[4], c, texels[4]])
            + w[1] * type(s)(src[row + faces[5], c, texels[5]])
            + w[2] * type(s)(src[row + faces[6], c, texels[6]])
            + w[3] * type(s)(src[row + faces[7], c, texels[7]])
        )
        v = (v + v2) * type(s)(0.5)
    return v


@wp.func
def tap_scatter(
    grad: wp.array3d(dtype=Any),
    row: int,
    c: int,
    faces: vec8i,
    texels: vec8i,
    w: Any,
    corner: bool,
    g: Any,
):
    """Adjoint of `tap_sample`: add g * d(sample)/d(texel) into `grad`."""
    if corner:
        h = g * type(g)(0.5)
        for k in range(8):
            wp.atomic_add(grad, row + faces[k], c, texels[k], h * w[k % 4])
    else:
        for k in range(4):
            wp.atomic_add(grad, row + faces[k], c, texels[k], g * w[k])


@wp.func
def count_seen(
    cube: int,
    rot: wp.array(dtype=Any),
    trans: wp.array(dtype=Any),
    point: Any,
    width: int,
    height: int,
    src_valid: wp.array2d(dtype=wp.uint8),
    b: int,
    num_views: int,
    num_faces: int,
    has_valid: int,
):
    n = int(0)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    for v in range(num_views):
        bv = b * num_views + v
        seen, faces, texels, w, corner = view_taps(
            cube, rot[bv], trans[bv], point, width, height, src_valid, bv * num_faces, has_valid
        )
        if seen:
            n += 1
    return n


@wp.func
def unflatten(i: int, npix: int, num_d: int, num_faces: int):
    """Thread index -> (b, f, d, p); pixels vary fastest so a warp reads neighbouring texels."""
    p = i % npix
    r = i / npix
    d = r % num_d
    r = r / num_d
    return r / num_faces, r % num_faces, d, p


@wp.func
def culled(ref_faces: wp.array(dtype=wp.uint8), has_faces: int, rrow: int):
    """Whether the reference face of this row is skipped (cube face culling)."""
    if has_faces == 0:
        return False
    return ref_faces[rrow] == wp.uint8(0)


@wp.func
def write_culled(
    out: wp.array4d(dtype=Any), valid: wp.array3d(dtype=wp.uint8), b: int, f: int, d: int, p: int, num_views: int,
    num_faces: int, per_view: int,
):  # fmt: skip
    """A culled face's output: zero and unseen, for every output row of this (b, f)."""
    rows = 1
    if per_view != 0:
        rows = num_views
    for v in range(rows):
        orow = b * num_faces + f
        if per_view != 0:
            orow = (b * num_views + v) * num_faces + f
        valid[orow, d, p] = wp.uint8(0)
        for g in range(out.shape[1]):
            out[orow, g, d, p] = out.dtype(0.0)


# ------------------------------------------------------------------------------------ forward


@wp.kernel
def sweep_gwc_fwd(
    ref: wp.array3d(dtype=Any),
    src: wp.array3d(dtype=Any),
    src_valid: wp.array2d(dtype=wp.uint8),
    rot: wp.array(dtype=Any),
    trans: wp.array(dtype=Any),
    distances: wp.array4d(dtype=Any),
    cube: int,
    width: int,
    height: int,
    num_views: int,
    groups: int,
    per_view: int,
    has_valid: int,
    ref_faces: wp.array(dtype=wp.uint8),
    has_faces: int,
    start: int,
    # outputs
    out: wp.array4d(dtype=Any),
    valid: wp.array3d(dtype=wp.uint8),
):
    """Group-wise correlation: mean over each group's channels of ref * sampled source.

    A launch covers threads start .. start + dim - 1 of the whole sweep (the op splits one
    sweep into several CPU launches that run in parallel; one launch on CUDA)."""
    num_faces = 1
    if cube != 0:
        num_faces = 6
    b, f, d, p = unflatten(start + wp.tid(), ref.shape[2], distances.shape[2], num_faces)
    if culled(ref_faces, has_faces, b * num_faces + f):
        write_culled(out, valid, b, f, d, p, num_views, num_faces, per_view)
        return
    dist = distances[b, f, d, p]
    point = ref_ray(cube, f, p % width, p / width, width, height, dist) * dist
    rrow = b * num_faces + f
    cg = ref.shape[1] / groups
    zero = type(dist)(0.0)
    scale = type(dist)(1.0) / type(dist)(cg)
    n = 1
    if per_view == 0 and num_views > 1:  # one source: its own `seen` is the count (no second projection)
        n = count_seen(cube, rot, trans, point, width, height, src_valid, b, num_views, num_faces, has_valid)
        if n > 0:
            scale = scale / type(dist)(n)
    first = bool(True)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    for v in range(num_views):
        bv = b * num_views + v
        srow = bv * num_faces
        seen, faces, texels, w, corner = view_taps(
            cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
        )
        if num_views == 1:
            n = wp.where(seen, 1, 0)
        orow = rrow
        if per_view != 0:
            orow = srow + f
            valid[orow, d, p] = wp.where(seen, wp.uint8(1), wp.uint8(0))
        if seen or per_view != 0:
            for g in range(groups):
                acc = zero
                if seen:
                    for k in range(cg):
                        c = g * cg + k
                        acc += type(dist)(ref[rrow, c, p]) * tap_sample(src, srow, c, faces, texels, w, corner)
                acc = acc * scale
                if first or per_view != 0:
                    out[orow, g, d, p] = out.dtype(acc)
                else:
                    out[orow, g, d, p] = out.dtype(type(dist)(out[orow, g, d, p]) + acc)
            first = False
    if per_view == 0:
        valid[rrow, d, p] = wp.where(n > 0, wp.uint8(1), wp.uint8(0))
        if n == 0:
            for g in range(groups):
                out[rrow, g, d, p] = out.dtype(zero)


@wp.kernel
def sweep_variance_fwd(
    ref: wp.array3d(dtype=Any),
    src: wp.array3d(dtype=Any),
    src_valid: wp.array2d(dtype=wp.uint8),
    rot: wp.array(dtype=Any),
    trans: wp.array(dtype=Any),
    distances: wp.array4d(dtype=Any),
    cube: int,
    width: int,
    height: int,
    num_views: int,
    groups: int,
    per_view: int,
    has_valid: int,
    ref_faces: wp.array(dtype=wp.uint8),
    has_faces: int,
    start: int,
    # outputs
    out: wp.array4d(dtype=Any),
    valid: wp.array3d(dtype=wp.uint8),
):
    """Per-channel variance over the reference and the sources that see the point, group-averaged.

    With y_v = sample_v - ref (shifted for accuracy) and n = 1 + number of sources that see
    the point, var = mean_v(y_v^2) - mean_v(y_v)^2 over n values (y = 0 for the reference);
    summed over a group's channels this is (1/n - 1/n^2) sum_v <y_v, y_v> - (2/n^2)
    sum_{v<w} <y_v, y_w>, so only two sources' taps are ever live at once.
    """
    num_faces = 1
    if cube != 0:
        num_faces = 6
    b, f, d, p = unflatten(start + wp.tid(), ref.shape[2], distances.shape[2], num_faces)
    if culled(ref_faces, has_faces, b * num_faces + f):
        write_culled(out, valid, b, f, d, p, num_views, num_faces, per_view)
        return
    dist = distances[b, f, d, p]
    point = ref_ray(cube, f, p % width, p / width, width, height, dist) * dist
    rrow = b * num_faces + f
    cg = ref.shape[1] / groups
    zero = type(dist)(0.0)
    one = type(dist)(1.0)
    inv_cg = one / type(dist)(cg)
    if per_view != 0:
        for v in range(num_views):
            bv = b * num_views + v
            srow = bv * num_faces
            seen, faces, texels, w, corner = view_taps(
                cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
            )
            orow = srow + f
            valid[orow, d, p] = wp.where(seen, wp.uint8(1), wp.uint8(0))
            for g in range(groups):
                acc = zero
                if seen:
                    for k in range(cg):
                        c = g * cg + k
                        y = tap_sample(src, srow, c, faces, texels, w, corner) - type(dist)(ref[rrow, c, p])
                        acc += y * y
                out[orow, g, d, p] = out.dtype(acc * inv_cg * type(dist)(0.25))
        return
    n = 1 + count_seen(cube, rot, trans, point, width, height, src_valid, b, num_views, num_faces, has_valid)
    nf = type(dist)(n)
    diag = (one / nf - one / (nf * nf)) * inv_cg
    cross = -type(dist)(2.0) / (nf * nf) * inv_cg
    valid[rrow, d, p] = wp.where(n > 1, wp.uint8(1), wp.uint8(0))
    first = bool(True)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    for v in range(num_views):
        bv = b * num_views + v
        srow = bv * num_faces
        seen, faces, texels, w, corner = view_taps(
            cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
        )
        if seen:
            for u in range(v, num_views):
                bu = b * num_views + u
                urow = bu * num_faces
                seen_u, faces_u, texels_u, w_u, corner_u = view_taps(
                    cube, rot[bu], trans[bu], point, width, height, src_valid, urow, has_valid
                )
                if seen_u:
                    coef = cross
                    if u == v:
                        coef = diag
                    for g in range(groups):
                        acc = zero
                        for k in range(cg):
                            c = g * cg + k
                            r = type(dist)(ref[rrow, c, p])
                            yv = tap_sample(src, srow, c, faces, texels, w, corner) - r
                            yu = yv
                            if u != v:
                                yu = tap_sample(src, urow, c, faces_u, texels_u, w_u, corner_u) - r
                            acc += yv * yu
                        if first:
                            out[rrow, g, d, p] = out.dtype(coef * acc)
                        else:
                            out[rrow, g, d, p] = out.dtype(type(dist)(out[rrow, g, d, p]) + coef * acc)
                    first = False
    if first:
        for g in range(groups):
            out[rrow, g, d, p] = out.dtype(zero)


# ----------------------------------------------------------------------------------- backward


@wp.kernel
def sweep_gwc_bwd(
    ref: wp.array3d(dtype=Any),
    src: wp.array3d(dtype=Any),
    src_valid: wp.array2d(dtype=wp.uint8),
    rot: wp.array(dtype=Any),
    trans: wp.array(dtype=Any),
    distances: wp.array4d(dtype=Any),
    cube: int,
    width: int,
    height: int,
    num_views: int,
    groups: int,
    per_view: int,
    has_valid: int,
    ref_faces: wp.array(dtype=wp.uint8),
    has_faces: int,
    start: int,
    grad_out: wp.array4d(dtype=Any),
    # outputs (accumulated into: zero them first)
    grad_ref: wp.array3d(dtype=Any),
    grad_src: wp.array3d(dtype=Any),
):
    """Adjoint of `sweep_gwc_fwd` w.r.t. ref and src (gradient buffers in the compute dtype)."""
    num_faces = 1
    if cube != 0:
        num_faces = 6
    b, f, d, p = unflatten(start + wp.tid(), ref.shape[2], distances.shape[2], num_faces)
    if culled(ref_faces, has_faces, b * num_faces + f):
        return
    dist = distances[b, f, d, p]
    point = ref_ray(cube, f, p % width, p / width, width, height, dist) * dist
    rrow = b * num_faces + f
    cg = ref.shape[1] / groups
    scale = type(dist)(1.0) / type(dist)(cg)
    if per_view == 0 and num_views > 1:  # one source: the mean is over it alone where it sees the point
        n = count_seen(cube, rot, trans, point, width, height, src_valid, b, num_views, num_faces, has_valid)
        if n > 0:
            scale = scale / type(dist)(n)
    for v in range(num_views):
        bv = b * num_views + v
        srow = bv * num_faces
        seen, faces, texels, w, corner = view_taps(
            cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
        )
        orow = rrow
        if per_view != 0:
            orow = srow + f
        if seen:
            for g in range(groups):
                gg = type(dist)(grad_out[orow, g, d, p]) * scale
                for k in range(cg):
                    c = g * cg + k
                    sample = tap_sample(src, srow, c, faces, texels, w, corner)
                    wp.atomic_add(grad_ref, rrow, c, p, gg * sample)
                    tap_scatter(grad_src, srow, c, faces, texels, w, corner, gg * type(dist)(ref[rrow, c, p]))


@wp.kernel
def sweep_variance_bwd(
    ref: wp.array3d(dtype=Any),
    src: wp.array3d(dtype=Any),
    src_valid: wp.array2d(dtype=wp.uint8),
    rot: wp.array(dtype=Any),
    trans: wp.array(dtype=Any),
    distances: wp.array4d(dtype=Any),
    cube: int,
    width: int,
    height: int,
    num_views: int,
    groups: int,
    per_view: int,
    has_valid: int,
    ref_faces: wp.array(dtype=wp.uint8),
    has_faces: int,
    start: int,
    grad_out: wp.array4d(dtype=Any),
    # outputs (accumulated into: zero them first)
    grad_ref: wp.array3d(dtype=Any),
    grad_src: wp.array3d(dtype=Any),
):
    """Adjoint of `sweep_variance_fwd`: d var / d x_i = 2 (x_i - mean) / n per channel, written
    with y_v = sample_v - ref as d/d sample_v = (2/n) ((1 - 1/n) y_v - (1/n) sum_{u != v} y_u) and
    d/d ref = -(2/n^2) sum_v y_v."""
    num_faces = 1
    if cube != 0:
        num_faces = 6
    b, f, d, p = unflatten(start + wp.tid(), ref.shape[2], distances.shape[2], num_faces)
    if culled(ref_faces, has_faces, b * num_faces + f):
        return
    dist = distances[b, f, d, p]
    point = ref_ray(cube, f, p % width, p / width, width, height, dist) * dist
    rrow = b * num_faces + f
    cg = ref.shape[1] / groups
    one = type(dist)(1.0)
    inv_cg = one / type(dist)(cg)
    if per_view != 0:
        for v in range(num_views):
            bv = b * num_views + v
            srow = bv * num_faces
            seen, faces, texels, w, corner = view_taps(
                cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
            )
            if seen:
                for g in range(groups):
                    gg = type(dist)(grad_out[srow + f, g, d, p]) * inv_cg * type(dist)(0.5)
                    for k in range(cg):
                        c = g * cg + k
                        y = tap_sample(src, srow, c, faces, texels, w, corner) - type(dist)(ref[rrow, c, p])
                        wp.atomic_add(grad_ref, rrow, c, p, -gg * y)
                        tap_scatter(grad_src, srow, c, faces, texels, w, corner, gg * y)
        return
    n = 1 + count_seen(cube, rot, trans, point, width, height, src_valid, b, num_views, num_faces, has_valid)
    if n < 2:
        return
    nf = type(dist)(n)
    two_n = type(dist)(2.0) / nf * inv_cg
    for v in range(num_views):
        bv = b * num_views + v
        srow = bv * num_faces
        seen, faces, texels, w, corner = view_taps(
            cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
        )
        if seen:
            for u in range(num_views):
                bu = b * num_views + u
                urow = bu * num_faces
                seen_u, faces_u, texels_u, w_u, corner_u = view_taps(
                    cube, rot[bu], trans[bu], point, width, height, src_valid, urow, has_valid
                )
                if seen_u:
                    for g in range(groups):
                        gg = type(dist)(grad_out[rrow, g, d, p]) * two_n
                        for k in range(cg):
                            c = g * cg + k
                            r = type(dist)(ref[rrow, c, p])
                            if u == v:
                                y = tap_sample(src, srow, c, faces, texels, w, corner) - r
                                wp.atomic_add(grad_ref, rrow, c, p, -gg / nf * y)
                                tap_scatter(grad_src, srow, c, faces, texels, w, corner, gg * (one - one / nf) * y)
                            else:
                                yu = tap_sample(src, urow, c, faces_u, texels_u, w_u, corner_u) - r
                                tap_scatter(grad_src, srow, c, faces, texels, w, corner, -gg / nf * yu)


# ------------------------------------------------------- texel-correlation pixel kernels (gwc)
# Thread per (sample, face, reference pixel) looping over the hypotheses: the reference ray is
# built once per pixel instead of once per hypothesis, and group-wise correlation, being linear
# in the sampled feature, is formed per distinct source texel, <r_g, sum_k w_k s_k> = sum_k w_k
# <r_g, s_k>: a pixel's successive hypotheses mostly tap the texels of the ones before (far ones
# move less than a texel), so the channel loop runs once per texel that a small cache of the
# latest PIX_SLOTS texels misses, not once per tap. The backward gathers, per cached texel, the
# coefficient sum_k w_k dL/dout_g of every tap on it and scatters it once, when the texel
# leaves the cache. A tap of zero bilinear weight is skipped (as in the texel forward), so a
# non-finite texel reaches only the samples that weigh it, where the generic kernels' 0 * inf
# spreads NaN to its neighbours. Features are channels-last (a texel's channels contiguous), and
# the groups are a static width (4, 8 or 16 >= G) so that the per-group sums are independent
# chains held in registers: a channel loop with one accumulator waits on each add. Serial CPU
# kernels gain the most (the op uses them there); on CUDA a thread per pixel leaves the machine
# nearly empty, and the cooperative kernels serve it instead.

PIX_SLOTS = 16  # texels a pixel's cache holds: four hypotheses' taps, or two of two sources
PIX_WIDTHS = (4, 8, 16)  # static group widths; the pixel kernels cover G <= 16
PIX_MAX_GROUPS = PIX_WIDTHS[-1]
vec_slots = wp.types.vector(length=PIX_SLOTS, dtype=wp.int32)


def pixel_width(groups: int) -> int:
    """The static group width of the pixel kernels for G groups (G <= PIX_MAX_GROUPS)."""
    if not 1 <= groups <= PIX_MAX_GROUPS:
        raise ValueError(f"the pixel kernels cover 1 <= groups <= {PIX_MAX_GROUPS}, got {groups}")
    return next(n for n in PIX_WIDTHS if n >= groups)


@wp.func
def find_slot(keys: vec_slots, key: int) -> int:
    """The cache slot holding texel `key`, or -1."""
    slot = int(-1)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    for j in range(PIX_SLOTS):
        if keys[j] == key:
            slot = j
    return slot


@wp.func
def claim_slot(keys: vec_slots, cursor: int, key: int):
    """The cache slot of texel `key`, taking the round-robin `cursor` slot on a miss ->
    (slot, hit, the key it held before (-1: none; only on a miss), keys, cursor)."""
    slot = find_slot(keys, key)
    if slot >= 0:
        return slot, True, -1, keys, cursor
    held = keys
    leaving = held[cursor]
    held[cursor] = key
    return cursor, False, leaving, held, (cursor + 1) % PIX_SLOTS


@wp.func
def unflatten_pixel(i: int, npix: int, num_faces: int):
    """Thread index -> (b, f, p)."""
    r = i / npix
    return r / num_faces, r % num_faces, i % npix


@functools.cache
def pixel_kernels(width: int) -> tuple[wp.Kernel, wp.Kernel]:
    """(forward, backward) gwc pixel kernels for G <= width groups (width in PIX_WIDTHS), float16,
    float32 and float64 features. Arguments as `sweep_gwc_fwd` / `sweep_gwc_bwd`, but channels-last
    ref (B*F, Pf, C) and src (B*V*F, Pf, C) (gradients likewise); launch B * F * Pf threads."""
    if width not in PIX_WIDTHS:
        raise ValueError(f"width must be one of {PIX_WIDTHS}, got {width}")

    @wp.func
    def texel_corr(
        ref: wp.array3d(dtype=Any), src: wp.array3d(dtype=Any), rrow: int, p: int, row: int, t: int, groups: int,
        cg: int, acc: Any,
    ):  # fmt: skip
        """acc + per group, the sum over its cg channels of reference pixel p times source texel t
        of face row `row` (lanes past G stay as they are)."""
        for k in range(cg):
            for g in range(wp.static(width)):
                if g < groups:
                    c = g * cg + k
                    acc[g] += type(acc[0])(ref[rrow, p, c]) * type(acc[0])(src[row, t, c])
        return acc

    @wp.func
    def texel_flush(
        ref: wp.array3d(dtype=Any), src: wp.array3d(dtype=Any), grad_ref: wp.array3d(dtype=Any),
        grad_src: wp.array3d(dtype=Any), rrow: int, p: int, key: int, npix: int, coef: Any, groups: int, cg: int,
    ):  # fmt: skip
        """Scatter one cached texel's gradient coefficients (per group) to the reference pixel and the texel."""
        row = key / npix
        t = key % npix
        for k in range(cg):
            for g in range(wp.static(width)):
                if g < groups:
                    c = g * cg + k
                    wp.atomic_add(grad_ref, rrow, p, c, coef[g] * type(coef[0])(src[row, t, c]))
                    wp.atomic_add(grad_src, row, t, c, coef[g] * type(coef[0])(ref[rrow, p, c]))

    @wp.kernel(module="unique", enable_backward=False)
    def pixel_fwd(
        ref: wp.array3d(dtype=Any),
        src: wp.array3d(dtype=Any),
        src_valid: wp.array2d(dtype=wp.uint8),
        rot: wp.array(dtype=Any),
        trans: wp.array(dtype=Any),
        distances: wp.array4d(dtype=Any),
        cube: int,
        width_: int,
        height: int,
        num_views: int,
        groups: int,
        per_view: int,
        has_valid: int,
        ref_faces: wp.array(dtype=wp.uint8),
        has_faces: int,
        start: int,
        # outputs
        out: wp.array4d(dtype=Any),
        valid: wp.array3d(dtype=wp.uint8),
    ):
        num_faces = 1
        if cube != 0:
            num_faces = 6
        npix = ref.shape[1]
        num_d = distances.shape[2]
        b, f, p = unflatten_pixel(start + wp.tid(), npix, num_faces)
        rrow = b * num_faces + f
        if culled(ref_faces, has_faces, rrow):
            for d in range(num_d):
                write_culled(out, valid, b, f, d, p, num_views, num_faces, per_view)
            return
        s = distances[b, f, 0, p]
        zero = type(s)(0.0)
        ray = ref_ray(cube, f, p % width_, p / width_, width_, height, s)
        cg = ref.shape[2] / groups
        scale = type(s)(1.0) / type(s)(cg)
        keys = vec_slots(-1)
        zero_g = wp.vector(length=wp.static(width), dtype=type(s))
        corr = wp.matrix(shape=(PIX_SLOTS, wp.static(width)), dtype=type(s))  # a row per cached texel
        cursor = int(0)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
        for d in range(num_d):
            point = ray * distances[b, f, d, p]
            acc = zero_g
            n = int(0)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
            for v in range(num_views):
                bv = b * num_views + v
                srow = bv * num_faces
                seen, faces, texels, w, corner = view_taps(
                    cube, rot[bv], trans[bv], point, width_, height, src_valid, srow, has_valid
                )
                if seen:
                    n += 1
                    # past a corner, a tap is the mean of two texels
                    half = wp.where(corner, type(s)(0.5), type(s)(1.0))
                    for k in range(8):
                        if (k < 4 or corner) and w[k % 4] > zero:
                            key = (srow + faces[k]) * npix + texels[k]
                            slot, hit, leaving, keys, cursor = claim_slot(keys, cursor, key)
                            if not hit:
                                corr[slot] = texel_corr(
                                    ref, src, rrow, p, srow + faces[k], texels[k], groups, cg, zero_g
                                )
                            acc += (w[k % 4] * half) * corr[slot]
                if per_view != 0:
                    orow = srow + f
                    valid[orow, d, p] = wp.where(seen, wp.uint8(1), wp.uint8(0))
                    for g in range(wp.static(width)):  # static: the sums stay in registers
                        if g < groups:
                            out[orow, g, d, p] = out.dtype(acc[g] * scale)
                    acc = zero_g
            if per_view == 0:
                valid[rrow, d, p] = wp.where(n > 0, wp.uint8(1), wp.uint8(0))
                inv = scale
                if n > 1:
                    inv = scale / type(s)(n)
                for g in range(wp.static(width)):
                    if g < groups:
                        out[rrow, g, d, p] = out.dtype(acc[g] * inv)

    @wp.kernel(module="unique", enable_backward=False)
    def pixel_bwd(
        ref: wp.array3d(dtype=Any),
        src: wp.array3d(dtype=Any),
        src_valid: wp.array2d(dtype=wp.uint8),
        rot: wp.array(dtype=Any),
        trans: wp.array(dtype=Any),
        distances: wp.array4d(dtype=Any),
        cube: int,
        width_: int,
        height: int,
        num_views: int,
        groups: int,
        per_view: int,
        has_valid: int,
        ref_faces: wp.array(dtype=wp.uint8),
        has_faces: int,
        start: int,
        grad_out: wp.array4d(dtype=Any),
        # outputs (accumulated into: zero them first)
        grad_ref: wp.array3d(dtype=Any),
        grad_src: wp.array3d(dtype=Any),
    ):
        num_faces = 1
        if cube != 0:
            num_faces = 6
        npix = ref.shape[1]
        num_d = distances.shape[2]
        b, f, p = unflatten_pixel(start + wp.tid(), npix, num_faces)
        rrow = b * num_faces + f
        if culled(ref_faces, has_faces, rrow):
            return
        s = distances[b, f, 0, p]
        zero = type(s)(0.0)
        ray = ref_ray(cube, f, p % width_, p / width_, width_, height, s)
        cg = ref.shape[2] / groups
        scale = type(s)(1.0) / type(s)(cg)
        keys = vec_slots(-1)
        zero_g = wp.vector(length=wp.static(width), dtype=type(s))
        coef = wp.matrix(shape=(PIX_SLOTS, wp.static(width)), dtype=type(s))  # a row per cached texel
        cursor = int(0)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
        for d in range(num_d):
            point = ray * distances[b, f, d, p]
            sc = scale
            if per_view == 0 and num_views > 1:  # one source: the mean is over it alone where it sees the point
                n = count_seen(cube, rot, trans, point, width_, height, src_valid, b, num_views, num_faces, has_valid)
                if n > 1:
                    sc = scale / type(s)(n)
            for v in range(num_views):
                bv = b * num_views + v
                srow = bv * num_faces
                seen, faces, texels, w, corner = view_taps(
                    cube, rot[bv], trans[bv], point, width_, height, src_valid, srow, has_valid
                )
                if seen:
                    orow = rrow
                    if per_view != 0:
                        orow = srow + f
                    gg = zero_g
                    for g in range(wp.static(width)):
                        if g < groups:
                            gg[g] = type(s)(grad_out[orow, g, d, p]) * sc
                    half = wp.where(corner, type(s)(0.5), type(s)(1.0))
                    for k in range(8):
                        if (k < 4 or corner) and w[k % 4] > zero:
                            key = (srow + faces[k]) * npix + texels[k]
                            slot, hit, leaving, keys, cursor = claim_slot(keys, cursor, key)
                            if not hit:
                                if leaving >= 0:  # evict: scatter what the leaving texel gathered
                                    texel_flush(
                                        ref, src, grad_ref, grad_src, rrow, p, leaving, npix, coef[slot], groups, cg
                                    )
                                coef[slot] = zero_g
                            coef[slot] = coef[slot] + (w[k % 4] * half) * gg
        for j in range(PIX_SLOTS):
            if keys[j] >= 0:
                texel_flush(ref, src, grad_ref, grad_src, rrow, p, keys[j], npix, coef[j], groups, cg)

    for feat, comp, mat, vec in (
        (wp.float16, wp.float32, wp.mat33f, wp.vec3f),
        (wp.float32, wp.float32, wp.mat33f, wp.vec3f),
        (wp.float64, wp.float64, wp.mat33d, wp.vec3d),
    ):
        common = {
            "ref": wp.array3d(dtype=feat),
            "src": wp.array3d(dtype=feat),
            "rot": wp.array(dtype=mat),
            "trans": wp.array(dtype=vec),
            "distances": wp.array4d(dtype=comp),
        }
        wp.overload(pixel_fwd, {**common, "out": wp.array4d(dtype=feat)})
        wp.overload(
            pixel_bwd,
            {
                **common,
                "grad_out": wp.array4d(dtype=feat),
                "grad_ref": wp.array3d(dtype=comp),
                "grad_src": wp.array3d(dtype=comp),
            },
        )
    return pixel_fwd, pixel_bwd


# ------------------------------------------------------------------------------------ overloads


def _declare_overloads() -> None:
    # (feature dtype, compute dtype): float16 features accumulate in float32.
    for feat, comp, mat, vec in (
        (wp.float16, wp.float32, wp.mat33f, wp.vec3f),
        (wp.float32, wp.float32, wp.mat33f, wp.vec3f),
        (wp.float64, wp.float64, wp.mat33d, wp.vec3d),
    ):
        common = {
            "ref": wp.array3d(dtype=feat),
            "src": wp.array3d(dtype=feat),
            "rot": wp.array(dtype=mat),
            "trans": wp.array(dtype=vec),
            "distances": wp.array4d(dtype=comp),
        }
        for kernel in (sweep_gwc_fwd, sweep_variance_fwd):
            wp.overload(kernel, {**common, "out": wp.array4d(dtype=feat)})
        for kernel in (sweep_gwc_bwd, sweep_variance_bwd):
            wp.overload(
                kernel,
                {
                    **common,
                    "grad_out": wp.array4d(dtype=feat),
                    "grad_ref": wp.array3d(dtype=comp),
                    "grad_src": wp.array3d(dtype=comp),
                },
            )


_declare_overloads()


# ---------------------------------------------------------------- cooperative CUDA kernels
#
# The kernels above give one thread a (hypothesis, pixel) and loop over channels; with
# channels-first features a warp's tap loads touch one cache line per *source row* its 32
# samples fall on, so under a rotated pose (ERA) nearly every lane costs its own line. The
# cooperative kernels below take channels-last features instead and turn the warp sideways:
# a lane owns C/32 channels, the 32 lanes of a warp compute the projections of 32
# hypotheses of one pixel in parallel, then walk those hypotheses broadcasting each one's taps
# by shuffle, so every tap is one coalesced 16-byte-per-lane load of whole contiguous texels
# whatever the geometry. The reference feature of the pixel stays in registers for all the
# block's hypotheses. Group sums are butterfly shuffles; a block of 4 warps stages its
# (G, hypotheses, 32 pixels) output tile in shared memory and writes it pixel-contiguous.
# The backward scatters with 16-byte vector atomics (red.global.add.v4.f32, sm_90; scalar
# atomics on older GPUs).
# CUDA only: the shuffles and shared memory live in `wp.func_native` snippets whose CPU
# branch is a stub, and the ops never launch these kernels on the CPU.

COOP_WARPS = 4
COOP_BLOCK = 32 * COOP_WARPS
COOP_TILE = 32  # pixels per block; their outputs are written 32-contiguous
COOP_SMEM_FLOATS = 6144  # G * hypotheses-per-block * COOP_TILE must fit
COOP_SMEM_COUNTS = 1024  # hypotheses-per-block * COOP_TILE must fit
COOP_MAX_CHUNK = 32  # one hypothesis per lane

_ON_CUDA = "#if defined(__CUDA_ARCH__)\n{cuda}\n#else\n{cpu}\n#endif\n"


@wp.func_native(_ON_CUDA.format(cuda="return __shfl_sync(0xffffffffu, x, lane);", cpu="return x;"))
def shfl_int(x: int, lane: int) -> int: ...


@wp.func_native(_ON_CUDA.format(cuda="return __shfl_sync(0xffffffffu, x, lane);", cpu="return x;"))
def shfl_float(x: wp.float32, lane: int) -> wp.float32: ...


@wp.func_native(_ON_CUDA.format(cuda="return __shfl_xor_sync(0xffffffffu, x, mask);", cpu="return x;"))
def shfl_xor_float(x: wp.float32, mask: int) -> wp.float32: ...


@wp.func_native(
    _ON_CUDA.format(
        cuda="for (int m = width >> 1; m > 0; m >>= 1) x += __shfl_xor_sync(0xffffffffu, x, m);\nreturn x;",
        cpu="return x;",
    )
)
def group_sum(x: wp.float32, width: int) -> wp.float32: ...


@wp.func_native(_ON_CUDA.format(cuda="__syncthreads();", cpu=""))
def block_sync(): ...


def _block_array(ctype: str, name: str, size: int) -> str:
    """The body of a block-wide shared array of `size` elements, one function per array: mode 0
    reads element i, 1 writes x, 2 adds x; returns the element (on the CPU, x)."""
    return _ON_CUDA.format(
        cuda=f"__shared__ {ctype} {name}[{size}];\n"
        f"if (mode == 1) {name}[i] = x; else if (mode == 2) {name}[i] += x;\n"
        f"return {name}[i];",
        cpu="return x;",
    )


@wp.func_native(_block_array("float", "tile", COOP_SMEM_FLOATS))
def smem_float(mode: int, i: int, x: wp.float32) -> wp.float32:
    """The block's float tile: mode 0 reads, 1 writes x, 2 adds x; returns the element."""
    ...


@wp.func_native(_block_array("int", "counts", COOP_SMEM_COUNTS))
def smem_int(mode: int, i: int, x: int) -> int:
    """The block's int tile: mode 0 reads, 1 writes x, 2 adds x; returns the element."""
    ...


@wp.func_native(
    _ON_CUDA.format(
        cuda=f"""__shared__ int4 tab[{COOP_WARPS * 32 * 3}];
int4* t = tab + (warp * 32 + slot) * 3;
if (write) {{
    __syncwarp();
    t[0] = make_int4(o[0], o[1], o[2], o[3]);
    t[1] = make_int4(__float_as_int(w[0]), __float_as_int(w[1]), __float_as_int(w[2]), __float_as_int(w[3]));
    t[2] = make_int4(c[0], c[1], c[2], c[3]);
    __syncwarp();
}} else {{
    const int4 a = t[0];
    const int4 b = t[1];
    o = wp::vec_t<4, wp::int32>(a.x, a.y, a.z, a.w);
    w = wp::vec_t<4, wp::float32>(__int_as_float(b.x), __int_as_float(b.y), __int_as_float(b.z), __int_as_float(b.w));
    if (a.x < 0) {{
        const int4 d = t[2];
        c = wp::vec_t<4, wp::int32>(d.x, d.y, d.z, d.w);
    }}
}}""",
        cpu="",
    )
)
def tap_table(write: int, warp: int, slot: int, o: wp.ref[wp.vec4i], w: wp.ref[wp.vec4f], c: wp.ref[wp.vec4i]):
    """A warp's table of its 32 hypotheses' taps in shared memory: lane `slot` writes its tap
    texels o (o[0] = -1 - texel past a cube corner), weights w (0 where unseen) and corner
    texels c; a read by every lane of one slot is a broadcast (two 16-byte loads, a third at a
    corner) instead of ten shuffles."""
    ...


_HALVES = """wp::half h0, h1, h2, h3;
h0.u = (unsigned short)(v.x & 0xffffu); h1.u = (unsigned short)(v.x >> 16);
h2.u = (unsigned short)(v.y & 0xffffu); h3.u = (unsigned short)(v.y >> 16);"""
# The texel forward's row form: row k of a table whose rows are `stride` elements apart, at element
# `base` of row 0, the row offset widened before the multiply (three instructions a texel's address
# in its loop, where the 32-bit index (row + k) * stride + lane took four).
_ROW = "a.data + base + (long long)k * stride"


def _load_snippet(half: bool, width: int, row: bool = False) -> str:
    """The body of a load of `width` consecutive channels (float16 when `half`) as float32, from
    element i (i a multiple of width) or, with `row`, from element `base` of row k (`_ROW`); on
    CUDA one 4- to 16-byte read-only load."""
    first = _ROW if row else "a.data + i"
    to_float = "wp::half_to_float" if half else ""
    vec = f"wp::vec_t<{width}, wp::float32>"
    if width == 1:
        return f"return {to_float}(*({first}));"
    cpu = f"const {'wp::half' if half else 'float'}* p = {first};\nreturn {vec}("
    cpu += ", ".join(f"{to_float}(p[{j}])" for j in range(width)) + ");"
    vt = {(False, 4): "float4", (False, 2): "float2", (True, 4): "uint2", (True, 2): "unsigned int"}[(half, width)]
    ptr = (
        f"reinterpret_cast<const {vt}*>({_ROW})"
        if row
        else f"reinterpret_cast<const {vt}*>(a.data) + (i >> {width // 2})"
    )
    if not half:
        cuda = f"const {vt} v = __ldg({ptr});\nreturn {vec}(" + ", ".join("v." + c for c in "xyzw"[:width]) + ");"
    elif width == 4:
        cuda = f"const uint2 v = __ldg({ptr});\n{_HALVES}\nreturn {vec}("
        cuda += ", ".join(f"wp::half_to_float(h{j})" for j in range(4)) + ");"
    else:
        cuda = (
            f"const unsigned int u = __ldg({ptr});\n"
            "wp::half h0, h1; h0.u = (unsigned short)(u & 0xffffu); h1.u = (unsigned short)(u >> 16);\n"
            f"return {vec}(wp::half_to_float(h0), wp::half_to_float(h1));"
        )
    return _ON_CUDA.format(cuda=cuda, cpu=cpu)


# Vector loads of `width` consecutive channels starting at element i (i a multiple of width).
@wp.func_native(_load_snippet(False, 4))
def load_f32x4(a: wp.array(dtype=wp.float32), i: int) -> wp.vec4f: ...


@wp.func_native(_load_snippet(False, 2))
def load_f32x2(a: wp.array(dtype=wp.float32), i: int) -> wp.vec2f: ...


@wp.func_native(_load_snippet(False, 1))
def load_f32x1(a: wp.array(dtype=wp.float32), i: int) -> wp.float32: ...


@wp.func_native(_load_snippet(True, 4))
def load_f16x4(a: wp.array(dtype=wp.float16), i: int) -> wp.vec4f: ...


@wp.func_native(_load_snippet(True, 2))
def load_f16x2(a: wp.array(dtype=wp.float16), i: int) -> wp.vec2f: ...


@wp.func_native(_load_snippet(True, 1))
def load_f16x1(a: wp.array(dtype=wp.float16), i: int) -> wp.float32: ...


# The same loads in the row form (`_ROW`).
@wp.func_native(_load_snippet(False, 4, row=True))
def load_f32x4_row(a: wp.array(dtype=wp.float32), base: int, k: int, stride: int) -> wp.vec4f: ...


@wp.func_native(_load_snippet(False, 2, row=True))
def load_f32x2_row(a: wp.array(dtype=wp.float32), base: int, k: int, stride: int) -> wp.vec2f: ...


@wp.func_native(_load_snippet(False, 1, row=True))
def load_f32x1_row(a: wp.array(dtype=wp.float32), base: int, k: int, stride: int) -> wp.float32: ...


@wp.func_native(_load_snippet(True, 4, row=True))
def load_f16x4_row(a: wp.array(dtype=wp.float16), base: int, k: int, stride: int) -> wp.vec4f: ...


@wp.func_native(_load_snippet(True, 2, row=True))
def load_f16x2_row(a: wp.array(dtype=wp.float16), base: int, k: int, stride: int) -> wp.vec2f: ...


@wp.func_native(_load_snippet(True, 1, row=True))
def load_f16x1_row(a: wp.array(dtype=wp.float16), base: int, k: int, stride: int) -> wp.float32: ...


# Vector atomic adds of `width` consecutive float32 elements starting at i: one 16- or 8-byte
# reduction on sm_90 and later (Hopper), element-wise atomics on older GPUs, which lack it.
@wp.func_native(
    _ON_CUDA.format(
        cuda="#if __CUDA_ARCH__ >= 900\n"
        'asm volatile("red.global.add.v4.f32 [%0], {%1, %2, %3, %4};" :: "l"(a.data + i), '
        '"f"(v[0]), "f"(v[1]), "f"(v[2]), "f"(v[3]) : "memory");\n'
        "#else\n"
        "for (int k = 0; k < 4; ++k) atomicAdd(a.data + i + k, v[k]);\n"
        "#endif",
        cpu="for (int k = 0; k < 4; ++k) a.data[i + k] += v[k];",
    )
)
def red_f32x4(a: wp.array(dtype=wp.float32), i: int, v: wp.vec4f): ...


@wp.func_native(
    _ON_CUDA.format(
        cuda="#if __CUDA_ARCH__ >= 900\n"
        'asm volatile("red.global.add.v2.f32 [%0], {%1, %2};" :: "l"(a.data + i), '
        '"f"(v[0]), "f"(v[1]) : "memory");\n'
        "#else\n"
        "for (int k = 0; k < 2; ++k) atomicAdd(a.data + i + k, v[k]);\n"
        "#endif",
        cpu="for (int k = 0; k < 2; ++k) a.data[i + k] += v[k];",
    )
)
def red_f32x2(a: wp.array(dtype=wp.float32), i: int, v: wp.vec2f): ...


@wp.func_native(
    _ON_CUDA.format(
        cuda='asm volatile("red.global.add.f32 [%0], %1;" :: "l"(a.data + i), "f"(v) : "memory");',
        cpu="a.data[i] += v;",
    )
)
def red_f32x1(a: wp.array(dtype=wp.float32), i: int, v: wp.float32): ...


# Plain element stores into a contiguous array: the element size is known at compile time, where
# Warp's array store multiplies the index by the array's run-time stride in 64 bits (four
# instructions a store in the texel forward's write-out).
@wp.func_native("a.data[i] = v;")
def store_f32(a: wp.array(dtype=wp.float32), i: int, v: wp.float32): ...


@wp.func_native("a.data[i] = v;")
def store_f16(a: wp.array(dtype=wp.float16), i: int, v: wp.float16): ...


_STORES = {wp.float32: store_f32, wp.float16: store_f16}


_ROW_LOADS = {
    (wp.float32, 4): load_f32x4_row,
    (wp.float32, 2): load_f32x2_row,
    (wp.float32, 1): load_f32x1_row,
    (wp.float16, 4): load_f16x4_row,
    (wp.float16, 2): load_f16x2_row,
    (wp.float16, 1): load_f16x1_row,
}
_LOADS = {
    (wp.float32, 4): load_f32x4,
    (wp.float32, 2): load_f32x2,
    (wp.float32, 1): load_f32x1,
    (wp.float16, 4): load_f16x4,
    (wp.float16, 2): load_f16x2,
    (wp.float16, 1): load_f16x1,
}
_REDS = {4: red_f32x4, 2: red_f32x2, 1: red_f32x1}
_LANE_VEC = {4: wp.vec4f, 2: wp.vec2f, 1: wp.float32}


@wp.func
def load_x4(a: wp.array(dtype=wp.float32), i: int) -> wp.vec4f:
    return load_f32x4(a, i)


@wp.func
def load_x4(a: wp.array(dtype=wp.float16), i: int) -> wp.vec4f:  # noqa: F811 (Warp overload)
    return load_f16x4(a, i)


@wp.func
def tap_mix4(src: wp.array(dtype=Any), t: wp.vec4i, w: wp.vec4f, off: int) -> wp.vec4f:
    """The quad kernel's bilinear mix of 4 channels at offset `off` of the 4 taps' texels t."""
    return (
        w[0] * load_x4(src, t[0] + off)
        + w[1] * load_x4(src, t[1] + off)
        + w[2] * load_x4(src, t[2] + off)
        + w[3] * load_x4(src, t[3] + off)
    )


@wp.func
def lane_dot(a: Any, b: Any):
    return wp.dot(a, b)


@wp.func
def lane_dot(a: wp.float32, b: wp.float32):  # noqa: F811 (Warp overload for one channel per lane)
    return a * b


@wp.func
def quad_dots(r: Any, t0: Any, t1: Any, t2: Any, t3: Any) -> wp.vec4f:
    """A lane's partial correlations with four texels (its channels of each)."""
    return wp.vec4f(lane_dot(r, t0), lane_dot(r, t1), lane_dot(r, t2), lane_dot(r, t3))


@wp.func
def quad_sums(c: wp.vec4f, lo: bool, even: bool) -> wp.float32:
    """`quad_dots` summed over a group's 4 lanes by a transposed butterfly: lane q (= lane % 4;
    lo = q < 2, even = q % 2 == 0) ends with texel q's correlation."""
    h0 = wp.where(lo, c[0], c[2]) + shfl_xor_float(wp.where(lo, c[2], c[0]), 2)
    h1 = wp.where(lo, c[1], c[3]) + shfl_xor_float(wp.where(lo, c[3], c[1]), 2)
    return wp.where(even, h0, h1) + shfl_xor_float(wp.where(even, h1, h0), 1)


@functools.cache
def geometry_kernel(pose_dtype: type, comp_dtype: type) -> wp.Kernel:
    """The sweep's per-call preparation in one launch: (B*V, 4, 4) poses -> rotations (B*V) and
    translations (B*V) in the compute dtype, and the value checks' verdict, bad[0] = 1 where a pose
    holds a non-finite entry, bad[1] = 1 where a distance (flat, compute dtype) is not finite and
    > 0 (`bad` zeroed first). Launch with dim = max(B*V, number of distances)."""
    mat = wp.types.matrix(shape=(3, 3), dtype=comp_dtype)
    vec = wp.types.vector(length=3, dtype=comp_dtype)

    @wp.kernel(module="unique", enable_backward=False)
    def prepare_geometry(
        pose: wp.array3d(dtype=pose_dtype),
        distances: wp.array(dtype=comp_dtype),
        rot: wp.array(dtype=mat),
        trans: wp.array(dtype=vec),
        bad: wp.array(dtype=wp.int32),
    ):
        pose_unit = pose_dtype(1.0)  # (names pose_dtype in the body, so the annotations can see it)
        i = wp.tid()
        if i < pose.shape[0]:
            finite = pose_unit > pose_dtype(0.0)  # True, and dynamic (mutated in the loop)
            for r in range(4):
                for c in range(4):
                    if not wp.isfinite(pose[i, r, c]):
                        finite = False
            m = mat()
            t = vec()
            for r in range(3):
                t[r] = comp_dtype(pose[i, r, 3])
                for c in range(3):
                    m[r, c] = comp_dtype(pose[i, r, c])
            rot[i] = m
            trans[i] = t
            if not finite:
                bad[0] = 1
        if i < distances.shape[0]:
            d = distances[i]
            if not (wp.isfinite(d) and d > comp_dtype(0.0)):
                bad[1] = 1

    return prepare_geometry


@wp.func
def same_taps(a: wp.vec4i, b: wp.vec4i) -> bool:
    return a[0] == b[0] and a[1] == b[1] and a[2] == b[2] and a[3] == b[3]


@functools.cache
def coop_kernels(
    feat_dtype: type,
    cpl: int,
    lanes_per_group: int,
    unroll: int = 4,
    min_blocks: int = 0,
    table: bool = False,
    quad: bool = False,
    reuse: bool = False,
    bwd_min_blocks: int = 0,
) -> tuple[wp.Kernel, wp.Kernel]:
    """(forward, backward) cooperative kernels for `cpl` = C / 32 channels per lane (1, 2, 4) and
    groups of `lanes_per_group` lanes (a power of two), float16 or float32 channels-last features.

    Layouts (flat, channels-last): ref (B*F, Pf, C), src (B*V*F, Pf, C), out (B*Vout*F, G, D, Pf);
    gradients (float32) like ref and src. `unroll` hypotheses are processed per step, branch-free,
    so their loads are in flight together; `min_blocks` > 0 caps registers for that many blocks per
    multiprocessor; `table` broadcasts the taps through a shared-memory table instead of shuffles.
    `quad` (C=128 in groups of 16 only; forward only, the backward is the table's): the forward's
    warp walks 4 hypotheses at a time, 8 lanes each, a lane owning the channels {32k + 4l + i :
    k, i < 4} of its hypothesis (l its lane in the 8), so each of the 16 tap loads of a step is 4
    hypotheses' whole cache lines, the taps come from the table, and a group sum is 3 shuffles for 4
    hypotheses instead of 2 each. `reuse` (the backward only, with the table, one hypothesis per
    step): consecutive hypotheses of a pixel often tap the same four texels (far hypotheses move
    less than a texel), so the backward keeps their loaded taps and sums their gradients in
    registers, scattering once per run of equal taps instead of once per hypothesis; it holds two
    sets of taps, so its register cap is `bwd_min_blocks` (capped at 128 it spills). Launch with
    block_dim=COOP_BLOCK and dim = COOP_BLOCK * B * F * chunks * tiles. Both fusions; variance only
    per view or with one source (its pairwise form needs two sources' taps at once).
    """
    load = _LOADS[(feat_dtype, cpl)]
    red = _REDS[cpl]
    lane_vec = _LANE_VEC[cpl]
    lpg = lanes_per_group
    chans = 32 * cpl
    if quad and (cpl, lpg) != (4, 4):
        raise ValueError(f"quad covers C=128 in groups of 16 only, got {chans} channels, {lpg * cpl} per group")
    fwd_table = table or quad
    bwd_table = table or quad or reuse
    bounds = (COOP_BLOCK, min_blocks) if min_blocks > 0 else COOP_BLOCK
    bwd_bounds = bounds
    if reuse:
        bwd_bounds = (COOP_BLOCK, bwd_min_blocks) if bwd_min_blocks > 0 else COOP_BLOCK

    @wp.kernel(module="unique", enable_backward=False, grid_stride=False, launch_bounds=bounds)
    def coop_fwd(
        ref: wp.array(dtype=feat_dtype),
        src: wp.array(dtype=feat_dtype),
        src_valid: wp.array2d(dtype=wp.uint8),
        rot: wp.array(dtype=wp.mat33f),
        trans: wp.array(dtype=wp.vec3f),
        distances: wp.array4d(dtype=wp.float32),
        cube: int,
        width: int,
        height: int,
        num_views: int,
        groups: int,
        per_view: int,
        has_valid: int,
        fusion: int,
        tiles: int,
        chunks: int,
        d_chunk: int,
        # outputs
        out: wp.array(dtype=feat_dtype),
        valid: wp.array3d(dtype=wp.uint8),
    ):
        tid = wp.tid()
        lane = tid % 32
        in_block = tid % COOP_BLOCK
        warp_id = in_block / 32
        t = tid / COOP_BLOCK
        tile = t % tiles
        t = t / tiles
        chunk = t % chunks
        t = t / chunks
        num_faces = wp.where(cube != 0, 6, 1)
        f = t % num_faces
        b = t / num_faces
        npix = distances.shape[3]
        num_d = distances.shape[2]
        p0 = tile * COOP_TILE
        d0 = chunk * d_chunk
        nd = wp.min(d_chunk, num_d - d0)
        rrow = b * num_faces + f
        ntile = groups * nd * COOP_TILE
        passes = wp.where(per_view != 0, num_views, 1)
        views_per_pass = wp.where(per_view != 0, 1, num_views)
        scale = float(groups) / float(wp.static(chans))
        if fusion != 0:
            scale = scale * 0.25
        e = lane * wp.static(cpl)
        acc_mode = wp.where(views_per_pass == 1, 1, 2)  # shared-tile writes, or adds over sources
        for vp in range(passes):
            for i in range(in_block, ntile, COOP_BLOCK):
                smem_float(1, i, 0.0)
            for i in range(in_block, nd * COOP_TILE, COOP_BLOCK):
                smem_int(1, i, 0)
            block_sync()
            for jj in range(COOP_TILE / COOP_WARPS):
                j = warp_id + jj * COOP_WARPS
                p = p0 + j
                if p < npix:
                    r = wp.static(load)(ref, (rrow * npix + p) * wp.static(chans) + e)
                    ray = ref_ray(cube, f, p % width, p / width, width, height, wp.float32(0.0))
                    dist = distances[b, f, d0 + wp.min(lane, nd - 1), p]
                    point = ray * dist
                    for vv in range(views_per_pass):
                        bv = b * num_views + vp + vv
                        srow = bv * num_faces
                        seen, faces, texels, w, corner = view_taps(
                            cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
                        )
                        if wp.static(not fwd_table):
                            seen_i = wp.where(seen and lane < nd, 1, 0)
                            corner_i = wp.where(corner, 1, 0)
                            o0 = (srow + faces[0]) * npix + texels[0]
                            o1 = (srow + faces[1]) * npix + texels[1]
                            o2 = (srow + faces[2]) * npix + texels[2]
                            o3 = (srow + faces[3]) * npix + texels[3]
                            o4 = (srow + faces[4]) * npix + texels[4]
                            o5 = (srow + faces[5]) * npix + texels[5]
                            o6 = (srow + faces[6]) * npix + texels[6]
                            o7 = (srow + faces[7]) * npix + texels[7]
                            for dd0 in range(0, nd, wp.static(unroll)):
                                for u in range(wp.static(unroll)):
                                    # Branch-free: an unseen hypothesis weighs 0 (its taps are valid
                                    # addresses), so the unrolled hypotheses' loads can all be in flight.
                                    dd = dd0 + u
                                    lane_dd = wp.min(dd, 31)
                                    m = wp.float32(shfl_int(seen_i, lane_dd))
                                    w0 = shfl_float(w[0], lane_dd) * m
                                    w1 = shfl_float(w[1], lane_dd) * m
                                    w2 = shfl_float(w[2], lane_dd) * m
                                    w3 = shfl_float(w[3], lane_dd) * m
                                    s = (
                                        w0 * wp.static(load)(src, shfl_int(o0, lane_dd) * wp.static(chans) + e)
                                        + w1 * wp.static(load)(src, shfl_int(o1, lane_dd) * wp.static(chans) + e)
                                        + w2 * wp.static(load)(src, shfl_int(o2, lane_dd) * wp.static(chans) + e)
                                        + w3 * wp.static(load)(src, shfl_int(o3, lane_dd) * wp.static(chans) + e)
                                    )
                                    if shfl_int(corner_i, lane_dd) != 0:
                                        s2 = (
                                            w0 * wp.static(load)(src, shfl_int(o4, lane_dd) * wp.static(chans) + e)
                                            + w1 * wp.static(load)(src, shfl_int(o5, lane_dd) * wp.static(chans) + e)
                                            + w2 * wp.static(load)(src, shfl_int(o6, lane_dd) * wp.static(chans) + e)
                                            + w3 * wp.static(load)(src, shfl_int(o7, lane_dd) * wp.static(chans) + e)
                                        )
                                        s = (s + s2) * 0.5
                                    part = wp.float32(0.0)
                                    if fusion == 0:
                                        part = lane_dot(r, s)
                                    else:
                                        y = s - r * m
                                        part = lane_dot(y, y)
                                    part = group_sum(part, wp.static(lpg))
                                    if dd < nd:
                                        if lane % wp.static(lpg) == 0:
                                            smem_float(
                                                2, ((lane / wp.static(lpg)) * nd + dd) * COOP_TILE + j, part * scale
                                            )
                                        if lane == 0 and m > 0.0:
                                            smem_int(2, dd * COOP_TILE + j, 1)
                        if wp.static(fwd_table):
                            m_own = wp.where(seen and lane < nd, 1.0, 0.0)
                            o_tab = wp.vec4i(
                                (srow + faces[0]) * npix + texels[0],
                                (srow + faces[1]) * npix + texels[1],
                                (srow + faces[2]) * npix + texels[2],
                                (srow + faces[3]) * npix + texels[3],
                            )
                            if corner:
                                o_tab[0] = -1 - o_tab[0]
                            w_tab = wp.vec4f(w[0] * m_own, w[1] * m_own, w[2] * m_own, w[3] * m_own)
                            c_tab = wp.vec4i(
                                (srow + faces[4]) * npix + texels[4],
                                (srow + faces[5]) * npix + texels[5],
                                (srow + faces[6]) * npix + texels[6],
                                (srow + faces[7]) * npix + texels[7],
                            )
                            tap_table(1, warp_id, lane, o_tab, w_tab, c_tab)
                            if lane < nd and m_own > 0.0:  # lane d owns hypothesis d's count
                                smem_int(acc_mode, lane * COOP_TILE + j, 1)
                            if wp.static(quad):
                                # lane l of the 8 serving one hypothesis owns channels 32k + 4l + i
                                sub = lane % 8
                                q = sub % 4
                                lo = q < 2
                                even = q % 2 == 0
                                slot_g = 2 * q + sub / 4  # the group whose sum lane q ends with
                                e4 = 4 * sub
                                rbase = (rrow * npix + p) * 128 + e4
                                rq0 = wp.static(load)(ref, rbase)
                                rq1 = wp.static(load)(ref, rbase + 32)
                                rq2 = wp.static(load)(ref, rbase + 64)
                                rq3 = wp.static(load)(ref, rbase + 96)
                                for dd0 in range(0, nd, wp.static(4 * unroll)):
                                    for u in range(wp.static(unroll)):
                                        dq = dd0 + 4 * u + lane / 8
                                        dd = wp.min(dq, nd - 1)
                                        tap_table(0, warp_id, dd, o_tab, w_tab, c_tab)
                                        at_corner = o_tab[0] < 0
                                        if at_corner:
                                            o_tab[0] = -1 - o_tab[0]
                                        tq = o_tab * 128 + wp.vec4i(e4)
                                        sq0 = tap_mix4(src, tq, w_tab, 0)
                                        sq1 = tap_mix4(src, tq, w_tab, 32)
                                        sq2 = tap_mix4(src, tq, w_tab, 64)
                                        sq3 = tap_mix4(src, tq, w_tab, 96)
                                        if at_corner:
                                            tc = c_tab * 128 + wp.vec4i(e4)
                                            sq0 = 0.5 * (sq0 + tap_mix4(src, tc, w_tab, 0))
                                            sq1 = 0.5 * (sq1 + tap_mix4(src, tc, w_tab, 32))
                                            sq2 = 0.5 * (sq2 + tap_mix4(src, tc, w_tab, 64))
                                            sq3 = 0.5 * (sq3 + tap_mix4(src, tc, w_tab, 96))
                                        pk0 = wp.float32(0.0)
                                        pk1 = wp.float32(0.0)
                                        pk2 = wp.float32(0.0)
                                        pk3 = wp.float32(0.0)
                                        if fusion != 0:
                                            mq = wp.where(w_tab[0] + w_tab[1] + w_tab[2] + w_tab[3] > 0.5, 1.0, 0.0)
                                            sq0 = sq0 - rq0 * mq
                                            sq1 = sq1 - rq1 * mq
                                            sq2 = sq2 - rq2 * mq
                                            sq3 = sq3 - rq3 * mq
                                            pk0 = wp.dot(sq0, sq0)
                                            pk1 = wp.dot(sq1, sq1)
                                            pk2 = wp.dot(sq2, sq2)
                                            pk3 = wp.dot(sq3, sq3)
                                        else:
                                            pk0 = wp.dot(rq0, sq0)
                                            pk1 = wp.dot(rq1, sq1)
                                            pk2 = wp.dot(rq2, sq2)
                                            pk3 = wp.dot(rq3, sq3)
                                        # Transposed butterfly over the 4 lanes sharing a group: after
                                        # xor 2 a lane keeps 2 of its 4 partial sums, after xor 1 one,
                                        # that of group 2q + sub/4 summed over the 4 lanes.
                                        hi0 = wp.where(lo, pk0, pk2) + shfl_xor_float(wp.where(lo, pk2, pk0), 2)
                                        hi1 = wp.where(lo, pk1, pk3) + shfl_xor_float(wp.where(lo, pk3, pk1), 2)
                                        total = wp.where(even, hi0, hi1) + shfl_xor_float(wp.where(even, hi1, hi0), 1)
                                        if dq < nd:
                                            smem_float(acc_mode, (slot_g * nd + dq) * COOP_TILE + j, total * scale)
                            if wp.static(not quad):
                                for dd0 in range(0, nd, wp.static(unroll)):
                                    for u in range(wp.static(unroll)):
                                        # An unseen hypothesis weighs 0 and its taps are valid addresses, so
                                        # the unrolled hypotheses need no branch and their loads overlap.
                                        dd = wp.min(dd0 + u, nd - 1)
                                        tap_table(0, warp_id, dd, o_tab, w_tab, c_tab)
                                        at_corner = o_tab[0] < 0
                                        if at_corner:
                                            o_tab[0] = -1 - o_tab[0]
                                        s = (
                                            w_tab[0] * wp.static(load)(src, o_tab[0] * wp.static(chans) + e)
                                            + w_tab[1] * wp.static(load)(src, o_tab[1] * wp.static(chans) + e)
                                            + w_tab[2] * wp.static(load)(src, o_tab[2] * wp.static(chans) + e)
                                            + w_tab[3] * wp.static(load)(src, o_tab[3] * wp.static(chans) + e)
                                        )
                                        if at_corner:
                                            s2 = (
                                                w_tab[0] * wp.static(load)(src, c_tab[0] * wp.static(chans) + e)
                                                + w_tab[1] * wp.static(load)(src, c_tab[1] * wp.static(chans) + e)
                                                + w_tab[2] * wp.static(load)(src, c_tab[2] * wp.static(chans) + e)
                                                + w_tab[3] * wp.static(load)(src, c_tab[3] * wp.static(chans) + e)
                                            )
                                            s = (s + s2) * 0.5
                                        part = wp.float32(0.0)
                                        if fusion == 0:
                                            part = lane_dot(r, s)
                                        else:
                                            m = wp.where(w_tab[0] + w_tab[1] + w_tab[2] + w_tab[3] > 0.5, 1.0, 0.0)
                                            y = s - r * m
                                            part = lane_dot(y, y)
                                        part = group_sum(part, wp.static(lpg))
                                        if dd0 + u < nd and lane % wp.static(lpg) == 0:
                                            smem_float(
                                                acc_mode,
                                                ((lane / wp.static(lpg)) * nd + dd) * COOP_TILE + j,
                                                part * scale,
                                            )
            block_sync()
            orow = rrow
            if per_view != 0:
                orow = (b * num_views + vp) * num_faces + f
            for i in range(in_block, ntile, COOP_BLOCK):
                j = i % COOP_TILE
                q = i / COOP_TILE
                dd = q % nd
                g = q / nd
                p = p0 + j
                if p < npix:
                    n = smem_int(0, dd * COOP_TILE + j, 0)
                    val = smem_float(0, i, 0.0)
                    if n > 1:
                        val = val / float(n)
                    out[((orow * groups + g) * num_d + d0 + dd) * npix + p] = feat_dtype(val)
                    if g == 0:
                        valid[orow, d0 + dd, p] = wp.where(n > 0, wp.uint8(1), wp.uint8(0))
            block_sync()

    @wp.kernel(module="unique", enable_backward=False, grid_stride=False, launch_bounds=bwd_bounds)
    def coop_bwd(
        ref: wp.array(dtype=feat_dtype),
        src: wp.array(dtype=feat_dtype),
        src_valid: wp.array2d(dtype=wp.uint8),
        rot: wp.array(dtype=wp.mat33f),
        trans: wp.array(dtype=wp.vec3f),
        distances: wp.array4d(dtype=wp.float32),
        cube: int,
        width: int,
        height: int,
        num_views: int,
        groups: int,
        per_view: int,
        has_valid: int,
        fusion: int,
        tiles: int,
        chunks: int,
        d_chunk: int,
        grad_out: wp.array(dtype=feat_dtype),
        # outputs (accumulated into: zero them first)
        grad_ref: wp.array(dtype=wp.float32),
        grad_src: wp.array(dtype=wp.float32),
    ):
        grad_unit = feat_dtype(1.0)  # (names feat_dtype in the body, so the annotations can see it)
        tid = wp.tid()
        lane = tid % 32
        in_block = tid % COOP_BLOCK
        warp_id = in_block / 32
        t = tid / COOP_BLOCK
        tile = t % tiles
        t = t / tiles
        chunk = t % chunks
        t = t / chunks
        num_faces = wp.where(cube != 0, 6, 1)
        f = t % num_faces
        b = t / num_faces
        npix = distances.shape[3]
        num_d = distances.shape[2]
        p0 = tile * COOP_TILE
        d0 = chunk * d_chunk
        nd = wp.min(d_chunk, num_d - d0)
        rrow = b * num_faces + f
        ntile = groups * nd * COOP_TILE
        passes = wp.where(per_view != 0, num_views, 1)
        views_per_pass = wp.where(per_view != 0, 1, num_views)
        mean_views = per_view == 0 and num_views > 1
        scale = float(groups) / float(wp.static(chans))
        if fusion != 0:
            scale = scale * 0.5  # d/dy of y^2 / 4
        e = lane * wp.static(cpl)
        for vp in range(passes):
            if mean_views:  # the gradient of a mean over the sources that see the point
                for jj in range(COOP_TILE / COOP_WARPS):
                    j = warp_id + jj * COOP_WARPS
                    p = p0 + j
                    if p < npix:
                        ray = ref_ray(cube, f, p % width, p / width, width, height, wp.float32(0.0))
                        dist = distances[b, f, d0 + wp.min(lane, nd - 1), p]
                        n = count_seen(
                            cube, rot, trans, ray * dist, width, height, src_valid, b, num_views, num_faces, has_valid
                        )
                        if lane < nd:
                            smem_int(1, lane * COOP_TILE + j, n)
                block_sync()
            orow = rrow
            if per_view != 0:
                orow = (b * num_views + vp) * num_faces + f
            for i in range(in_block, ntile, COOP_BLOCK):
                j = i % COOP_TILE
                q = i / COOP_TILE
                dd = q % nd
                g = q / nd
                p = p0 + j
                val = wp.float32(0.0)
                if p < npix:
                    val = float(grad_out[((orow * groups + g) * num_d + d0 + dd) * npix + p] * grad_unit) * scale
                    if mean_views:
                        n = smem_int(0, dd * COOP_TILE + j, 0)
                        if n > 1:
                            val = val / float(n)
                smem_float(1, i, val)
            block_sync()
            for jj in range(COOP_TILE / COOP_WARPS):
                j = warp_id + jj * COOP_WARPS
                p = p0 + j
                if p < npix:
                    r = wp.static(load)(ref, (rrow * npix + p) * wp.static(chans) + e)
                    ray = ref_ray(cube, f, p % width, p / width, width, height, wp.float32(0.0))
                    dist = distances[b, f, d0 + wp.min(lane, nd - 1), p]
                    point = ray * dist
                    grad_r = lane_vec(0.0)
                    for vv in range(views_per_pass):
                        bv = b * num_views + vp + vv
                        srow = bv * num_faces
                        seen, faces, texels, w, corner = view_taps(
                            cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
                        )
                        if wp.static(not bwd_table):
                            seen_i = wp.where(seen and lane < nd, 1, 0)
                            corner_i = wp.where(corner, 1, 0)
                            o0 = (srow + faces[0]) * npix + texels[0]
                            o1 = (srow + faces[1]) * npix + texels[1]
                            o2 = (srow + faces[2]) * npix + texels[2]
                            o3 = (srow + faces[3]) * npix + texels[3]
                            o4 = (srow + faces[4]) * npix + texels[4]
                            o5 = (srow + faces[5]) * npix + texels[5]
                            o6 = (srow + faces[6]) * npix + texels[6]
                            o7 = (srow + faces[7]) * npix + texels[7]
                            for dd0 in range(0, nd, wp.static(unroll)):
                                for u in range(wp.static(unroll)):
                                    dd = dd0 + u
                                    lane_dd = wp.min(dd, 31)
                                    m = wp.float32(shfl_int(seen_i, lane_dd))
                                    if dd >= nd:
                                        m = wp.float32(0.0)
                                    slot = ((lane / wp.static(lpg)) * nd + wp.min(dd, nd - 1)) * COOP_TILE + j
                                    gg = smem_float(0, slot, 0.0) * m
                                    w0 = shfl_float(w[0], lane_dd)
                                    w1 = shfl_float(w[1], lane_dd)
                                    w2 = shfl_float(w[2], lane_dd)
                                    w3 = shfl_float(w[3], lane_dd)
                                    t0 = shfl_int(o0, lane_dd) * wp.static(chans) + e
                                    t1 = shfl_int(o1, lane_dd) * wp.static(chans) + e
                                    t2 = shfl_int(o2, lane_dd) * wp.static(chans) + e
                                    t3 = shfl_int(o3, lane_dd) * wp.static(chans) + e
                                    at_corner = shfl_int(corner_i, lane_dd) != 0
                                    t4 = shfl_int(o4, lane_dd) * wp.static(chans) + e
                                    t5 = shfl_int(o5, lane_dd) * wp.static(chans) + e
                                    t6 = shfl_int(o6, lane_dd) * wp.static(chans) + e
                                    t7 = shfl_int(o7, lane_dd) * wp.static(chans) + e
                                    s = (
                                        w0 * wp.static(load)(src, t0)
                                        + w1 * wp.static(load)(src, t1)
                                        + w2 * wp.static(load)(src, t2)
                                        + w3 * wp.static(load)(src, t3)
                                    )
                                    if at_corner:
                                        s2 = (
                                            w0 * wp.static(load)(src, t4)
                                            + w1 * wp.static(load)(src, t5)
                                            + w2 * wp.static(load)(src, t6)
                                            + w3 * wp.static(load)(src, t7)
                                        )
                                        s = (s + s2) * 0.5
                                    ds = r * gg
                                    if fusion == 0:
                                        grad_r += s * gg
                                    else:
                                        ds = (s - r) * gg
                                        grad_r -= ds
                                    if m > 0.0:  # warp-uniform: skip the atomics of unseen hypotheses
                                        if at_corner:
                                            ds = ds * 0.5
                                            wp.static(red)(grad_src, t4, ds * w0)
                                            wp.static(red)(grad_src, t5, ds * w1)
                                            wp.static(red)(grad_src, t6, ds * w2)
                                            wp.static(red)(grad_src, t7, ds * w3)
                                        wp.static(red)(grad_src, t0, ds * w0)
                                        wp.static(red)(grad_src, t1, ds * w1)
                                        wp.static(red)(grad_src, t2, ds * w2)
                                        wp.static(red)(grad_src, t3, ds * w3)
                        if wp.static(bwd_table):
                            m_own = wp.where(seen and lane < nd, 1.0, 0.0)
                            o_tab = wp.vec4i(
                                (srow + faces[0]) * npix + texels[0],
                                (srow + faces[1]) * npix + texels[1],
                                (srow + faces[2]) * npix + texels[2],
                                (srow + faces[3]) * npix + texels[3],
                            )
                            if corner:
                                o_tab[0] = -1 - o_tab[0]
                            w_tab = wp.vec4f(w[0] * m_own, w[1] * m_own, w[2] * m_own, w[3] * m_own)
                            c_tab = wp.vec4i(
                                (srow + faces[4]) * npix + texels[4],
                                (srow + faces[5]) * npix + texels[5],
                                (srow + faces[6]) * npix + texels[6],
                                (srow + faces[7]) * npix + texels[7],
                            )
                            tap_table(1, warp_id, lane, o_tab, w_tab, c_tab)
                            if wp.static(reuse):
                                last = wp.vec4i(-1)  # the taps held in v0..v3
                                v0 = lane_vec(0.0)
                                v1 = lane_vec(0.0)
                                v2 = lane_vec(0.0)
                                v3 = lane_vec(0.0)
                                run = wp.vec4i(-1)  # the taps whose gradients a0..a3 hold
                                a0 = lane_vec(0.0)
                                a1 = lane_vec(0.0)
                                a2 = lane_vec(0.0)
                                a3 = lane_vec(0.0)
                                for dd in range(nd):
                                    tap_table(0, warp_id, dd, o_tab, w_tab, c_tab)
                                    if w_tab[0] + w_tab[1] + w_tab[2] + w_tab[3] > 0.5:  # warp-uniform
                                        gg = smem_float(0, ((lane / wp.static(lpg)) * nd + dd) * COOP_TILE + j, 0.0)
                                        at_corner = o_tab[0] < 0
                                        if at_corner:
                                            o_tab[0] = -1 - o_tab[0]
                                        if not same_taps(o_tab, last):
                                            v0 = wp.static(load)(src, o_tab[0] * wp.static(chans) + e)
                                            v1 = wp.static(load)(src, o_tab[1] * wp.static(chans) + e)
                                            v2 = wp.static(load)(src, o_tab[2] * wp.static(chans) + e)
                                            v3 = wp.static(load)(src, o_tab[3] * wp.static(chans) + e)
                                            last = o_tab
                                        s = w_tab[0] * v0 + w_tab[1] * v1 + w_tab[2] * v2 + w_tab[3] * v3
                                        if at_corner:
                                            s2 = (
                                                w_tab[0] * wp.static(load)(src, c_tab[0] * wp.static(chans) + e)
                                                + w_tab[1] * wp.static(load)(src, c_tab[1] * wp.static(chans) + e)
                                                + w_tab[2] * wp.static(load)(src, c_tab[2] * wp.static(chans) + e)
                                                + w_tab[3] * wp.static(load)(src, c_tab[3] * wp.static(chans) + e)
                                            )
                                            s = (s + s2) * 0.5
                                        ds = r * gg
                                        if fusion == 0:
                                            grad_r += s * gg
                                        else:
                                            ds = (s - r) * gg
                                            grad_r -= ds
                                        if at_corner or not same_taps(o_tab, run):
                                            if run[0] >= 0:  # scatter the finished run
                                                wp.static(red)(grad_src, run[0] * wp.static(chans) + e, a0)
                                                wp.static(red)(grad_src, run[1] * wp.static(chans) + e, a1)
                                                wp.static(red)(grad_src, run[2] * wp.static(chans) + e, a2)
                                                wp.static(red)(grad_src, run[3] * wp.static(chans) + e, a3)
                                            run = o_tab
                                            a0 = lane_vec(0.0)
                                            a1 = lane_vec(0.0)
                                            a2 = lane_vec(0.0)
                                            a3 = lane_vec(0.0)
                                        if at_corner:
                                            # half to each texel set; the run restarts with the main taps
                                            ds = ds * 0.5
                                            wp.static(red)(grad_src, c_tab[0] * wp.static(chans) + e, ds * w_tab[0])
                                            wp.static(red)(grad_src, c_tab[1] * wp.static(chans) + e, ds * w_tab[1])
                                            wp.static(red)(grad_src, c_tab[2] * wp.static(chans) + e, ds * w_tab[2])
                                            wp.static(red)(grad_src, c_tab[3] * wp.static(chans) + e, ds * w_tab[3])
                                        a0 += ds * w_tab[0]
                                        a1 += ds * w_tab[1]
                                        a2 += ds * w_tab[2]
                                        a3 += ds * w_tab[3]
                                if run[0] >= 0:
                                    wp.static(red)(grad_src, run[0] * wp.static(chans) + e, a0)
                                    wp.static(red)(grad_src, run[1] * wp.static(chans) + e, a1)
                                    wp.static(red)(grad_src, run[2] * wp.static(chans) + e, a2)
                                    wp.static(red)(grad_src, run[3] * wp.static(chans) + e, a3)
                            if wp.static(not reuse):
                                for dd0 in range(0, nd, wp.static(unroll)):
                                    for u in range(wp.static(unroll)):
                                        dd = wp.min(dd0 + u, nd - 1)
                                        tap_table(0, warp_id, dd, o_tab, w_tab, c_tab)
                                        seen_dd = w_tab[0] + w_tab[1] + w_tab[2] + w_tab[3] > 0.5
                                        if dd0 + u < nd and seen_dd:  # warp-uniform
                                            slot = ((lane / wp.static(lpg)) * nd + dd) * COOP_TILE + j
                                            gg = smem_float(0, slot, 0.0)
                                            at_corner = o_tab[0] < 0
                                            if at_corner:
                                                o_tab[0] = -1 - o_tab[0]
                                            t0 = o_tab[0] * wp.static(chans) + e
                                            t1 = o_tab[1] * wp.static(chans) + e
                                            t2 = o_tab[2] * wp.static(chans) + e
                                            t3 = o_tab[3] * wp.static(chans) + e
                                            t4 = c_tab[0] * wp.static(chans) + e
                                            t5 = c_tab[1] * wp.static(chans) + e
                                            t6 = c_tab[2] * wp.static(chans) + e
                                            t7 = c_tab[3] * wp.static(chans) + e
                                            s = (
                                                w_tab[0] * wp.static(load)(src, t0)
                                                + w_tab[1] * wp.static(load)(src, t1)
                                                + w_tab[2] * wp.static(load)(src, t2)
                                                + w_tab[3] * wp.static(load)(src, t3)
                                            )
                                            if at_corner:
                                                s2 = (
                                                    w_tab[0] * wp.static(load)(src, t4)
                                                    + w_tab[1] * wp.static(load)(src, t5)
                                                    + w_tab[2] * wp.static(load)(src, t6)
                                                    + w_tab[3] * wp.static(load)(src, t7)
                                                )
                                                s = (s + s2) * 0.5
                                            ds = r * gg
                                            if fusion == 0:
                                                grad_r += s * gg
                                            else:
                                                ds = (s - r) * gg
                                                grad_r -= ds
                                            if at_corner:
                                                ds = ds * 0.5
                                                wp.static(red)(grad_src, t4, ds * w_tab[0])
                                                wp.static(red)(grad_src, t5, ds * w_tab[1])
                                                wp.static(red)(grad_src, t6, ds * w_tab[2])
                                                wp.static(red)(grad_src, t7, ds * w_tab[3])
                                            wp.static(red)(grad_src, t0, ds * w_tab[0])
                                            wp.static(red)(grad_src, t1, ds * w_tab[1])
                                            wp.static(red)(grad_src, t2, ds * w_tab[2])
                                            wp.static(red)(grad_src, t3, ds * w_tab[3])
                    wp.static(red)(grad_ref, (rrow * npix + p) * wp.static(chans) + e, grad_r)
            block_sync()

    for kernel in (coop_fwd, coop_bwd):
        # always launched with COOP_BLOCK threads per block: part of the module's cache key, so a
        # kernel compiled ahead of time (bench/precompile.py) is the one a launch looks for
        kernel.module.options["block_dim"] = COOP_BLOCK
    return coop_fwd, coop_bwd


# ------------------------------------------------------------------- texel-correlation sweep
# Group-wise correlation is linear in the sampled feature, so a hypothesis' bilinear sample
# need never be formed: <r_g, sum_k w_k s_k> = sum_k w_k <r_g, s_k>. A pixel's hypotheses tap
# far fewer distinct texels than taps (at a pose like the benchmark's: 57 of 192 a pixel over 48
# hypotheses; far hypotheses move less than a texel, neighbours share a column or a row), so
# the texel kernels gather the distinct texels of a warp's hypotheses in a shared-memory hash
# table, correlate each once with the reference (one coalesced 512-byte load per texel at C=128,
# a transposed butterfly leaving lane 4g + q with group g of texel q of a batch of four), and
# blend the per-texel correlations with each hypothesis' weights. Forward only: a backward on the
# same table (one load and one vector atomic per distinct texel) measured slower than the
# cooperative reuse backward (bench/RESULTS.md). gwc only (variance is quadratic in the sample)
# and G = 8 (four lanes a group); the cooperative kernels cover everything else.

TEX_GROUPS = 8
TEX_MAX_D = COOP_SMEM_FLOATS // (TEX_GROUPS * COOP_TILE)  # hypotheses a pass sweeps: 24
TEX_LIST = 8 * TEX_MAX_D  # distinct texels a pass can meet: 8 taps (4 + 4 past a cube corner) each
TEX_HASH_BITS = 8
TEX_HASH = 1 << TEX_HASH_BITS  # open-addressing slots, more than TEX_LIST so probing ends
# Distinct texels whose correlations a warp holds at once; a unit that lists more takes another
# round of blends. At the benchmark's rotated pose 23 % of the units list more than 32, 1.1 % more
# than 64 (43 and 9 % aligned); 64 against 32: 1.01-1.02x in the op's float32 ERP forward on an
# H100, for 4 KB more shared memory a block (bench/RESULTS.md, 2026-12-14 17:50 UTC).
TEX_ROUND = 64
TEX_MAX_KEYS = 1 << 23  # texel keys (face * pixels + texel) are stored as key << 8 | index
# Pixels a texel-forward block sweeps: half the cooperative kernels' tile, so a launch has twice
# the blocks (3.9 waves on an H100 at ERP 96x256, B=1, instead of 2.3, whose last third-full wave
# left SMs idle) and its output tile takes 12 KB of shared memory instead of 24 (bench/RESULTS.md).
TEX_TILE = 16


@wp.func_native(
    _ON_CUDA.format(
        cuda=f"""__shared__ int htab[{COOP_WARPS}][{TEX_HASH}];
__shared__ __align__(16) int tlist[{COOP_WARPS}][{TEX_LIST + 8}];
__shared__ int tcount[{COOP_WARPS}];
int* h = htab[warp];
if (mode == 0) {{
    __syncwarp();
    for (int i = a; i < {TEX_HASH}; i += 32) h[i] = -1;
    if (a == 0) tcount[warp] = 0;
    __syncwarp();
    return wp::vec_t<4, wp::int32>(0, 0, 0, 0);
}}
if (mode == 1) {{
    // every lane of the warp inserts its four keys at once; a new texel's dense index is the
    // warp's count so far plus its rank among the winners before it (ballots, not an atomic
    // counter). A key equal to an earlier one, of this lane or another, finds its claimed slot.
    const unsigned int below = (1u << (threadIdx.x & 31)) - 1u;
    int key[4];
    unsigned int s[4];
    bool pend[4];
    int res[4];
#pragma unroll
    for (int k = 0; k < 4; ++k) {{
        key[k] = a4[k];
        pend[k] = key[k] >= 0;
        s[k] = ((unsigned int)key[k] * 2654435761u) >> {32 - TEX_HASH_BITS};
        res[k] = -1;
    }}
    int n = tcount[warp];
    while (true) {{
        bool more = false;
#pragma unroll
        for (int k = 0; k < 4; ++k) {{
            int cur = 0;
            if (pend[k]) cur = atomicCAS(h + s[k], -1, (key[k] << 8) | 255);
            const bool won = pend[k] && cur == -1;
            const unsigned int wm = __ballot_sync(0xffffffffu, won);
            if (won) {{
                const int id = n + __popc(wm & below);
                h[s[k]] = (key[k] << 8) | id;
                tlist[warp][id] = key[k];
                res[k] = (int)s[k];
                pend[k] = false;
            }} else if (pend[k] && (cur >> 8) == key[k]) {{
                res[k] = (int)s[k];
                pend[k] = false;
            }} else if (pend[k]) {{
                s[k] = (s[k] + 1) & {TEX_HASH - 1};
            }}
            n += __popc(wm);
            more = more || pend[k];
        }}
        if (!__any_sync(0xffffffffu, more)) break;
    }}
    if ((threadIdx.x & 31) == 0) tcount[warp] = n;
    __syncwarp();
    return wp::vec_t<4, wp::int32>(res[0], res[1], res[2], res[3]);
}}
if (mode == 2) return wp::vec_t<4, wp::int32>(a < 0 ? -1 : (h[a] & 255), 0, 0, 0);
if (mode == 3) {{
    const int n = tcount[warp];
    if (a < 8 && n > 0) tlist[warp][n + a] = tlist[warp][0];
    __syncwarp();
    return wp::vec_t<4, wp::int32>(n, 0, 0, 0);
}}
if (mode == 5) {{
    // every slot a unit filled is some lane's won or found slot, so clearing the lanes' own slots
    // empties the table (after mode 3's __syncwarp: every lane has done its lookups)
#pragma unroll
    for (int k = 0; k < 4; ++k) if (a4[k] >= 0) h[a4[k]] = -1;
    if (a == 0) tcount[warp] = 0;
    return wp::vec_t<4, wp::int32>(0, 0, 0, 0);
}}
const int4 k = reinterpret_cast<const int4*>(tlist[warp])[a >> 2];  // mode 4
return wp::vec_t<4, wp::int32>(k.x, k.y, k.z, k.w);""",
        cpu="return wp::vec_t<4, wp::int32>(-1, -1, -1, -1);",
    )
)
def texel_table_native(mode: int, warp: int, a: int, a4: wp.vec4i) -> wp.vec4i:
    """A warp's table of the distinct texels its hypotheses tap; element 0 of the result holds a
    mode's answer. Modes: 0 clears it (every lane, a = lane; once, before a warp's first unit);
    1 inserts the four keys a4 (each skipped when < 0; every lane of the warp calling at once) and
    returns their slots; after a warp_sync, 2 turns a slot into the texel's dense index (-1 for a
    skipped key), 3 returns the number n of distinct texels after padding the list's entries
    n .. n + 7 with a valid key (every lane, a = lane), 4 returns the keys of dense indices
    a .. a + 3 (a a multiple of 4), 5 empties the slots a4 that mode 1 returned and resets the
    count (every lane, a = lane, after mode 3; a warp_sync before the next insert)."""
    ...


@wp.func
def texel_table(mode: int, warp: int, a: int) -> wp.vec4i:
    """`texel_table_native` in a mode of one key (every mode but 1)."""
    return texel_table_native(mode, warp, a, wp.vec4i(-1))


@wp.func
def texel_insert(warp: int, keys: wp.vec4i) -> wp.vec4i:
    """Insert a lane's four keys (each skipped when < 0) into its warp's texel table, every lane of
    the warp calling at once -> their slots (-1 for a skipped key)."""
    return texel_table_native(1, warp, 0, keys)


# A warp's per-texel correlations: groups 0-3 and 4-7 of a texel in two arrays of 16-byte rows,
# the second shifted by 16 banks. A blend's 16-byte read of row i then lands on bank group i % 8
# (eight lanes a phase, so distinct rows rarely collide; equal rows broadcast), and a batch's 32
# writes (4 texels x 8 groups) cover 32 distinct banks. A round's batches start at multiples of
# the batch (4 or 8, dividing TEX_ROUND), so even the unconditional writes stay below TEX_ROUND
# rows; the 8 spare rows are the layout that ran on the GPUs (1.25 KB a block; dropping them is
# untimed).
TEX_ROWS = TEX_ROUND + 8
TEX_HI = TEX_ROWS * 4 + 16  # floats from a warp's first half-table to its second (16 banks on)


@wp.func_native(
    _ON_CUDA.format(
        cuda=f"""__shared__ float4 ctab2[{COOP_WARPS}][{(TEX_HI + TEX_ROWS * 4) // 4}];
float* t = reinterpret_cast<float*>(ctab2[warp]);
if (mode == 1) {{ t[i] = x; return x; }}
const float4 a = ctab2[warp][i];
const float4 b = ctab2[warp][i + {TEX_HI // 4}];
lo = wp::vec_t<4, wp::float32>(a.x, a.y, a.z, a.w);
hi = wp::vec_t<4, wp::float32>(b.x, b.y, b.z, b.w);
return x;""",
        cpu="return x;",
    )
)
def texel_values(mode: int, warp: int, i: int, x: wp.float32, lo: wp.ref[wp.vec4f], hi: wp.ref[wp.vec4f]) -> wp.float32:
    """A warp's (TEX_ROUND, 8) per-texel, per-group correlations: mode 0 reads row i into lo
    (groups 0-3) and hi (4-7), 1 writes float i of the table (`texel_slot`) = x."""
    ...


@wp.func
def texel_slot(row: int, lane_off: int) -> int:
    """The float of `texel_values` where lane (q, grp) of a batch whose first texel is row `row`
    writes its correlation; lane_off = 4 q + grp % 4, plus TEX_HI for groups 4-7."""
    return 4 * row + lane_off


@wp.func
def tile_slot(row: int, j: int) -> int:
    """Index of pixel j (< TEX_TILE = 16) of the texel forward's tile row `row`: two rows share the
    32 banks, and the pixel is XORed with row / 2, so a warp writing one pixel of 32 consecutive
    rows hits 32 distinct banks (plain row * 16 + j: 16 rows in one bank), and a warp reading 16
    pixels of two consecutive rows too."""
    return row * TEX_TILE + (j ^ ((row >> 1) & (TEX_TILE - 1)))


@wp.func_native(_block_array("float", "ttile", TEX_GROUPS * TEX_MAX_D * TEX_TILE))
def texel_tile(mode: int, i: int, x: wp.float32) -> wp.float32:
    """The texel forward's (G, hypotheses, TEX_TILE) output tile: mode 0 reads, 1 writes x, 2 adds x."""
    ...


@wp.func_native(_block_array("int", "tcounts", TEX_MAX_D * TEX_TILE))
def texel_counts(mode: int, i: int, x: int) -> int:
    """The texel forward's (hypotheses, TEX_TILE) counts of the sources that saw a point; modes as
    `texel_tile`'s."""
    ...


@wp.func_native(_ON_CUDA.format(cuda="__syncwarp();", cpu=""))
def warp_sync(): ...


@wp.func_native(_ON_CUDA.format(cuda="return rsqrtf(x);", cpu="return 1.0f / sqrtf(x);"))
def rsqrt_f32(x: wp.float32) -> wp.float32: ...


@wp.func
def erp_view_taps_lean(
    rot: wp.mat33f,
    trans: wp.vec3f,
    point: wp.vec3f,
    width: int,
    height: int,
    src_valid: wp.array2d(dtype=wp.uint8),
    row: int,
    has_valid: int,
):
    """`view_taps` for an ERP source in float32, in fewer instructions (the texel forward's
    projection): one reciprocal square root instead of a length and two divisions, the texel
    coordinates as one multiply-add from each angle, the pole and seam wraps once per row and
    column. The same taps and weights up to float32 rounding (a few ulps of the coordinates); so
    `seen` may differ under a mask where rounding moves a zero-weight tap onto another texel, as it
    may between float32 and float64 `view_taps`."""
    q = rot * point + trans
    r2 = wp.dot(q, q)
    seen = r2 > MIN_SOURCE_RANGE * MIN_SOURCE_RANGE and wp.isfinite(r2)
    if not seen:  # any direction keeps the arithmetic finite; the taps are never read
        q = wp.vec3f(0.0, 0.0, 1.0)
        r2 = 1.0
    fw = float(width)
    fh = float(height)
    lon = wp.atan2(q[0], q[2])
    theta = wp.acos(wp.clamp(-q[1] * rsqrt_f32(r2), -1.0, 1.0))
    px = lon * (fw / (2.0 * wp.pi)) + (0.5 * fw - 0.5)
    if px >= fw - 0.5:  # atan2 may return +pi; the meridian belongs to u = -1
        px = px - fw
    px = wp.clamp(px, -0.5, fw - 0.5)
    py = wp.clamp(theta * (fh / wp.pi) - 0.5, -0.5, fh - 0.5)
    fx = wp.floor(px)
    fy = wp.floor(py)
    x0 = int(fx)
    y0 = int(fy)
    ax = px - fx
    ay = py - fy
    weights = wp.vec4f((1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay)
    # rows y0 and y0 + 1; one past the top or bottom continues across the pole, half a turn on
    ya = y0
    sa = int(0)  # noqa: UP018 (Warp: assigned in a branch, so declared dynamic)
    if ya < 0:
        ya = -1 - ya
        sa = width / 2
    yb = y0 + 1
    sb = int(0)  # noqa: UP018
    if yb >= height:
        yb = 2 * height - 1 - yb
        sb = width / 2
    texels = vec8i()
    for k in range(4):
        yy = wp.where(k < 2, ya, yb)
        xx = x0 + k % 2 + wp.where(k < 2, sa, sb)  # in [-1, 3 width / 2]: one wrap suffices
        if xx < 0:
            xx = xx + width
        elif xx >= width:
            xx = xx - width
        texels[k] = yy * width + xx
        texels[k + 4] = texels[k]
    if has_valid != 0 and seen:
        for k in range(4):
            if src_valid[row, texels[k]] == wp.uint8(0):
                seen = False
    return seen, vec8i(), texels, weights, False


@wp.func
def texel_keys(
    live: bool,
    corner: bool,
    faces: vec8i,
    texels: vec8i,
    w: wp.vec4f,
    npix: int,
    warp: int,
    corners: int,
):
    """Insert a hypothesis' taps into its warp's texel table (every lane of the warp calling)
    -> slots of the 4 main taps and of the 4 taps past a cube corner (-1: no texel: unseen, zero
    weight, or no corner); `corners` 0 skips the corner taps (an ERP has none)."""
    keys = wp.vec4i(-1)
    for k in range(4):
        if live and w[k] > 0.0:
            keys[k] = faces[k] * npix + texels[k]
    so = texel_insert(warp, keys)
    sc = wp.vec4i(-1)
    if corners != 0:
        for k in range(4):
            keys[k] = -1
            if live and corner and w[k] > 0.0:
                keys[k] = faces[k + 4] * npix + texels[k + 4]
        sc = texel_insert(warp, keys)
    return so, sc


@wp.func
def texel_block(blk: int, tiles: int, big: int, small_quads: int):
    """(row, first quad, quads) of block `blk` of the texel forward: a row is one (sample, face,
    hypothesis chunk) of `tiles` tiles of 4 quads of 4 pixels. Blocks below `big` (all of them
    where `small_quads` is 0) sweep a tile each; the rest sweep `small_quads` quads each, row by
    row from quad 4 * big on, so that the last wave's blocks are shorter
    (ops.sweep.texel_schedule)."""
    row = blk / tiles
    q0 = (blk % tiles) * 4
    nq = 4
    if small_quads > 0 and blk >= big:
        row_quads = 4 * tiles
        row = (4 * big) / row_quads
        first = (4 * big) % row_quads  # where the small blocks start in that row
        j = blk - big
        in_first = (row_quads - first + small_quads - 1) / small_quads
        if j < in_first:
            q0 = first + small_quads * j
        else:
            j = j - in_first
            per_row = (row_quads + small_quads - 1) / small_quads
            row = row + 1 + j / per_row
            q0 = (j % per_row) * small_quads
        nq = wp.min(small_quads, row_quads - q0)
    return row, q0, nq


@functools.cache
def texel_forward(
    feat_dtype: type,
    cpl: int,
    cube_map: bool,
    min_blocks: int = 0,
    batch: int = 4,
    fast_math: bool = False,
    loads_first: bool = False,
) -> wp.Kernel:
    """The texel-correlation forward, gwc with G = 8, C = 32 * cpl (cpl in 1, 2, 4), float16 or
    float32 channels-last features; arguments, layouts and launch as `coop_kernels`' forward
    (`fusion` must be 0; launch with d_chunk <= TEX_MAX_D, TEX_TILE = `tile_pixels(kernel)` pixels
    a block and faces * pixels < TEX_MAX_KEYS), plus `big` and `small_quads` after `d_chunk`: the
    block schedule (`texel_block`; `small_quads` = 0 and one block a tile for the plain one).
    `batch`: distinct texels the forward loads per step (4 or 8: more loads in flight, more registers);
    `min_blocks` as `coop_kernels`'; `fast_math`: the forward's projection with the GPU's approximate
    trigonometry and division (errors of a few float32 ulps on the directions, far below a texel);
    `loads_first`: a step issues all its loads before its first correlations (the compiler then
    keeps every load of a step in flight; which order is faster depends on the dtype,
    bench/RESULTS.md).

    Its shared memory is free of bank conflicts (`tile_slot`, `texel_values`); each warp computes
    its pixels' reference rays once, in a few lanes; an ERP source projects through
    `erp_view_taps_lean`; the blend's table reads and the batches' correlation writes are
    predicated, not branched (together 1.32-1.37x on an H100). Its blocks sweep 16 pixels
    (TEX_TILE); a warp inserts a hypothesis' four taps in one pass and numbers its new texels by
    ballots instead of an atomic counter, loads a batch's four keys in one 16-byte read, and
    addresses texels and output with compile-time element sizes (with the op's settings another
    1.32-1.36x, then 1.06-1.10x), in float32 issues a step's loads first (1.07x), after a unit
    clears only the hash slots its keys took (1.034x in float32), and holds 64 texels' correlations
    a round (TEX_ROUND; bench/RESULTS.md)."""
    if batch not in (4, 8):
        raise ValueError(f"batch must be 4 or 8, got {batch}")
    if (feat_dtype, cpl) not in _LOADS:
        raise ValueError(
            f"texel_forward: feat_dtype must be wp.float16 or wp.float32 and cpl 1, 2 or 4, got {feat_dtype}, {cpl}"
        )
    load = _LOADS[(feat_dtype, cpl)]
    load_row = _ROW_LOADS[(feat_dtype, cpl)]
    store = _STORES[feat_dtype]
    chans = 32 * cpl
    bounds = (COOP_BLOCK, min_blocks) if min_blocks > 0 else COOP_BLOCK
    per_warp = TEX_TILE // COOP_WARPS  # pixels a warp sweeps
    rows_per_warp = 32 // TEX_TILE  # tile rows a warp writes out at once

    # the options belong to the kernel's module: passed here they are part of its hash, so kernels
    # that differ only in them are distinct kernels (set afterwards, the last call's would win)
    options = {"block_dim": COOP_BLOCK, "fast_math": fast_math}

    @wp.kernel(module="unique", enable_backward=False, grid_stride=False, launch_bounds=bounds, module_options=options)
    def texel_fwd(
        ref: wp.array(dtype=feat_dtype),
        src: wp.array(dtype=feat_dtype),
        src_valid: wp.array2d(dtype=wp.uint8),
        rot: wp.array(dtype=wp.mat33f),
        trans: wp.array(dtype=wp.vec3f),
        distances: wp.array4d(dtype=wp.float32),
        cube: int,
        width: int,
        height: int,
        num_views: int,
        groups: int,
        per_view: int,
        has_valid: int,
        fusion: int,
        tiles: int,
        chunks: int,
        d_chunk: int,
        big: int,
        small_quads: int,
        # outputs
        out: wp.array(dtype=feat_dtype),
        valid: wp.array3d(dtype=wp.uint8),
    ):
        tid = wp.tid()
        lane = tid % 32
        in_block = tid % COOP_BLOCK
        warp_id = in_block / 32
        # the block's pixels: a tile, or fewer quads of 4 pixels (one a warp) in the blocks that
        # balance the last wave (`big`, `small_quads`: ops.sweep.texel_schedule)
        row, q0, nq = texel_block(tid / COOP_BLOCK, tiles, big, small_quads)
        chunk = row % chunks
        t = row / chunks
        # the representation is fixed per kernel, so the other's projection code is not compiled in
        rep = wp.static(1 if cube_map else 0)
        num_faces = wp.static(6 if cube_map else 1)
        f = t % num_faces
        b = t / num_faces
        npix = distances.shape[3]
        num_d = distances.shape[2]
        p0 = q0 * 4
        p_end = wp.min(npix, p0 + 4 * nq)
        d0 = chunk * d_chunk
        nd = wp.min(d_chunk, num_d - d0)
        rrow = b * num_faces + f
        ntile = TEX_GROUPS * nd * TEX_TILE
        passes = wp.where(per_view != 0, num_views, 1)
        views_per_pass = wp.where(per_view != 0, 1, num_views)
        scale = float(TEX_GROUPS) / float(wp.static(chans))
        e = lane * wp.static(cpl)
        grp = lane / 4  # the group whose channels this lane holds
        q = lane % 4  # after the butterfly: the texel of a batch of four whose correlation it holds
        lo = q < 2
        even = q % 2 == 0
        acc_mode = wp.where(views_per_pass == 1, 1, 2)  # shared-tile writes, or adds over sources
        lane_off = 4 * q + grp % 4 + wp.where(grp >= 4, TEX_HI, 0)
        # the reference rays of the warp's pixels, lane i holding pixel warp_id + 4 i's, handed out
        # by shuffles: one ray computation for all of them, where every lane would otherwise
        # compute the same ray for each
        pr = wp.min(p0 + warp_id + (lane % wp.static(per_warp)) * COOP_WARPS, npix - 1)
        ray_lane = ref_ray(rep, f, pr % width, pr / width, width, height, wp.float32(0.0))
        # the hash table is cleared once here; after each unit its lanes empty only the slots their
        # keys took (mode 5): 4 stores a lane instead of the 256-slot sweep and its warp syncs
        texel_table(0, warp_id, lane)[0]
        val = wp.float32(0.0)
        vlo = wp.vec4f(0.0)
        vhi = wp.vec4f(0.0)
        for vp in range(passes):
            if views_per_pass > 1:  # sources add into the tile; one source writes all of it
                for i in range(in_block, ntile, COOP_BLOCK):
                    texel_tile(1, i, 0.0)
                for i in range(in_block, nd * TEX_TILE, COOP_BLOCK):
                    texel_counts(1, i, 0)
            block_sync()
            for jj in range(nq):  # a dynamic loop: unrolled, it spills
                j = warp_id + jj * COOP_WARPS
                p = p0 + j
                if p < p_end:
                    r = wp.static(load)(ref, (rrow * npix + p) * wp.static(chans) + e)
                    ray = wp.vec3f(
                        shfl_float(ray_lane[0], jj), shfl_float(ray_lane[1], jj), shfl_float(ray_lane[2], jj)
                    )
                    dist = distances[b, f, d0 + wp.min(lane, nd - 1), p]
                    point = ray * dist
                    for vv in range(views_per_pass):
                        bv = b * num_views + vp + vv
                        srow = bv * num_faces
                        if wp.static(not cube_map):
                            seen, faces, texels, w, corner = erp_view_taps_lean(
                                rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
                            )
                        else:
                            seen, faces, texels, w, corner = view_taps(
                                rep, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
                            )
                        live = seen and lane < nd
                        if lane < nd:
                            texel_counts(acc_mode, tile_slot(lane, j), wp.where(live, 1, 0))
                        warp_sync()  # the last unit's mode-5 clears and count reset
                        so, sc = texel_keys(live, corner, faces, texels, w, npix, warp_id, wp.static(rep))
                        warp_sync()
                        io = wp.vec4i(
                            texel_table(2, warp_id, so[0])[0],
                            texel_table(2, warp_id, so[1])[0],
                            texel_table(2, warp_id, so[2])[0],
                            texel_table(2, warp_id, so[3])[0],
                        )
                        ic = wp.vec4i(
                            texel_table(2, warp_id, sc[0])[0],
                            texel_table(2, warp_id, sc[1])[0],
                            texel_table(2, warp_id, sc[2])[0],
                            texel_table(2, warp_id, sc[3])[0],
                        )
                        n_u = texel_table(3, warp_id, lane)[0]  # and the list padded past its end
                        texel_table_native(5, warp_id, lane, so)
                        if wp.static(cube_map):
                            texel_table_native(5, warp_id, lane, sc)
                        wo = w * wp.where(corner, 0.5, 1.0)  # past a corner, a tap is the mean of two texels
                        wc = w * 0.5
                        lane0 = srow * npix * wp.static(chans) + e  # this lane's channels of texel 0
                        acc_lo = wp.vec4f(0.0)
                        acc_hi = wp.vec4f(0.0)
                        for base in range(0, n_u, TEX_ROUND):
                            top = wp.min(n_u, base + TEX_ROUND)
                            for u0 in range(base, top, wp.static(batch)):
                                # entries past the list's end hold a valid key; the rows past `top`
                                # they write hold values no tap reads
                                kv = texel_table(4, warp_id, u0)
                                t0 = wp.static(load_row)(src, lane0, kv[0], wp.static(chans))
                                t1 = wp.static(load_row)(src, lane0, kv[1], wp.static(chans))
                                t2 = wp.static(load_row)(src, lane0, kv[2], wp.static(chans))
                                t3 = wp.static(load_row)(src, lane0, kv[3], wp.static(chans))
                                if wp.static(not loads_first):
                                    ca = quad_dots(r, t0, t1, t2, t3)
                                if wp.static(batch == 8):
                                    kv = texel_table(4, warp_id, u0 + 4)
                                    t4 = wp.static(load_row)(src, lane0, kv[0], wp.static(chans))
                                    t5 = wp.static(load_row)(src, lane0, kv[1], wp.static(chans))
                                    t6 = wp.static(load_row)(src, lane0, kv[2], wp.static(chans))
                                    t7 = wp.static(load_row)(src, lane0, kv[3], wp.static(chans))
                                    val = quad_sums(quad_dots(r, t4, t5, t6, t7), lo, even)
                                    texel_values(1, warp_id, texel_slot(u0 + 4 - base, lane_off), val, vlo, vhi)
                                if wp.static(loads_first):
                                    ca = quad_dots(r, t0, t1, t2, t3)
                                val = quad_sums(ca, lo, even)
                                texel_values(1, warp_id, texel_slot(u0 - base, lane_off), val, vlo, vhi)
                            warp_sync()
                            for k in range(4):
                                # read a row in range, keep it only for this round's taps: selects, not branches
                                inr = io[k] >= base and io[k] < top
                                texel_values(0, warp_id, wp.clamp(io[k] - base, 0, TEX_ROUND - 1), val, vlo, vhi)
                                acc_lo = wp.where(inr, acc_lo + wo[k] * vlo, acc_lo)
                                acc_hi = wp.where(inr, acc_hi + wo[k] * vhi, acc_hi)
                                if ic[k] >= base and ic[k] < top:
                                    texel_values(0, warp_id, ic[k] - base, val, vlo, vhi)
                                    acc_lo += wc[k] * vlo
                                    acc_hi += wc[k] * vhi
                            warp_sync()
                        if lane < nd:
                            for g4 in range(4):
                                texel_tile(acc_mode, tile_slot(g4 * nd + lane, j), acc_lo[g4] * scale)
                                texel_tile(acc_mode, tile_slot((g4 + 4) * nd + lane, j), acc_hi[g4] * scale)
            block_sync()
            orow = rrow
            if per_view != 0:
                orow = (b * num_views + vp) * num_faces + f
            # the tile out, pixel-contiguous: a warp writes `rows_per_warp` hypotheses of every group
            # at once, lane = pixel (no index division per element)
            pix = lane % TEX_TILE
            p = p0 + pix
            if p < p_end:
                d_first = warp_id * wp.static(rows_per_warp) + lane / TEX_TILE
                for dd in range(d_first, nd, COOP_WARPS * wp.static(rows_per_warp)):
                    n = texel_counts(0, tile_slot(dd, pix), 0)
                    inv = wp.where(n > 1, 1.0 / float(n), 1.0)
                    at = (orow * TEX_GROUPS * num_d + d0 + dd) * npix + p
                    for g in range(TEX_GROUPS):
                        acc = texel_tile(0, tile_slot(g * nd + dd, pix), 0.0) * inv
                        wp.static(store)(out, at + g * num_d * npix, feat_dtype(acc))  # out is contiguous
                    valid[orow, d0 + dd, p] = wp.where(n > 0, wp.uint8(1), wp.uint8(0))
            block_sync()

    texel_fwd.tile_pixels = TEX_TILE  # read by `tile_pixels`
    texel_fwd.balanced = True  # takes `big` and `small_quads` (ops.sweep.texel_schedule)
    return texel_fwd


def tile_pixels(kernel: wp.Kernel) -> int:
    """Pixels a block of a cooperative or texel kernel sweeps (the launch's tile)."""
    return getattr(kernel, "tile_pixels", COOP_TILE)
