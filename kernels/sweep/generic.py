"""The generic sweep kernels (paper Sec. 3.3-3.4): one thread per (sample, face, hypothesis, reference
pixel), channels-first, any shape and dtype, forward and hand-written backward, gwc and variance;
CPU and CUDA.
"""

from __future__ import annotations

from typing import Any

import warp as wp

from .geometry import (
    compute_unit,
    count_seen,
    culled,
    declare_sweep_overloads,
    reference_ray,
    source_grid,
    source_view_taps,
    tap_sample,
    tap_scatter,
    unflatten,
    write_culled,
)

# Backward passes are hand-written scatter kernels, so no adjoint code is generated here.
wp.set_module_options({"enable_backward": False})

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
    grid = source_grid(cube, width, height, num_views, has_valid)
    b, f, d, p = unflatten(start + wp.tid(), ref.shape[2], distances.shape[2], grid.num_faces)
    rrow = b * grid.num_faces + f
    if culled(ref_faces, has_faces, rrow):
        write_culled(out, valid, b, f, d, p, num_views, grid.num_faces, per_view)
        return
    dist = distances[b, f, d, p]
    point = reference_ray(grid, f, p) * dist
    s = compute_unit(ref[rrow, 0, p])  # the features' compute dtype; the geometry is float64
    cg = ref.shape[1] / groups
    zero = type(s)(0.0)
    scale = type(s)(1.0) / type(s)(cg)
    n = 1
    if per_view == 0 and num_views > 1:  # one source: its own `seen` is the count (no second projection)
        n = count_seen(grid, rot, trans, src_valid, point, b)
        if n > 0:
            scale = scale / type(s)(n)
    first = bool(True)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    for v in range(num_views):
        srow, seen, faces, texels, w, corner = source_view_taps(grid, rot, trans, src_valid, point, b, v, s)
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
                        acc += type(s)(ref[rrow, c, p]) * tap_sample(src, srow, c, faces, texels, w, corner)
                acc = acc * scale
                if first or per_view != 0:
                    out[orow, g, d, p] = out.dtype(acc)
                else:
                    out[orow, g, d, p] = out.dtype(type(s)(out[orow, g, d, p]) + acc)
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
    grid = source_grid(cube, width, height, num_views, has_valid)
    b, f, d, p = unflatten(start + wp.tid(), ref.shape[2], distances.shape[2], grid.num_faces)
    rrow = b * grid.num_faces + f
    if culled(ref_faces, has_faces, rrow):
        write_culled(out, valid, b, f, d, p, num_views, grid.num_faces, per_view)
        return
    dist = distances[b, f, d, p]
    point = reference_ray(grid, f, p) * dist
    s = compute_unit(ref[rrow, 0, p])  # the features' compute dtype; the geometry is float64
    cg = ref.shape[1] / groups
    zero = type(s)(0.0)
    one = type(s)(1.0)
    inv_cg = one / type(s)(cg)
    if per_view != 0:
        for v in range(num_views):
            srow, seen, faces, texels, w, corner = source_view_taps(grid, rot, trans, src_valid, point, b, v, s)
            orow = srow + f
            valid[orow, d, p] = wp.where(seen, wp.uint8(1), wp.uint8(0))
            for g in range(groups):
                acc = zero
                if seen:
                    for k in range(cg):
                        c = g * cg + k
                        y = tap_sample(src, srow, c, faces, texels, w, corner) - type(s)(ref[rrow, c, p])
                        acc += y * y
                out[orow, g, d, p] = out.dtype(acc * inv_cg * type(s)(0.25))
        return
    n = 1 + count_seen(grid, rot, trans, src_valid, point, b)
    nf = type(s)(n)
    diag = (one / nf - one / (nf * nf)) * inv_cg
    cross = -type(s)(2.0) / (nf * nf) * inv_cg
    valid[rrow, d, p] = wp.where(n > 1, wp.uint8(1), wp.uint8(0))
    first = bool(True)  # noqa: UP018 (Warp: mutated in a loop, so declared dynamic)
    for v in range(num_views):
        srow, seen, faces, texels, w, corner = source_view_taps(grid, rot, trans, src_valid, point, b, v, s)
        if seen:
            for u in range(v, num_views):
                urow, seen_u, faces_u, texels_u, w_u, corner_u = source_view_taps(
                    grid, rot, trans, src_valid, point, b, u, s
                )
                if seen_u:
                    coef = cross
                    if u == v:
                        coef = diag
                    for g in range(groups):
                        acc = zero
                        for k in range(cg):
                            c = g * cg + k
                            r = type(s)(ref[rrow, c, p])
                            yv = tap_sample(src, srow, c, faces, texels, w, corner) - r
                            yu = yv
                            if u != v:
                                yu = tap_sample(src, urow, c, faces_u, texels_u, w_u, corner_u) - r
                            acc += yv * yu
                        if first:
                            out[rrow, g, d, p] = out.dtype(coef * acc)
                        else:
                            out[rrow, g, d, p] = out.dtype(type(s)(out[rrow, g, d, p]) + coef * acc)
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
    grid = source_grid(cube, width, height, num_views, has_valid)
    b, f, d, p = unflatten(start + wp.tid(), ref.shape[2], distances.shape[2], grid.num_faces)
    rrow = b * grid.num_faces + f
    if culled(ref_faces, has_faces, rrow):
        return
    dist = distances[b, f, d, p]
    point = reference_ray(grid, f, p) * dist
    s = compute_unit(ref[rrow, 0, p])  # the features' compute dtype; the geometry is float64
    cg = ref.shape[1] / groups
    scale = type(s)(1.0) / type(s)(cg)
    if per_view == 0 and num_views > 1:  # one source: the mean is over it alone where it sees the point
        n = count_seen(grid, rot, trans, src_valid, point, b)
        if n > 0:
            scale = scale / type(s)(n)
    for v in range(num_views):
        srow, seen, faces, texels, w, corner = source_view_taps(grid, rot, trans, src_valid, point, b, v, s)
        orow = rrow
        if per_view != 0:
            orow = srow + f
        if seen:
            for g in range(groups):
                gg = type(s)(grad_out[orow, g, d, p]) * scale
                for k in range(cg):
                    c = g * cg + k
                    sample = tap_sample(src, srow, c, faces, texels, w, corner)
                    wp.atomic_add(grad_ref, rrow, c, p, gg * sample)
                    tap_scatter(grad_src, srow, c, faces, texels, w, corner, gg * type(s)(ref[rrow, c, p]))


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
    grid = source_grid(cube, width, height, num_views, has_valid)
    b, f, d, p = unflatten(start + wp.tid(), ref.shape[2], distances.shape[2], grid.num_faces)
    rrow = b * grid.num_faces + f
    if culled(ref_faces, has_faces, rrow):
        return
    dist = distances[b, f, d, p]
    point = reference_ray(grid, f, p) * dist
    s = compute_unit(ref[rrow, 0, p])  # the features' compute dtype; the geometry is float64
    cg = ref.shape[1] / groups
    one = type(s)(1.0)
    inv_cg = one / type(s)(cg)
    if per_view != 0:
        for v in range(num_views):
            srow, seen, faces, texels, w, corner = source_view_taps(grid, rot, trans, src_valid, point, b, v, s)
            if seen:
                for g in range(groups):
                    gg = type(s)(grad_out[srow + f, g, d, p]) * inv_cg * type(s)(0.5)
                    for k in range(cg):
                        c = g * cg + k
                        y = tap_sample(src, srow, c, faces, texels, w, corner) - type(s)(ref[rrow, c, p])
                        wp.atomic_add(grad_ref, rrow, c, p, -gg * y)
                        tap_scatter(grad_src, srow, c, faces, texels, w, corner, gg * y)
        return
    n = 1 + count_seen(grid, rot, trans, src_valid, point, b)
    if n < 2:
        return
    nf = type(s)(n)
    two_n = type(s)(2.0) / nf * inv_cg
    for v in range(num_views):
        srow, seen, faces, texels, w, corner = source_view_taps(grid, rot, trans, src_valid, point, b, v, s)
        if seen:
            for u in range(num_views):
                urow, seen_u, faces_u, texels_u, w_u, corner_u = source_view_taps(
                    grid, rot, trans, src_valid, point, b, u, s
                )
                if seen_u:
                    for g in range(groups):
                        gg = type(s)(grad_out[rrow, g, d, p]) * two_n
                        for k in range(cg):
                            c = g * cg + k
                            r = type(s)(ref[rrow, c, p])
                            if u == v:
                                y = tap_sample(src, srow, c, faces, texels, w, corner) - r
                                wp.atomic_add(grad_ref, rrow, c, p, -gg / nf * y)
                                tap_scatter(grad_src, srow, c, faces, texels, w, corner, gg * (one - one / nf) * y)
                            else:
                                yu = tap_sample(src, urow, c, faces_u, texels_u, w_u, corner_u) - r
                                tap_scatter(grad_src, srow, c, faces, texels, w, corner, -gg / nf * yu)


declare_sweep_overloads((sweep_gwc_fwd, sweep_variance_fwd), (sweep_gwc_bwd, sweep_variance_bwd))
