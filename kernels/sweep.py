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
for float64 features, so the tests can gradcheck the real kernels).
"""

from __future__ import annotations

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
    seen = wp.length(q) > type(point[0])(MIN_SOURCE_RANGE)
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
    # outputs
    out: wp.array4d(dtype=Any),
    valid: wp.array3d(dtype=wp.uint8),
):
    """Group-wise correlation: mean over each group's channels of ref * sampled source."""
    num_faces = 1
    if cube != 0:
        num_faces = 6
    b, f, d, p = unflatten(wp.tid(), ref.shape[2], distances.shape[2], num_faces)
    dist = distances[b, f, d, p]
    point = ref_ray(cube, f, p % width, p / width, width, height, dist) * dist
    rrow = b * num_faces + f
    cg = ref.shape[1] / groups
    zero = type(dist)(0.0)
    scale = type(dist)(1.0) / type(dist)(cg)
    n = 1
    if per_view == 0:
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
    b, f, d, p = unflatten(wp.tid(), ref.shape[2], distances.shape[2], num_faces)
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
    grad_out: wp.array4d(dtype=Any),
    # outputs (accumulated into: zero them first)
    grad_ref: wp.array3d(dtype=Any),
    grad_src: wp.array3d(dtype=Any),
):
    """Adjoint of `sweep_gwc_fwd` w.r.t. ref and src (gradient buffers in the compute dtype)."""
    num_faces = 1
    if cube != 0:
        num_faces = 6
    b, f, d, p = unflatten(wp.tid(), ref.shape[2], distances.shape[2], num_faces)
    dist = distances[b, f, d, p]
    point = ref_ray(cube, f, p % width, p / width, width, height, dist) * dist
    rrow = b * num_faces + f
    cg = ref.shape[1] / groups
    scale = type(dist)(1.0) / type(dist)(cg)
    if per_view == 0:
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
    b, f, d, p = unflatten(wp.tid(), ref.shape[2], distances.shape[2], num_faces)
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
