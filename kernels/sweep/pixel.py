"""The gwc pixel kernels: one thread per reference pixel looping over its hypotheses, a channel loop
per distinct source texel kept in a small cache (`pixel_kernels`); the CPU's choice.
"""

from __future__ import annotations

import functools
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
    write_culled,
)

# Backward passes are hand-written scatter kernels, so no adjoint code is generated here.
wp.set_module_options({"enable_backward": False})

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
        grid = source_grid(cube, width_, height, num_views, has_valid)
        npix = ref.shape[1]
        num_d = distances.shape[2]
        b, f, p = unflatten_pixel(start + wp.tid(), npix, grid.num_faces)
        rrow = b * grid.num_faces + f
        if culled(ref_faces, has_faces, rrow):
            for d in range(num_d):
                write_culled(out, valid, b, f, d, p, num_views, grid.num_faces, per_view)
            return
        s = compute_unit(ref[rrow, p, 0])  # the features' compute dtype; the geometry is float64
        zero = type(s)(0.0)
        ray = reference_ray(grid, f, p)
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
                srow, seen, faces, texels, w, corner = source_view_taps(grid, rot, trans, src_valid, point, b, v, s)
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
        grid = source_grid(cube, width_, height, num_views, has_valid)
        npix = ref.shape[1]
        num_d = distances.shape[2]
        b, f, p = unflatten_pixel(start + wp.tid(), npix, grid.num_faces)
        rrow = b * grid.num_faces + f
        if culled(ref_faces, has_faces, rrow):
            return
        s = compute_unit(ref[rrow, p, 0])  # the features' compute dtype; the geometry is float64
        zero = type(s)(0.0)
        ray = reference_ray(grid, f, p)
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
                n = count_seen(grid, rot, trans, src_valid, point, b)
                if n > 1:
                    sc = scale / type(s)(n)
            for v in range(num_views):
                srow, seen, faces, texels, w, corner = source_view_taps(grid, rot, trans, src_valid, point, b, v, s)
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

    declare_sweep_overloads((pixel_fwd,), (pixel_bwd,))
    return pixel_fwd, pixel_bwd
