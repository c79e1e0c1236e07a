"""The cooperative kernels' CUDA building blocks: warp shuffles, block-shared arrays, the tap table,
vector loads and reductions as `wp.func_native` snippets (their CPU branches are stubs), the
cooperative layout's constants and the small lane-level helpers built on them.
"""

from __future__ import annotations

from typing import Any

import warp as wp

# Backward passes are hand-written scatter kernels, so no adjoint code is generated here.
wp.set_module_options({"enable_backward": False})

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

ON_CUDA = "#if defined(__CUDA_ARCH__)\n{cuda}\n#else\n{cpu}\n#endif\n"


@wp.func_native(ON_CUDA.format(cuda="return __shfl_sync(0xffffffffu, x, lane);", cpu="return x;"))
def shfl_int(x: int, lane: int) -> int: ...


@wp.func_native(ON_CUDA.format(cuda="return __shfl_sync(0xffffffffu, x, lane);", cpu="return x;"))
def shfl_float(x: wp.float32, lane: int) -> wp.float32: ...


@wp.func_native(ON_CUDA.format(cuda="return __shfl_sync(0xffffffffu, x, lane);", cpu="return x;"))
def shfl_double(x: wp.float64, lane: int) -> wp.float64: ...


@wp.func_native(ON_CUDA.format(cuda="return __shfl_xor_sync(0xffffffffu, x, mask);", cpu="return x;"))
def shfl_xor_float(x: wp.float32, mask: int) -> wp.float32: ...


@wp.func_native(
    ON_CUDA.format(
        cuda="for (int m = width >> 1; m > 0; m >>= 1) x += __shfl_xor_sync(0xffffffffu, x, m);\nreturn x;",
        cpu="return x;",
    )
)
def group_sum(x: wp.float32, width: int) -> wp.float32: ...


@wp.func_native(ON_CUDA.format(cuda="__syncthreads();", cpu=""))
def block_sync(): ...


@wp.func
def block_thread(tid: int):
    """Thread index of a launch in blocks of COOP_BLOCK -> (its block, its index in the block, its
    warp in the block, its lane)."""
    in_block = tid % COOP_BLOCK
    return tid / COOP_BLOCK, in_block, in_block / 32, tid % 32


@wp.func
def block_work(row: int, chunks: int, num_faces: int, d_chunk: int, num_d: int, per_view: int, num_views: int):
    """A block's row of work, (sample b, face f, hypothesis chunk) with the chunk fastest ->
    (b, f, the reference row, its first hypothesis d0, its hypotheses nd, the passes over the
    sources, the sources a pass): a pass a source per view, else one over all of them."""
    chunk = row % chunks
    t = row / chunks
    f = t % num_faces
    b = t / num_faces
    d0 = chunk * d_chunk
    nd = wp.min(d_chunk, num_d - d0)
    passes = wp.where(per_view != 0, num_views, 1)
    views_per_pass = wp.where(per_view != 0, 1, num_views)
    return b, f, b * num_faces + f, d0, nd, passes, views_per_pass


# Named modes of the native snippets; kernels pass them as wp.static(NAME), so each use compiles to
# its literal exactly as an integer written there would.
# The modes of a block-shared array (`block_array`: smem_float, smem_int, texel.texel_tile,
# texel.texel_counts): read element i, write x into it, or add x to it; each returns the element.
SHARED_READ = 0
SHARED_WRITE = 1
SHARED_ADD = 2
# `tap_table`'s: a lane reads a slot's taps, or writes its own.
TAPS_READ = 0
TAPS_WRITE = 1


def block_array(ctype: str, name: str, size: int) -> str:
    """The body of a block-wide shared array of `size` elements, one function per array: mode
    SHARED_READ (0) reads element i, SHARED_WRITE (1) writes x, SHARED_ADD (2) adds x; returns the
    element (on the CPU, x)."""
    return ON_CUDA.format(
        cuda=f"__shared__ {ctype} {name}[{size}];\n"
        f"if (mode == 1) {name}[i] = x; else if (mode == 2) {name}[i] += x;\n"
        f"return {name}[i];",
        cpu="return x;",
    )


@wp.func_native(block_array("float", "tile", COOP_SMEM_FLOATS))
def smem_float(mode: int, i: int, x: wp.float32) -> wp.float32:
    """The block's float tile: mode 0 reads, 1 writes x, 2 adds x; returns the element."""
    ...


@wp.func_native(block_array("int", "counts", COOP_SMEM_COUNTS))
def smem_int(mode: int, i: int, x: int) -> int:
    """The block's int tile: mode 0 reads, 1 writes x, 2 adds x; returns the element."""
    ...


@wp.func_native(
    ON_CUDA.format(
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
    return ON_CUDA.format(cuda=cuda, cpu=cpu)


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
def _red_snippet(width: int) -> str:
    """The native body of `red_f32x<width>` (width 2 or 4)."""
    operands = ", ".join(f"%{k + 1}" for k in range(width))
    values = ", ".join(f'"f"(v[{k}])' for k in range(width))
    element_wise = f"for (int k = 0; k < {width}; ++k)"
    return ON_CUDA.format(
        cuda="#if __CUDA_ARCH__ >= 900\n"
        f'asm volatile("red.global.add.v{width}.f32 [%0], {{{operands}}};" :: "l"(a.data + i), '
        f'{values} : "memory");\n'
        "#else\n"
        f"{element_wise} atomicAdd(a.data + i + k, v[k]);\n"
        "#endif",
        cpu=f"{element_wise} a.data[i + k] += v[k];",
    )


@wp.func_native(_red_snippet(4))
def red_f32x4(a: wp.array(dtype=wp.float32), i: int, v: wp.vec4f): ...


@wp.func_native(_red_snippet(2))
def red_f32x2(a: wp.array(dtype=wp.float32), i: int, v: wp.vec2f): ...


@wp.func_native(
    ON_CUDA.format(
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


STORES = {wp.float32: store_f32, wp.float16: store_f16}


ROW_LOADS = {
    (wp.float32, 4): load_f32x4_row,
    (wp.float32, 2): load_f32x2_row,
    (wp.float32, 1): load_f32x1_row,
    (wp.float16, 4): load_f16x4_row,
    (wp.float16, 2): load_f16x2_row,
    (wp.float16, 1): load_f16x1_row,
}
LOADS = {
    (wp.float32, 4): load_f32x4,
    (wp.float32, 2): load_f32x2,
    (wp.float32, 1): load_f32x1,
    (wp.float16, 4): load_f16x4,
    (wp.float16, 2): load_f16x2,
    (wp.float16, 1): load_f16x1,
}
REDS = {4: red_f32x4, 2: red_f32x2, 1: red_f32x1}
LANE_VEC = {4: wp.vec4f, 2: wp.vec2f, 1: wp.float32}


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
