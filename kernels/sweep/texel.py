"""The texel-correlation CUDA forward (`texel_forward`, gwc with G = 8): each distinct source texel
correlated once with the reference, the hypotheses' bilinear samples blended from those
correlations; its texel table, tiles and block schedule.
"""

from __future__ import annotations

import functools

import warp as wp

from .geometry import MIN_SOURCE_RANGE, bilinear_taps, ref_ray, vec8i, view_taps, weights_like
from .native import (
    COOP_BLOCK,
    COOP_SMEM_FLOATS,
    COOP_TILE,
    COOP_WARPS,
    LOADS,
    ON_CUDA,
    ROW_LOADS,
    SHARED_READ,
    SHARED_WRITE,
    STORES,
    block_array,
    block_sync,
    block_thread,
    block_work,
    quad_dots,
    quad_sums,
    shfl_double,
)

# Backward passes are hand-written scatter kernels, so no adjoint code is generated here.
wp.set_module_options({"enable_backward": False})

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
# round of blends. At the benchmark's rotated pose far fewer units list more than 64 than more
# than 32, so 64 saves rounds for 4 KB more shared memory a block (bench/RESULTS.md).
TEX_ROUND = 64
TEX_MAX_KEYS = 1 << 23  # texel keys (face * pixels + texel) are stored as key << 8 | index
# Pixels a texel-forward block sweeps: half the cooperative kernels' tile, so a launch has twice
# the blocks (more, shorter waves: a last, partly full wave leaves fewer multiprocessors idle) and
# its output tile takes 12 KB of shared memory instead of 24 (bench/RESULTS.md).
TEX_TILE = 16


# `texel_table_native`'s modes (its docstring says what each does); passed as wp.static(NAME), as
# native.SHARED_READ and the others are.
TABLE_CLEAR = 0
TABLE_INSERT = 1
TABLE_INDEX = 2
TABLE_COUNT = 3
TABLE_KEYS = 4
TABLE_EMPTY = 5


@wp.func_native(
    ON_CUDA.format(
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
    mode's answer. Modes: TABLE_CLEAR (0) clears it (every lane, a = lane; once, before a warp's
    first unit); TABLE_INSERT (1) inserts the four keys a4 (each skipped when < 0; every lane of
    the warp calling at once) and returns their slots; after a warp_sync, TABLE_INDEX (2) turns a
    slot into the texel's dense index (-1 for a skipped key), TABLE_COUNT (3) returns the number n
    of distinct texels after padding the list's entries n .. n + 7 with a valid key (every lane,
    a = lane), TABLE_KEYS (4) returns the keys of dense indices a .. a + 3 (a a multiple of 4),
    TABLE_EMPTY (5) empties the slots a4 that TABLE_INSERT returned and resets the count (every
    lane, a = lane, after TABLE_COUNT; a warp_sync before the next insert)."""
    ...


@wp.func
def texel_table(mode: int, warp: int, a: int) -> wp.vec4i:
    """`texel_table_native` in a mode of one key (every mode but 1)."""
    return texel_table_native(mode, warp, a, wp.vec4i(-1))


@wp.func
def texel_insert(warp: int, keys: wp.vec4i) -> wp.vec4i:
    """Insert a lane's four keys (each skipped when < 0) into its warp's texel table, every lane of
    the warp calling at once -> their slots (-1 for a skipped key)."""
    return texel_table_native(wp.static(TABLE_INSERT), warp, 0, keys)


# A warp's per-texel correlations: groups 0-3 and 4-7 of a texel in two arrays of 16-byte rows,
# the second shifted by 16 banks. A blend's 16-byte read of row i then lands on bank group i % 8
# (eight lanes a phase, so distinct rows rarely collide; equal rows broadcast), and a batch's 32
# writes (4 texels x 8 groups) cover 32 distinct banks. A round's batches start at multiples of
# the batch (4 or 8, dividing TEX_ROUND), so even the unconditional writes stay below TEX_ROUND
# rows; the 8 spare rows are the layout that ran on the GPUs (1.25 KB a block; dropping them is
# untimed).
TEX_ROWS = TEX_ROUND + 8
TEX_HI = TEX_ROWS * 4 + 16  # floats from a warp's first half-table to its second (16 banks on)


# `texel_values`' modes: read a row into (lo, hi), or write one float of the table.
VALUES_READ = 0
VALUES_WRITE = 1


@wp.func_native(
    ON_CUDA.format(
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


@wp.func_native(block_array("float", "ttile", TEX_GROUPS * TEX_MAX_D * TEX_TILE))
def texel_tile(mode: int, i: int, x: wp.float32) -> wp.float32:
    """The texel forward's (G, hypotheses, TEX_TILE) output tile: mode 0 reads, 1 writes x, 2 adds x."""
    ...


@wp.func_native(block_array("int", "tcounts", TEX_MAX_D * TEX_TILE))
def texel_counts(mode: int, i: int, x: int) -> int:
    """The texel forward's (hypotheses, TEX_TILE) counts of the sources that saw a point; modes as
    `texel_tile`'s."""
    ...


@wp.func_native(ON_CUDA.format(cuda="__syncwarp();", cpu=""))
def warp_sync(): ...


@wp.func
def erp_view_taps_lean(
    rot: wp.mat33d,
    trans: wp.vec3d,
    point: wp.vec3d,
    width: int,
    height: int,
    src_valid: wp.array2d(dtype=wp.uint8),
    row: int,
    has_valid: int,
):
    """`view_taps` for an ERP source in fewer instructions (the texel forward's projection): the
    texel coordinates as one multiply-add from each angle, the pole and seam wraps once per row and
    column. The geometry is float64 as `view_taps`' (geometry.py says why) and the weights float32:
    the same taps and weights up to float64 rounding."""
    q = rot * point + trans
    r2 = wp.dot(q, q)
    seen = r2 > wp.float64(MIN_SOURCE_RANGE * MIN_SOURCE_RANGE) and wp.isfinite(r2)
    if not seen:  # any direction keeps the arithmetic finite; the taps are never read
        q = wp.vec3d(0.0, 0.0, 1.0)
    fw = wp.float64(width)
    fh = wp.float64(height)
    half = wp.float64(0.5)
    lon = wp.atan2(q[0], q[2])
    theta = wp.atan2(wp.sqrt(q[0] * q[0] + q[2] * q[2]), -q[1])  # not acos: exact near the poles
    px = lon * (fw / (wp.float64(2.0) * wp.float64(wp.pi))) + (half * fw - half)
    if px >= fw - half:  # atan2 may return +pi; the meridian belongs to u = -1
        px = px - fw
    px = wp.clamp(px, -half, fw - half)
    py = wp.clamp(theta * (fh / wp.float64(wp.pi)) - half, -half, fh - half)
    x0, y0, weights = bilinear_taps(px, py)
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
    return seen, vec8i(), texels, weights_like(wp.float32(0.0), weights), False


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
    channels_per_lane: int,
    cube_map: bool,
    min_blocks: int = 0,
    batch: int = 4,
    fast_math: bool = False,
    loads_first: bool = False,
) -> wp.Kernel:
    """The texel-correlation forward, gwc with G = 8, C = 32 * channels_per_lane (1, 2 or 4),
    float16 or float32 channels-last features; arguments, layouts and launch as `coop_kernels`' forward
    (`fusion` must be 0; launch with d_chunk <= TEX_MAX_D, TEX_TILE = `tile_pixels(kernel)` pixels
    a block and faces * pixels < TEX_MAX_KEYS), plus `big` and `small_quads` after `d_chunk`: the
    block schedule (`texel_block`; `small_quads` = 0 and one block a tile for the plain one).
    `batch`: distinct texels the forward loads per step (4 or 8: more loads in flight, more registers);
    `min_blocks` as `coop_kernels`'; `fast_math`: the GPU's approximate float32 division and
    transcendentals (the projection is float64, which they leave alone); `loads_first`: a step
    issues all its loads before its first correlations (the compiler then keeps every load of a
    step in flight; which order is faster depends on the dtype, bench/RESULTS.md).

    Its shared memory is free of bank conflicts (`tile_slot`, `texel_values`); each warp computes
    its pixels' reference rays once, in a few lanes; an ERP source projects through
    `erp_view_taps_lean`; the blend's table reads and the batches' correlation writes are
    predicated, not branched. Its blocks sweep 16 pixels (TEX_TILE); a warp inserts a hypothesis'
    four taps in one pass and numbers its new texels by ballots instead of an atomic counter, loads
    a batch's four keys in one 16-byte read, and addresses texels and output with compile-time
    element sizes, after a unit clears only the hash slots its keys took, and holds 64 texels'
    correlations a round (TEX_ROUND). Each of these was kept for a measured gain (bench/RESULTS.md)."""
    if batch not in (4, 8):
        raise ValueError(f"batch must be 4 or 8, got {batch}")
    if (feat_dtype, channels_per_lane) not in LOADS:
        raise ValueError(
            "texel_forward: feat_dtype must be wp.float16 or wp.float32 and channels_per_lane 1, 2 or 4, "
            f"got {feat_dtype}, {channels_per_lane}"
        )
    load = LOADS[(feat_dtype, channels_per_lane)]
    load_row = ROW_LOADS[(feat_dtype, channels_per_lane)]
    store = STORES[feat_dtype]
    chans = 32 * channels_per_lane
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
        big: int,
        small_quads: int,
        # outputs
        out: wp.array(dtype=feat_dtype),
        valid: wp.array3d(dtype=wp.uint8),
    ):
        block, in_block, warp_id, lane = block_thread(wp.tid())
        # the block's pixels: a tile, or fewer quads of 4 pixels (one a warp) in the blocks that
        # balance the last wave (`big`, `small_quads`: ops.sweep.texel_schedule)
        row, q0, nq = texel_block(block, tiles, big, small_quads)
        # the representation is fixed per kernel, so the other's projection code is not compiled in
        rep = wp.static(1 if cube_map else 0)
        num_faces = wp.static(6 if cube_map else 1)
        npix = distances.shape[3]
        num_d = distances.shape[2]
        b, f, rrow, d0, nd, passes, views_per_pass = block_work(
            row, chunks, num_faces, d_chunk, num_d, per_view, num_views
        )
        p0 = q0 * 4
        p_end = wp.min(npix, p0 + 4 * nq)
        ntile = TEX_GROUPS * nd * TEX_TILE
        scale = float(TEX_GROUPS) / float(wp.static(chans))
        e = lane * wp.static(channels_per_lane)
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
        ray_lane = ref_ray(rep, f, pr % width, pr / width, width, height, wp.float64(0.0))
        # the hash table is cleared once here; after each unit its lanes empty only the slots their
        # keys took (TABLE_EMPTY): 4 stores a lane instead of the 256-slot sweep and its warp syncs
        texel_table(wp.static(TABLE_CLEAR), warp_id, lane)[0]
        val = wp.float32(0.0)
        vlo = wp.vec4f(0.0)
        vhi = wp.vec4f(0.0)
        for vp in range(passes):
            if views_per_pass > 1:  # sources add into the tile; one source writes all of it
                for i in range(in_block, ntile, COOP_BLOCK):
                    texel_tile(wp.static(SHARED_WRITE), i, 0.0)
                for i in range(in_block, nd * TEX_TILE, COOP_BLOCK):
                    texel_counts(wp.static(SHARED_WRITE), i, 0)
            block_sync()
            for jj in range(nq):  # a dynamic loop: unrolled, it spills
                j = warp_id + jj * COOP_WARPS
                p = p0 + j
                if p < p_end:
                    r = wp.static(load)(ref, (rrow * npix + p) * wp.static(chans) + e)
                    ray = wp.vec3d(
                        shfl_double(ray_lane[0], jj), shfl_double(ray_lane[1], jj), shfl_double(ray_lane[2], jj)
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
                                rep,
                                rot[bv],
                                trans[bv],
                                point,
                                width,
                                height,
                                src_valid,
                                srow,
                                has_valid,
                                wp.float32(0.0),
                            )
                        live = seen and lane < nd
                        if lane < nd:
                            texel_counts(acc_mode, tile_slot(lane, j), wp.where(live, 1, 0))
                        warp_sync()  # the last unit's TABLE_EMPTY clears and count reset
                        so, sc = texel_keys(live, corner, faces, texels, w, npix, warp_id, wp.static(rep))
                        warp_sync()
                        main_index = wp.vec4i(
                            texel_table(wp.static(TABLE_INDEX), warp_id, so[0])[0],
                            texel_table(wp.static(TABLE_INDEX), warp_id, so[1])[0],
                            texel_table(wp.static(TABLE_INDEX), warp_id, so[2])[0],
                            texel_table(wp.static(TABLE_INDEX), warp_id, so[3])[0],
                        )
                        corner_index = wp.vec4i(
                            texel_table(wp.static(TABLE_INDEX), warp_id, sc[0])[0],
                            texel_table(wp.static(TABLE_INDEX), warp_id, sc[1])[0],
                            texel_table(wp.static(TABLE_INDEX), warp_id, sc[2])[0],
                            texel_table(wp.static(TABLE_INDEX), warp_id, sc[3])[0],
                        )
                        num_texels = texel_table(wp.static(TABLE_COUNT), warp_id, lane)[
                            0
                        ]  # and the list padded past its end
                        texel_table_native(wp.static(TABLE_EMPTY), warp_id, lane, so)
                        if wp.static(cube_map):
                            texel_table_native(wp.static(TABLE_EMPTY), warp_id, lane, sc)
                        wo = w * wp.where(corner, 0.5, 1.0)  # past a corner, a tap is the mean of two texels
                        wc = w * 0.5
                        lane0 = srow * npix * wp.static(chans) + e  # this lane's channels of texel 0
                        acc_lo = wp.vec4f(0.0)
                        acc_hi = wp.vec4f(0.0)
                        for base in range(0, num_texels, TEX_ROUND):
                            top = wp.min(num_texels, base + TEX_ROUND)
                            for u0 in range(base, top, wp.static(batch)):
                                # entries past the list's end hold a valid key; the rows past `top`
                                # they write hold values no tap reads
                                kv = texel_table(wp.static(TABLE_KEYS), warp_id, u0)
                                t0 = wp.static(load_row)(src, lane0, kv[0], wp.static(chans))
                                t1 = wp.static(load_row)(src, lane0, kv[1], wp.static(chans))
                                t2 = wp.static(load_row)(src, lane0, kv[2], wp.static(chans))
                                t3 = wp.static(load_row)(src, lane0, kv[3], wp.static(chans))
                                if wp.static(not loads_first):
                                    ca = quad_dots(r, t0, t1, t2, t3)
                                if wp.static(batch == 8):
                                    kv = texel_table(wp.static(TABLE_KEYS), warp_id, u0 + 4)
                                    t4 = wp.static(load_row)(src, lane0, kv[0], wp.static(chans))
                                    t5 = wp.static(load_row)(src, lane0, kv[1], wp.static(chans))
                                    t6 = wp.static(load_row)(src, lane0, kv[2], wp.static(chans))
                                    t7 = wp.static(load_row)(src, lane0, kv[3], wp.static(chans))
                                    val = quad_sums(quad_dots(r, t4, t5, t6, t7), lo, even)
                                    texel_values(
                                        wp.static(VALUES_WRITE),
                                        warp_id,
                                        texel_slot(u0 + 4 - base, lane_off),
                                        val,
                                        vlo,
                                        vhi,
                                    )
                                if wp.static(loads_first):
                                    ca = quad_dots(r, t0, t1, t2, t3)
                                val = quad_sums(ca, lo, even)
                                texel_values(
                                    wp.static(VALUES_WRITE), warp_id, texel_slot(u0 - base, lane_off), val, vlo, vhi
                                )
                            warp_sync()
                            for k in range(4):
                                # read a row in range, keep it only for this round's taps: selects, not branches
                                inr = main_index[k] >= base and main_index[k] < top
                                texel_values(
                                    wp.static(VALUES_READ),
                                    warp_id,
                                    wp.clamp(main_index[k] - base, 0, TEX_ROUND - 1),
                                    val,
                                    vlo,
                                    vhi,
                                )
                                acc_lo = wp.where(inr, acc_lo + wo[k] * vlo, acc_lo)
                                acc_hi = wp.where(inr, acc_hi + wo[k] * vhi, acc_hi)
                                if corner_index[k] >= base and corner_index[k] < top:
                                    texel_values(wp.static(VALUES_READ), warp_id, corner_index[k] - base, val, vlo, vhi)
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
                    n = texel_counts(wp.static(SHARED_READ), tile_slot(dd, pix), 0)
                    inv = wp.where(n > 1, 1.0 / float(n), 1.0)
                    at = (orow * TEX_GROUPS * num_d + d0 + dd) * npix + p
                    for g in range(TEX_GROUPS):
                        acc = texel_tile(wp.static(SHARED_READ), tile_slot(g * nd + dd, pix), 0.0) * inv
                        wp.static(store)(out, at + g * num_d * npix, feat_dtype(acc))  # out is contiguous
                    valid[orow, d0 + dd, p] = wp.where(n > 0, wp.uint8(1), wp.uint8(0))
            block_sync()

    texel_fwd.tile_pixels = TEX_TILE  # read by `tile_pixels`
    texel_fwd.balanced = True  # takes `big` and `small_quads` (ops.sweep.texel_schedule)
    return texel_fwd


def tile_pixels(kernel: wp.Kernel) -> int:
    """Pixels a block of a cooperative or texel kernel sweeps (the launch's tile)."""
    return getattr(kernel, "tile_pixels", COOP_TILE)
