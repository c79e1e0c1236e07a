"""The cooperative CUDA sweep kernels (`coop_kernels`): a warp per pixel, channels-last, a lane owning
C/32 channels, forward and backward, gwc and variance.
"""

from __future__ import annotations

import functools

import warp as wp

from .geometry import count_seen, ref_ray, source_grid, view_taps
from .native import (
    COOP_BLOCK,
    COOP_TILE,
    COOP_WARPS,
    LANE_VEC,
    LOADS,
    REDS,
    SHARED_ADD,
    SHARED_READ,
    SHARED_WRITE,
    TAPS_READ,
    TAPS_WRITE,
    block_sync,
    block_thread,
    block_work,
    group_sum,
    lane_dot,
    shfl_float,
    shfl_int,
    shfl_xor_float,
    smem_float,
    smem_int,
    tap_mix4,
    tap_table,
)

# Backward passes are hand-written scatter kernels, so no adjoint code is generated here.
wp.set_module_options({"enable_backward": False})


@wp.func
def same_taps(a: wp.vec4i, b: wp.vec4i) -> bool:
    return a[0] == b[0] and a[1] == b[1] and a[2] == b[2] and a[3] == b[3]


@functools.cache
def coop_kernels(
    feat_dtype: type,
    channels_per_lane: int,
    lanes_per_group: int,
    unroll: int = 4,
    min_blocks: int = 0,
    quad: bool = False,
    bwd_min_blocks: int = 0,
) -> tuple[wp.Kernel, wp.Kernel]:
    """(forward, backward) cooperative kernels for `channels_per_lane` = C / 32 channels per lane (1, 2, 4) and
    groups of `lanes_per_group` lanes (a power of two), float16 or float32 channels-last features.

    Layouts (flat, channels-last): ref (B*F, Pf, C), src (B*V*F, Pf, C), out (B*Vout*F, G, D, Pf);
    gradients (float32) like ref and src. `unroll` hypotheses are processed per step, branch-free,
    so their loads are in flight together; `min_blocks` > 0 caps registers for that many blocks per
    multiprocessor. The forward broadcasts each hypothesis' taps by shuffles, or with `quad` (C=128
    in groups of 16 only) walks 4 hypotheses at a time, 8 lanes each, a lane owning the channels
    {32k + 4l + i : k, i < 4} of its hypothesis (l its lane in the 8), so each of the 16 tap loads
    of a step is 4 hypotheses' whole cache lines, the taps come from a shared-memory table
    (`tap_table`), and a group sum is 3 shuffles for 4 hypotheses instead of 2 each. The backward
    reads the taps from the table, one hypothesis per step: consecutive hypotheses of a pixel often
    tap the same four texels (far hypotheses move less than a texel), so it keeps their loaded taps
    and sums their gradients in registers, scattering once per run of equal taps instead of once
    per hypothesis; it holds two sets of taps, so its register cap is `bwd_min_blocks` (capped at
    128 it spills). Launch with
    block_dim=COOP_BLOCK and dim = COOP_BLOCK * B * F * chunks * tiles. Both fusions; variance only
    per view or with one source (its pairwise form needs two sources' taps at once).
    """
    load = LOADS[(feat_dtype, channels_per_lane)]
    red = REDS[channels_per_lane]
    lane_vec = LANE_VEC[channels_per_lane]
    chans = 32 * channels_per_lane
    if quad and (channels_per_lane, lanes_per_group) != (4, 4):
        raise ValueError(
            f"quad covers C=128 in groups of 16 only, got {chans} channels, "
            f"{lanes_per_group * channels_per_lane} per group"
        )
    bounds = (COOP_BLOCK, min_blocks) if min_blocks > 0 else COOP_BLOCK
    bwd_bounds = (COOP_BLOCK, bwd_min_blocks) if bwd_min_blocks > 0 else COOP_BLOCK

    @wp.kernel(module="unique", enable_backward=False, grid_stride=False, launch_bounds=bounds)
    def coop_fwd(
        ref: wp.array(dtype=feat_dtype),
        src: wp.array(dtype=feat_dtype),
        src_valid: wp.array2d(dtype=wp.uint8),
        rot: wp.array(dtype=wp.mat33d),
        trans: wp.array(dtype=wp.vec3d),
        distances: wp.array4d(dtype=wp.float64),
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
        block, in_block, warp_id, lane = block_thread(wp.tid())
        num_faces = wp.where(cube != 0, 6, 1)
        npix = distances.shape[3]
        num_d = distances.shape[2]
        b, f, rrow, d0, nd, passes, views_per_pass = block_work(
            block / tiles, chunks, num_faces, d_chunk, num_d, per_view, num_views
        )
        p0 = (block % tiles) * COOP_TILE
        ntile = groups * nd * COOP_TILE
        scale = float(groups) / float(wp.static(chans))
        if fusion != 0:
            scale = scale * 0.25
        e = lane * wp.static(channels_per_lane)
        acc_mode = wp.where(views_per_pass == 1, 1, 2)  # shared-tile writes, or adds over sources
        for vp in range(passes):
            for i in range(in_block, ntile, COOP_BLOCK):
                smem_float(wp.static(SHARED_WRITE), i, 0.0)
            for i in range(in_block, nd * COOP_TILE, COOP_BLOCK):
                smem_int(wp.static(SHARED_WRITE), i, 0)
            block_sync()
            for jj in range(COOP_TILE / COOP_WARPS):
                j = warp_id + jj * COOP_WARPS
                p = p0 + j
                if p < npix:
                    r = wp.static(load)(ref, (rrow * npix + p) * wp.static(chans) + e)
                    ray = ref_ray(cube, f, p % width, p / width, width, height, wp.float64(0.0))
                    dist = distances[b, f, d0 + wp.min(lane, nd - 1), p]
                    point = ray * dist
                    for vv in range(views_per_pass):
                        bv = b * num_views + vp + vv
                        srow = bv * num_faces
                        seen, faces, texels, w, corner = view_taps(
                            cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid, wp.float32(0.0)
                        )
                        if wp.static(not quad):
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
                                    part = group_sum(part, wp.static(lanes_per_group))
                                    if dd < nd:
                                        if lane % wp.static(lanes_per_group) == 0:
                                            smem_float(
                                                2,
                                                ((lane / wp.static(lanes_per_group)) * nd + dd) * COOP_TILE + j,
                                                part * scale,
                                            )
                                        if lane == 0 and m > 0.0:
                                            smem_int(wp.static(SHARED_ADD), dd * COOP_TILE + j, 1)
                        if wp.static(quad):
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
                            tap_table(wp.static(TAPS_WRITE), warp_id, lane, o_tab, w_tab, c_tab)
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
                                        tap_table(wp.static(TAPS_READ), warp_id, dd, o_tab, w_tab, c_tab)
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
                    n = smem_int(wp.static(SHARED_READ), dd * COOP_TILE + j, 0)
                    val = smem_float(wp.static(SHARED_READ), i, 0.0)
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
        rot: wp.array(dtype=wp.mat33d),
        trans: wp.array(dtype=wp.vec3d),
        distances: wp.array4d(dtype=wp.float64),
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
        block, in_block, warp_id, lane = block_thread(wp.tid())
        num_faces = wp.where(cube != 0, 6, 1)
        npix = distances.shape[3]
        num_d = distances.shape[2]
        b, f, rrow, d0, nd, passes, views_per_pass = block_work(
            block / tiles, chunks, num_faces, d_chunk, num_d, per_view, num_views
        )
        p0 = (block % tiles) * COOP_TILE
        ntile = groups * nd * COOP_TILE
        mean_views = per_view == 0 and num_views > 1
        scale = float(groups) / float(wp.static(chans))
        if fusion != 0:
            scale = scale * 0.5  # d/dy of y^2 / 4
        e = lane * wp.static(channels_per_lane)
        for vp in range(passes):
            if mean_views:  # the gradient of a mean over the sources that see the point
                for jj in range(COOP_TILE / COOP_WARPS):
                    j = warp_id + jj * COOP_WARPS
                    p = p0 + j
                    if p < npix:
                        ray = ref_ray(cube, f, p % width, p / width, width, height, wp.float64(0.0))
                        dist = distances[b, f, d0 + wp.min(lane, nd - 1), p]
                        grid = source_grid(cube, width, height, num_views, has_valid)
                        n = count_seen(grid, rot, trans, src_valid, ray * dist, b)
                        if lane < nd:
                            smem_int(wp.static(SHARED_WRITE), lane * COOP_TILE + j, n)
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
                        n = smem_int(wp.static(SHARED_READ), dd * COOP_TILE + j, 0)
                        if n > 1:
                            val = val / float(n)
                smem_float(wp.static(SHARED_WRITE), i, val)
            block_sync()
            for jj in range(COOP_TILE / COOP_WARPS):
                j = warp_id + jj * COOP_WARPS
                p = p0 + j
                if p < npix:
                    r = wp.static(load)(ref, (rrow * npix + p) * wp.static(chans) + e)
                    ray = ref_ray(cube, f, p % width, p / width, width, height, wp.float64(0.0))
                    dist = distances[b, f, d0 + wp.min(lane, nd - 1), p]
                    point = ray * dist
                    grad_r = lane_vec(0.0)
                    for vv in range(views_per_pass):
                        bv = b * num_views + vp + vv
                        srow = bv * num_faces
                        seen, faces, texels, w, corner = view_taps(
                            cube, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid, wp.float32(0.0)
                        )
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
                        tap_table(wp.static(TAPS_WRITE), warp_id, lane, o_tab, w_tab, c_tab)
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
                            tap_table(wp.static(TAPS_READ), warp_id, dd, o_tab, w_tab, c_tab)
                            if w_tab[0] + w_tab[1] + w_tab[2] + w_tab[3] > 0.5:  # warp-uniform
                                gg = smem_float(
                                    wp.static(SHARED_READ),
                                    ((lane / wp.static(lanes_per_group)) * nd + dd) * COOP_TILE + j,
                                    0.0,
                                )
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
                    wp.static(red)(grad_ref, (rrow * npix + p) * wp.static(chans) + e, grad_r)
            block_sync()

    for kernel in (coop_fwd, coop_bwd):
        # always launched with COOP_BLOCK threads per block: part of the module's cache key, so a
        # kernel compiled ahead of time (bench/precompile.py) is the one a launch looks for
        kernel.module.options["block_dim"] = COOP_BLOCK
    return coop_fwd, coop_bwd
