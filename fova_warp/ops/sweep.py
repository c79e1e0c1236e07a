"""The sphere-sweep cost volume as a torch op over kernels/sweep.py, and its distance hypotheses.

`build_cost_volume` checks its inputs once, flattens them into the kernels' layouts (views, no
copies of the feature maps) and calls a `torch.library.custom_op` whose backward is itself a
custom op, so networks train through it and `torch.compile` sees around it; eager calls run the
same implementations through a plain autograd Function (`_dispatch`), which costs less.
"""

from __future__ import annotations

import functools
import math
import weakref

import torch
import warp as wp

from fova_warp._warp import (
    WP_DTYPE,
    cpu_parts,
    launch_parallel,
    launch_stream,
    launch_tensors,
    part_bounds,
    resident_blocks,
    torch_stream,
    wp_device,
)
from fova_warp.kernels import sweep as _k

__all__ = ["build_cost_volume", "reciprocal_tangent_distances", "inverse_distances", "normalise_baseline"]

_FLOATS = (torch.float16, torch.float32, torch.float64)
_MAX_ELEMENTS = 2**31 - 1  # Warp's array shapes and strides are int32
_FUSIONS = {"gwc": 0, "variance": 1}
_MAT33 = {torch.float32: wp.mat33f, torch.float64: wp.mat33d}
_VEC3 = {torch.float32: wp.vec3f, torch.float64: wp.vec3d}
_FWD = (_k.sweep_gwc_fwd, _k.sweep_variance_fwd)
_IMPLS = ("auto", "generic", "pixel", "coop")
_BWD = (_k.sweep_gwc_bwd, _k.sweep_variance_bwd)


def _generic_kernels(by_pixel: bool, fusion: int, groups: int) -> tuple:
    """(forward, backward) of the `_sweep` op: gwc's pixel kernels (a thread per pixel) or the
    generic ones (a thread per hypothesis and pixel)."""
    if not by_pixel:
        return _FWD[fusion], _BWD[fusion]
    if fusion != 0:
        raise ValueError("the pixel kernels sweep gwc only (fusion 0)")
    return _k.pixel_kernels(_k.pixel_width(groups))


# On the CPU one sweep runs as contiguous ranges of its kernel threads on torch's intra-op
# threads (fova_warp._warp.host_parallel; torch.set_num_threads). The forwards write disjoint
# outputs. The backwards' scatter-adds into the source gradient would race, so each range
# accumulates into its own copy, summed after (the pixel backward's reference gradient is its
# own pixel's, so that one is shared). One range per host thread: each extra launch costs ~70 us
# of GIL-held Python (2-core VM), more than finer ranges gained in balance (16-core host).
CPU_MIN_THREADS = 512  # kernel threads per range below which one more range costs more than it saves
CPU_MAX_PRIVATE_BYTES = 1 << 30  # the backward's per-range gradient copies: fewer ranges beyond this


def _cpu_workers(total: int, device: torch.device, private_bytes: int = 0) -> int:
    """Ranges (host threads) a sweep of `total` kernel threads runs as (1 on CUDA: one launch);
    `private_bytes`: the buffers each range needs to itself."""
    return cpu_parts(device, total, CPU_MIN_THREADS, CPU_MAX_PRIVATE_BYTES // private_bytes if private_bytes else None)


def _launch_parts(kernel, total: int, inputs: list, outputs: list, device, after: list = ()) -> None:
    """Launch `kernel` over threads 0 .. total - 1 as len(outputs) contiguous ranges in
    parallel (its `start` argument goes between `inputs` and `after`); outputs[w]: range w's
    output arrays."""
    workers = len(outputs)
    bounds = part_bounds(total, workers)
    launches = [(bounds[w + 1] - bounds[w], [*inputs, bounds[w], *after], outputs[w]) for w in range(workers)]
    launch_parallel(kernel, launches, device)


def _compute_dtype(dtype: torch.dtype) -> torch.dtype:
    return torch.float64 if dtype == torch.float64 else torch.float32


_DUMMIES: dict[torch.device, torch.Tensor] = {}


def _dummy_valid(device: torch.device) -> torch.Tensor:
    """A (1, 1) uint8 one standing in for an absent mask; kept per device (a fill launch per call
    costs more than the sweep's host path can spare), except one made inside CUDA-graph capture,
    whose memory belongs to the graph."""
    dummy = _DUMMIES.get(device)
    if dummy is None:
        dummy = torch.ones((1, 1), dtype=torch.uint8, device=device)
        if not (dummy.is_cuda and torch.cuda.is_current_stream_capturing()):
            _DUMMIES[device] = dummy
    return dummy


def _geometry_args(
    src_valid: torch.Tensor | None, rot: torch.Tensor, trans: torch.Tensor, distances: torch.Tensor
) -> list:
    """Launch arguments (`launch_tensors`) of the mask, rotations, translations and distances;
    the rotations and translations name their Warp types, for the generic kernels."""
    valid = src_valid if src_valid is not None else _dummy_valid(rot.device)
    return [valid, (rot, _MAT33[rot.dtype]), (trans, _VEC3[trans.dtype]), distances]


# ---------------------------------------------------------------------------- the custom ops


def _new_outputs(ref, rot, distances, groups, per_view):
    """The sweep's `(volume, valid)` buffers: `(B*V'*F, G, D, P)` in ref's dtype and `(B*V'*F, D, P)` uint8."""
    b, f, d, npix = distances.shape
    rows = b * (rot.shape[0] // b if per_view else 1) * f
    return ref.new_empty((rows, groups, d, npix)), ref.new_empty((rows, d, npix), dtype=torch.uint8)


def _fake_sweep(ref, src, src_valid, rot, trans, distances, cube, width, height, groups, fusion, per_view, *faces):
    return _new_outputs(ref, rot, distances, groups, per_view)


def _faces_args(ref_faces: torch.Tensor | None, device: torch.device) -> list:
    """Launch arguments of the optional per-(B*6) face mask of the reference (cube culling)."""
    faces = ref_faces if ref_faces is not None else _dummy_valid(device).reshape(-1)
    return [faces, int(ref_faces is not None)]


def _sweep_impl(
    ref: torch.Tensor,
    src: torch.Tensor,
    src_valid: torch.Tensor | None,
    rot: torch.Tensor,
    trans: torch.Tensor,
    distances: torch.Tensor,
    cube: bool,
    width: int,
    height: int,
    groups: int,
    fusion: int,
    per_view: bool,
    by_pixel: bool,
    ref_faces: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    fwd, _ = _generic_kernels(by_pixel, fusion, groups)
    bf = ref.shape[0]  # channels-first (B*F, C, Pf), or channels-last for the pixel kernels
    b, _, d, npix = distances.shape
    v = rot.shape[0] // b
    out, valid = _new_outputs(ref, rot, distances, groups, per_view)
    if out.numel() == 0:
        return out, valid
    total = bf * npix * (1 if by_pixel else d)
    outputs = [out, valid]
    with torch_stream(ref):
        _launch_parts(
            fwd,
            total,
            [
                ref,
                src,
                *_geometry_args(src_valid, rot, trans, distances),
                int(cube),
                width,
                height,
                v,
                groups,
                int(per_view),
                int(src_valid is not None),
                *_faces_args(ref_faces, ref.device),
            ],
            [outputs] * _cpu_workers(total, ref.device),
            wp_device(ref),
        )
    return out, valid


_sweep = torch.library.custom_op("fova_warp::sweep", _sweep_impl, mutates_args=())
_sweep.register_fake(_fake_sweep)


def _sweep_backward_impl(
    grad_out: torch.Tensor,
    ref: torch.Tensor,
    src: torch.Tensor,
    src_valid: torch.Tensor | None,
    rot: torch.Tensor,
    trans: torch.Tensor,
    distances: torch.Tensor,
    cube: bool,
    width: int,
    height: int,
    groups: int,
    fusion: int,
    per_view: bool,
    by_pixel: bool,
    ref_faces: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    _, bwd = _generic_kernels(by_pixel, fusion, groups)
    comp = _compute_dtype(ref.dtype)
    # Scatter-adds accumulate in the compute dtype (float32 for float16 features).
    bf = ref.shape[0]
    d, npix = distances.shape[2:]
    total = bf * npix * (1 if by_pixel else d) if grad_out.numel() > 0 else 0
    # per range, a source gradient of its own, and a reference gradient unless the pixel
    # kernels' (each thread adds only into its own pixel's) can be shared; summed after
    private = src.numel() + (0 if by_pixel else ref.numel())
    workers = _cpu_workers(total, ref.device, private * torch.finfo(comp).bits // 8)
    grad_ref = torch.zeros((1 if by_pixel else workers, *ref.shape), dtype=comp, device=ref.device)
    grad_src = torch.zeros((workers, *src.shape), dtype=comp, device=ref.device)
    if total > 0:
        with torch_stream(ref):
            _launch_parts(
                bwd,
                total,
                [
                    ref,
                    src,
                    *_geometry_args(src_valid, rot, trans, distances),
                    int(cube),
                    width,
                    height,
                    rot.shape[0] // distances.shape[0],
                    groups,
                    int(per_view),
                    int(src_valid is not None),
                    *_faces_args(ref_faces, ref.device),
                ],
                [[grad_ref[w % grad_ref.shape[0]], grad_src[w]] for w in range(workers)],
                wp_device(ref),
                after=[grad_out],
            )
    grad_ref = grad_ref[0] if grad_ref.shape[0] == 1 else grad_ref.sum(0)
    grad_src = grad_src[0] if workers == 1 else grad_src.sum(0)
    return grad_ref.to(ref.dtype), grad_src.to(ref.dtype)


_sweep_backward = torch.library.custom_op("fova_warp::sweep_backward", _sweep_backward_impl, mutates_args=())


@_sweep_backward.register_fake
def _(
    grad_out, ref, src, src_valid, rot, trans, distances, cube, width, height, groups, fusion, per_view, by_pixel, faces
):
    return ref.new_empty(ref.shape), src.new_empty(src.shape)


def _sweep_setup(ctx, inputs, output):
    ref, src, src_valid, rot, trans, distances, *flags = inputs
    ctx.save_for_backward(ref, src, src_valid, rot, trans, distances)
    ctx.flags = flags


def _sweep_generic_setup(ctx, inputs, output):
    ref, src, src_valid, rot, trans, distances, *flags, ref_faces = inputs
    ctx.save_for_backward(ref, src, src_valid, rot, trans, distances, ref_faces)
    ctx.flags = flags


def _sweep_grad(ctx, grad_out, grad_valid):
    *saved, ref_faces = ctx.saved_tensors
    backward = _sweep_backward_impl if getattr(ctx, "eager", False) else _sweep_backward
    grads = backward(grad_out.contiguous(), *saved, *ctx.flags, ref_faces)
    return *grads, None, None, None, None, None, None, None, None, None, None, None, None


_sweep.register_autograd(_sweep_grad, setup_context=_sweep_generic_setup)


# Options of the cooperative kernels (kernels.sweep.coop_kernels) used by the ops: the `quad`
# forward where it applies (C=128 in groups of 16, the model's features; 19 % faster than the
# shuffle kernel on an H100), else the shuffle kernels, or the tap table with `table`; `reuse`:
# the backward that scatters a run of equal taps once (22 % faster on an H100), capped at 168
# registers in the quad setting (another 10 %); `texel`: the texel-correlation forward
# (kernels.sweep.texel_forward) for gwc with G = 8 (27 % faster than quad on an H100; the backward
# stays the reuse kernel). bench/RESULTS.md has the figures;
# bench/gpu_sweep.py --coop picks another for a whole run, so that its checks and timings cover it.
COOP_VARIANT: dict[str, bool] = {"table": False, "quad": True, "reuse": True, "texel": True}
# The texel forward's (register cap in blocks per multiprocessor (0: none), distinct texels loaded
# per step, loads first) by (dtype, cube). On an H100 (2026-12-14, 05:23 UTC) the ERP kernels take
# 111 us in float32 with (5, 8, True) against 119 us before, and 105 us in float16 with (0, 8),
# whose loads-first forms took 104-111 us; the cube's were timed with (0, 4) only (bench/RESULTS.md).
TEXEL_OPTIONS: dict[tuple[torch.dtype, bool], tuple[int, int, bool]] = {
    (torch.float32, False): (5, 8, True),
    (torch.float16, False): (0, 8, False),
    (torch.float32, True): (0, 4, False),
    (torch.float16, True): (0, 4, False),
}
# The texel forward's projection with the GPU's approximate trigonometry and division: on an H100
# (2026-12-14, 17:50 UTC) 1.02x on top of 64 texels a round (kernels.sweep.TEX_ROUND) in the
# float32 ERP 96x256 forward, both together 1.03-1.04x (ERP) and 1.08-1.14x (cube) against neither;
# the float64 checks pass as with exact arithmetic.
TEXEL_FAST_MATH = True
# The texel forward's blocks run in waves of (multiprocessors x resident blocks); at the paper's
# ERP B=1 that is 4.65 waves of whole tiles on an H100, the last one two-thirds full. With
# `TEXEL_BALANCE` the blocks of the last wave sweep fewer pixels (`texel_schedule`): on an H100
# (2026-12-14, bench/tail_study.py) 1.054x in float32 and 1.033x in float16 at ERP 96x256 with
# 3-quad blocks (2-quad ones since: TEXEL_TAIL_QUADS), within 0.5 % at heights whose blocks fill
# whole waves, with the same volume bit for bit.
TEXEL_BALANCE = True


def _check_counts(fn: str, **counts: int) -> None:
    for name, n in counts.items():
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"{fn}: {name} must be a positive integer, got {n!r}")


def texel_small_blocks(rows: int, tiles: int, big: int, quads: int) -> int:
    """How many blocks of `quads` quads (1 to 3) cover what `big` whole-tile blocks (0 <= big <
    rows * tiles) leave of `rows` rows of `tiles` tiles, laid out as kernels.sweep.texel_block
    does: the rest of big's row, then whole rows, each row's last block shorter where `quads` does
    not divide it."""
    _check_counts("texel_small_blocks", rows=rows, tiles=tiles)
    if quads not in (1, 2, 3):
        raise ValueError(f"texel_small_blocks: quads must be 1, 2 or 3, got {quads!r}")
    if isinstance(big, bool) or not isinstance(big, int) or not 0 <= big < rows * tiles:
        raise ValueError(f"texel_small_blocks: big must be an integer in [0, {rows * tiles}), got {big!r}")
    row_quads = 4 * tiles
    row, first = divmod(4 * big, row_quads)
    return -(-(row_quads - first) // quads) + (rows - row - 1) * -(-row_quads // quads)


# The short blocks' size in quads. A wave model (blocks start in order as slots free up; a block
# takes as long as its quads a warp) prefers 3 (19 quad-times a slot against 20 at the paper's
# size) but on an H100 (2026-12-14, bench/tail_study.py --schedules, 15 schedules at ERP 96x256)
# four whole waves then 2-quad blocks was the fastest in both dtypes: 1.035x float32 and 1.023x
# float16 against 3-quad blocks; blocks of 1 quad, or short blocks over more than the last wave,
# lost (bench/RESULTS.md).
TEXEL_TAIL_QUADS = 2


def texel_schedule(rows: int, tiles: int, slots: int) -> tuple[int, int, int]:
    """(blocks, big, small_quads) of a texel forward over `rows` rows of `tiles` tiles (16 pixels,
    4 quads of 4) when `slots` blocks run at once: `big` whole-tile blocks fill all but the last
    wave and blocks of `small_quads` (TEXEL_TAIL_QUADS) quads the rest, row by row
    (kernels.sweep.texel_block). Where whole tiles fill whole waves, (rows * tiles, rows * tiles,
    0): every block a tile. In the wave model this never ends later than whole tiles: the tail's
    2 x its tiles blocks of half a tile take at most two half-tile waves (true of 1-quad blocks
    too, not of 3-quad ones)."""
    _check_counts("texel_schedule", rows=rows, tiles=tiles, slots=slots)
    return _texel_schedule(rows, tiles, slots)


@functools.lru_cache(maxsize=256)  # checked first: the cache would take 2.0 for 2
def _texel_schedule(rows: int, tiles: int, slots: int) -> tuple[int, int, int]:
    uniform = rows * tiles
    if uniform % slots == 0:
        return uniform, uniform, 0
    big = (uniform // slots) * slots
    return big + texel_small_blocks(rows, tiles, big, TEXEL_TAIL_QUADS), big, TEXEL_TAIL_QUADS


def _coop_kernels(dtype: torch.dtype, c: int, groups: int, fusion: int = 0, cube: bool = False, npix: int = 0):
    """(forward, backward) kernels the op launches for these features; `npix` = pixels per face."""
    cpl, lpg = _coop_config(c, groups, dtype)
    reuse = COOP_VARIANT["reuse"]
    wp_dtype = WP_DTYPE[dtype]
    if COOP_VARIANT["quad"] and (cpl, lpg) == (4, 4):  # its fastest setting in bench/RESULTS.md
        fwd, bwd = _k.coop_kernels(wp_dtype, cpl, lpg, unroll=1, min_blocks=4, quad=True, reuse=reuse, bwd_min_blocks=3)
    else:
        fwd, bwd = _k.coop_kernels(wp_dtype, cpl, lpg, table=COOP_VARIANT["table"], reuse=reuse)
    # the texel forward: gwc in groups of 8 (any cooperative C then has 4 lanes a group), texel keys in range
    faces = 6 if cube else 1
    if COOP_VARIANT["texel"] and fusion == 0 and groups == _k.TEX_GROUPS and faces * npix < _k.TEX_MAX_KEYS:
        min_blocks, batch, loads_first = TEXEL_OPTIONS[(dtype, cube)]
        fwd = _k.texel_forward(wp_dtype, cpl, cube, min_blocks, batch, TEXEL_FAST_MATH, loads_first)
    return fwd, bwd


def _coop_config(c: int, groups: int, dtype: torch.dtype) -> tuple[int, int] | None:
    """(channels per lane, lanes per group) when the cooperative kernels cover this shape, else None."""
    if dtype not in (torch.float16, torch.float32) or c % 32:
        return None
    cpl = c // 32
    cg = c // groups
    if cpl not in (1, 2, 4) or cg % cpl:
        return None
    lpg = cg // cpl
    return (cpl, lpg) if lpg & (lpg - 1) == 0 else None


def _coop_launch(kernel, ref, src, src_valid, rot, trans, distances, flags, outputs, extra=()):
    """Launch a cooperative kernel over (B, F, hypothesis chunks, pixel tiles) blocks; `outputs`
    and `extra`: flat tensors."""
    cube, width, height, groups, fusion, per_view = flags
    b, f, d, npix = distances.shape
    chunk_max = min(_k.COOP_MAX_CHUNK, _k.COOP_SMEM_FLOATS // (groups * _k.COOP_TILE))
    chunks = -(-d // chunk_max)
    d_chunk = -(-d // chunks)
    tiles = -(-npix // _k.tile_pixels(kernel))
    blocks = b * f * chunks * tiles
    schedule = ()
    if getattr(kernel, "balanced", False):  # the texel forward: the blocks of its last wave
        big, small = blocks, 0
        slots = resident_blocks(kernel, ref.device, _k.COOP_BLOCK) if TEXEL_BALANCE else None
        if slots:
            blocks, big, small = texel_schedule(b * f * chunks, tiles, slots)
        schedule = (big, small)
    launch_tensors(
        kernel,
        _k.COOP_BLOCK * blocks,
        [
            ref.reshape(-1),
            src.reshape(-1),
            *_geometry_args(src_valid, rot, trans, distances),
            int(cube),
            width,
            height,
            rot.shape[0] // b,
            groups,
            int(per_view),
            int(src_valid is not None),
            fusion,
            tiles,
            chunks,
            d_chunk,
            *schedule,
            *extra,  # the backward's incoming gradient comes before the outputs
            *outputs,
        ],
        wp_device(ref),
        launch_stream(ref),
        _k.COOP_BLOCK,
    )


def _sweep_coop_impl(
    ref: torch.Tensor,
    src: torch.Tensor,
    src_valid: torch.Tensor | None,
    rot: torch.Tensor,
    trans: torch.Tensor,
    distances: torch.Tensor,
    cube: bool,
    width: int,
    height: int,
    groups: int,
    fusion: int,
    per_view: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """ref (B*F, Pf, C), src (B*V*F, Pf, C) channels-last; outputs as `_sweep`'s."""
    out, valid = _new_outputs(ref, rot, distances, groups, per_view)
    if out.numel() == 0:
        return out, valid
    fwd, _ = _coop_kernels(ref.dtype, ref.shape[2], groups, fusion, cube, ref.shape[1])
    flags = (cube, width, height, groups, fusion, per_view)
    _coop_launch(fwd, ref, src, src_valid, rot, trans, distances, flags, [out.reshape(-1), valid])
    return out, valid


_sweep_coop = torch.library.custom_op("fova_warp::sweep_coop", _sweep_coop_impl, mutates_args=())
_sweep_coop.register_fake(_fake_sweep)


def _sweep_coop_backward_impl(
    grad_out: torch.Tensor,
    ref: torch.Tensor,
    src: torch.Tensor,
    src_valid: torch.Tensor | None,
    rot: torch.Tensor,
    trans: torch.Tensor,
    distances: torch.Tensor,
    cube: bool,
    width: int,
    height: int,
    groups: int,
    fusion: int,
    per_view: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    grad_ref = torch.zeros(ref.shape, dtype=torch.float32, device=ref.device)
    grad_src = torch.zeros(src.shape, dtype=torch.float32, device=ref.device)
    if grad_out.numel() > 0:
        _, bwd = _coop_kernels(ref.dtype, ref.shape[2], groups, fusion, cube, ref.shape[1])
        flags = (cube, width, height, groups, fusion, per_view)
        _coop_launch(
            bwd,
            ref,
            src,
            src_valid,
            rot,
            trans,
            distances,
            flags,
            [grad_ref.reshape(-1), grad_src.reshape(-1)],
            extra=(grad_out.reshape(-1),),
        )
    return grad_ref.to(ref.dtype), grad_src.to(ref.dtype)


_sweep_coop_backward = torch.library.custom_op(
    "fova_warp::sweep_coop_backward", _sweep_coop_backward_impl, mutates_args=()
)


@_sweep_coop_backward.register_fake
def _(grad_out, ref, src, src_valid, rot, trans, distances, cube, width, height, groups, fusion, per_view):
    return ref.new_empty(ref.shape), src.new_empty(src.shape)


def _sweep_coop_grad(ctx, grad_out, grad_valid):
    ref, src, src_valid, rot, trans, distances = ctx.saved_tensors
    backward = _sweep_coop_backward_impl if getattr(ctx, "eager", False) else _sweep_coop_backward
    grad_ref, grad_src = backward(grad_out.contiguous(), ref, src, src_valid, rot, trans, distances, *ctx.flags)
    return grad_ref, grad_src, None, None, None, None, None, None, None, None, None, None


_sweep_coop.register_autograd(_sweep_coop_grad, setup_context=_sweep_setup)


class _Eager(torch.autograd.Function):
    """Eager autograd around a sweep op's implementation with the setup and gradient functions its
    custom op registers: the custom-op dispatch costs about 0.2 ms a call on the dev VM, more than
    the rest of the host path; `torch.compile` still sees the custom ops (`_dispatch`)."""

    @staticmethod
    def forward(ctx, impl, setup, grad, *inputs):
        output = impl(*inputs)
        setup(ctx, inputs, output)
        ctx.eager = True
        ctx.grad = grad
        ctx.mark_non_differentiable(output[1])
        return output

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out, grad_valid):
        return None, None, None, *ctx.grad(ctx, grad_out, grad_valid)


def _dispatch(op, impl, setup, grad, *inputs) -> tuple[torch.Tensor, torch.Tensor]:
    if torch.compiler.is_compiling():
        return op(*inputs)
    if not (torch.is_grad_enabled() and (inputs[0].requires_grad or inputs[1].requires_grad)):
        return impl(*inputs)
    return _Eager.apply(impl, setup, grad, *inputs)


# ------------------------------------------------------------------------------- public API


def _check_features(ref_feat: object, src_feats: object) -> tuple[bool, int, int, int, int, int]:
    """-> (cube, B, V, C, height, width) after checking both feature maps."""
    if not isinstance(ref_feat, torch.Tensor):
        raise TypeError(f"ref_feat must be a torch.Tensor, got {type(ref_feat).__name__}")
    if not isinstance(src_feats, torch.Tensor):
        raise TypeError(f"src_feats must be a torch.Tensor, got {type(src_feats).__name__}")
    if ref_feat.dtype not in _FLOATS:
        raise TypeError(f"ref_feat must be float16, float32 or float64, got {ref_feat.dtype}")
    if src_feats.dtype != ref_feat.dtype:
        raise TypeError(f"src_feats must have ref_feat's dtype {ref_feat.dtype}, got {src_feats.dtype}")
    if src_feats.device != ref_feat.device:
        raise ValueError(f"src_feats must be on ref_feat's device {ref_feat.device}, got {src_feats.device}")
    if ref_feat.ndim == 4:
        cube = False
        b, c, h, w = ref_feat.shape
        if w % 2:
            raise ValueError(f"ref_feat: an ERP needs an even width (pole crossing), got {tuple(ref_feat.shape)}")
    elif ref_feat.ndim == 5 and ref_feat.shape[1] == 6 and ref_feat.shape[3] == ref_feat.shape[4]:
        cube = True
        b, _, c, h, w = ref_feat.shape
    else:
        raise ValueError(f"ref_feat must be an ERP (B, C, H, W) or a cube (B, 6, C, W, W), got {tuple(ref_feat.shape)}")
    if src_feats.ndim != ref_feat.ndim + 1 or src_feats.shape[0] != b or src_feats.shape[2:] != ref_feat.shape[1:]:
        want = "(B, V, 6, C, W, W)" if cube else "(B, V, C, H, W)"
        raise ValueError(
            f"src_feats must be {want} matching ref_feat {tuple(ref_feat.shape)}, got {tuple(src_feats.shape)}"
        )
    v = src_feats.shape[1]
    if v < 1:
        raise ValueError(f"src_feats must hold at least one source view, got {tuple(src_feats.shape)}")
    return cube, b, v, c, h, w


def _check_float(name: str, t: object, device: torch.device) -> torch.Tensor:
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if not t.is_floating_point():
        raise TypeError(f"{name} must be floating point, got {t.dtype}")
    if t.device != device:
        raise ValueError(f"{name} must be on ref_feat's device {device}, got {t.device}")
    return t


def _prepare_geometry(
    src_from_ref: torch.Tensor, distances: torch.Tensor, comp: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """distances in the compute dtype -> rotations (B*V, 3, 3) and translations (B*V, 3) in the
    compute dtype, and the value checks' verdict (2,) int32 (see kernels.sweep.geometry_kernel),
    from one launch."""
    b, v = src_from_ref.shape[:2]
    pose = src_from_ref.detach().reshape(b * v, 4, 4)
    if pose.dtype not in (torch.float32, torch.float64):
        pose = pose.float()
    pose = pose.contiguous()
    flat = distances.reshape(-1)
    device = pose.device
    rot = torch.empty((b * v, 3, 3), dtype=comp, device=device)
    trans = torch.empty((b * v, 3), dtype=comp, device=device)
    bad = torch.zeros(2, dtype=torch.int32, device=device)
    launch_tensors(
        _k.geometry_kernel(WP_DTYPE[pose.dtype], WP_DTYPE[comp]),
        max(b * v, flat.numel()),
        [pose, flat, rot, trans, bad],
        wp_device(pose),
        launch_stream(pose),
    )
    return rot, trans, bad


# The CUDA inputs whose values the last call checked: (pose, pose version, distances, distances
# version), the tensors held weakly. Reading a verdict back waits for everything queued before it
# on the stream (the previous step's backward, say), so a caller looping over the same poses and
# hypotheses would wait every call; a tensor's version counter moves with every in-place change
# torch makes to it, so while both are the same objects at the same versions their check stands.
_CHECKED: list[tuple] = []


def _already_checked(src_from_ref: torch.Tensor, distances: torch.Tensor) -> bool:
    if not _CHECKED or src_from_ref.is_inference() or distances.is_inference():
        return False
    pose_ref, pose_version, dist_ref, dist_version = _CHECKED[0]
    return (
        pose_ref() is src_from_ref
        and dist_ref() is distances
        and src_from_ref._version == pose_version
        and distances._version == dist_version
    )


def _remember_checked(src_from_ref: torch.Tensor, distances: torch.Tensor) -> None:
    _CHECKED.clear()
    if not (src_from_ref.is_inference() or distances.is_inference()):
        _CHECKED.append((weakref.ref(src_from_ref), src_from_ref._version, weakref.ref(distances), distances._version))


def _raise_on_bad_values(bad: list[bool]) -> None:
    """bad: [src_from_ref not all finite, distances not all finite and > 0]."""
    if bad[0]:
        raise ValueError("src_from_ref must be finite")
    if bad[1]:
        raise ValueError("distances must be finite and > 0")


def _distance_view(dist: torch.Tensor, cube: bool, b: int, h: int, w: int):
    """(D,), (B, D) or per pixel -> (B, F, D, Pf) (broadcast, not copied)."""
    f, npix = (6, w * w) if cube else (1, h * w)
    per_pixel = (b, 6, None, w, w) if cube else (b, None, h, w)
    if dist.ndim == 1:
        return dist.view(1, 1, -1, 1).expand(b, f, dist.shape[0], npix)
    if dist.ndim == 2 and dist.shape[0] == b:
        return dist.view(b, 1, -1, 1).expand(b, f, dist.shape[1], npix)
    if dist.ndim == len(per_pixel) and all(s is None or s == n for s, n in zip(per_pixel, dist.shape, strict=True)):
        if cube:
            return dist.reshape(b, 6, dist.shape[2], npix)
        return dist.reshape(b, 1, dist.shape[1], npix)
    want = "(B, 6, D, W, W)" if cube else "(B, D, H, W)"
    raise ValueError(f"distances must be (D,), (B, D) or {want} with B={b}, got {tuple(dist.shape)}")


def build_cost_volume(
    ref_feat: torch.Tensor,
    src_feats: torch.Tensor,
    src_from_ref: torch.Tensor,
    distances: torch.Tensor,
    *,
    fusion: str = "gwc",
    groups: int = 8,
    src_valid: torch.Tensor | None = None,
    per_view: bool = False,
    ref_faces: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sphere-sweep cost volume between a reference and V source feature maps (paper Eq. 2-3).

    ref_feat: ERP (B, C, H, W) (W even) or cube (B, 6, C, W, W), float16/32/64; float16 is
        accumulated in float32. bfloat16 (bfloat16 autocast) is swept as float32, and the
        volume is returned in bfloat16.
    src_feats: (B, V, C, H, W) or (B, V, 6, C, W, W), V >= 1, ref_feat's dtype and device.
    src_from_ref: (B, V, 4, 4) floating; X_src = R X_ref + t maps the reference's canonical frame
        into each source's canonical frame (only the top 3x4 is used).
    distances: hypotheses along the reference rays, > 0: (D,), (B, D) or per pixel
        (B, D, H, W) / (B, 6, D, W, W). No gradient flows to them or to the poses.
    fusion: "gwc" (mean over each group's C/G channels of ref * source, averaged over the
        sources that see the point) or "variance" (per-channel variance over the reference and
        the sources that see it, averaged within each group).
    groups: G, dividing C.
    src_valid: optional (B, V, H, W) / (B, V, 6, W, W) bool, the source pixels holding data.
    per_view: keep the source axis instead of averaging over sources.
    ref_faces: cube only, optional (B, 6) bool, the reference faces to sweep (face culling: a
        face with no valid pixel need not be computed); the others come back zero and unseen,
        with no gradient.

    A source sees a point when the point is not at its centre and all of its bilinear taps land
    on pixels marked valid. Returns (volume, valid), volume of ref_feat's dtype:
      ERP  (B, G, D, H, W) and (B, D, H, W) bool; with per_view (B, V, G, D, H, W), (B, V, D, H, W);
      cube (B, 6, G, D, W, W) and (B, 6, D, W, W); with per_view (B, V, 6, G, D, W, W), (B, V, 6, D, W, W).
    `valid` is where at least one source (per_view: that source) saw the point; the volume is 0
    elsewhere. Differentiable w.r.t. ref_feat and src_feats; the warped (B, V, C, D, ...) volume
    is never formed.
    """
    return sweep_with(
        ref_feat,
        src_feats,
        src_from_ref,
        distances,
        fusion=fusion,
        groups=groups,
        src_valid=src_valid,
        per_view=per_view,
        ref_faces=ref_faces,
        impl="auto",
    )


def sweep_with(
    ref_feat: torch.Tensor,
    src_feats: torch.Tensor,
    src_from_ref: torch.Tensor,
    distances: torch.Tensor,
    *,
    fusion: str = "gwc",
    groups: int = 8,
    src_valid: torch.Tensor | None = None,
    per_view: bool = False,
    ref_faces: torch.Tensor | None = None,
    impl: str = "auto",
) -> tuple[torch.Tensor, torch.Tensor]:
    """`build_cost_volume` with a choice of kernels (tests and benchmarks pin one):
    "generic" (thread per hypothesis and pixel, channels-first; CPU and CUDA, any shape and
    dtype), "pixel" (gwc with G <= 16: thread per pixel looping over the hypotheses, a channel
    loop per distinct source texel; CPU and CUDA, fastest on the CPU), "coop" (CUDA,
    float16/32, C/32 in {1, 2, 4} channels per lane, gwc or variance with one source or per
    view; channels-last features are used in place, others are transposed into a copy) or
    "auto" (coop where it applies on CUDA, pixel where it applies on the CPU, else generic)."""
    if impl not in _IMPLS:
        raise ValueError(f"impl must be one of {_IMPLS}, got {impl!r}")
    # the kernels load float16/32/64 only; bfloat16 has float32's range, so it is swept in float32
    bf16 = isinstance(ref_feat, torch.Tensor) and ref_feat.dtype == torch.bfloat16
    if bf16:
        if not isinstance(src_feats, torch.Tensor) or src_feats.dtype != torch.bfloat16:
            got = src_feats.dtype if isinstance(src_feats, torch.Tensor) else type(src_feats).__name__
            raise TypeError(f"src_feats must have ref_feat's dtype torch.bfloat16, got {got}")
        ref_feat, src_feats = ref_feat.float(), src_feats.float()
    cube, b, v, c, h, w = _check_features(ref_feat, src_feats)
    device = ref_feat.device
    if fusion not in _FUSIONS:
        raise ValueError(f"fusion must be one of {sorted(_FUSIONS)}, got {fusion!r}")
    if isinstance(groups, bool) or not isinstance(groups, int) or groups < 1 or c % groups:
        raise ValueError(f"groups must be a positive integer dividing C={c}, got {groups!r}")
    _check_float("src_from_ref", src_from_ref, device)
    if src_from_ref.shape != (b, v, 4, 4):
        raise ValueError(f"src_from_ref must be (B, V, 4, 4) = ({b}, {v}, 4, 4), got {tuple(src_from_ref.shape)}")
    _check_float("distances", distances, device)
    if distances.numel() == 0:
        raise ValueError(f"distances must hold at least one hypothesis, got {tuple(distances.shape)}")
    comp = _compute_dtype(ref_feat.dtype)
    dist_comp = distances.detach().to(comp)  # converted once, for the views and the checks
    dist = _distance_view(dist_comp, cube, b, h, w)
    # Warp arrays and the kernels' flat offsets are 32-bit: a larger tensor would wrap silently.
    volume = b * (v if per_view else 1) * dist.shape[1] * groups * dist.shape[2] * dist.shape[3]
    largest = max(volume, src_feats.numel(), distances.numel())
    if largest > _MAX_ELEMENTS:
        raise ValueError(
            f"build_cost_volume: this call's volume or inputs hold {largest} elements, more than the "
            f"kernels' 32-bit indices reach ({_MAX_ELEMENTS}); sweep fewer hypotheses, views or samples at a time"
        )
    rot, trans, bad = _prepare_geometry(src_from_ref, dist_comp, comp)
    pending = None
    # Reading the verdict needs the host to see it, which CUDA-graph capture forbids: a captured
    # call (fova_warp.graphs) checks its inputs on the host before every replay instead.
    capturing = ref_feat.is_cuda and torch.cuda.is_current_stream_capturing()
    if not capturing and not (ref_feat.is_cuda and _already_checked(src_from_ref, distances)):
        if ref_feat.is_cuda:
            # The verdict travels to pinned memory behind the inputs and is read once the sweep is
            # queued, so the host waits for the inputs, not for the sweep, and the GPU does not idle
            # through the rest of this call. Queuing first is safe: the kernels clamp non-finite
            # projections to valid texels and count them unseen; a bad call's volume is dropped.
            verdict = torch.empty(2, dtype=torch.int32, pin_memory=True)
            verdict.copy_(bad, non_blocking=True)
            ready = torch.cuda.Event()
            ready.record(torch.cuda.current_stream(device))
            pending = (verdict, ready)
        else:
            _raise_on_bad_values(bad.tolist())
    f = 6 if cube else 1
    valid_rows = None
    if src_valid is not None:
        if not isinstance(src_valid, torch.Tensor):
            raise TypeError(f"src_valid must be a torch.Tensor or None, got {type(src_valid).__name__}")
        if src_valid.dtype != torch.bool:
            raise TypeError(f"src_valid must be bool, got {src_valid.dtype}")
        want = (b, v, 6, w, w) if cube else (b, v, h, w)
        if tuple(src_valid.shape) != want:
            raise ValueError(f"src_valid must have shape {want}, got {tuple(src_valid.shape)}")
        if src_valid.device != device:
            raise ValueError(f"src_valid must be on ref_feat's device {device}, got {src_valid.device}")
        valid_rows = src_valid.contiguous().view(torch.uint8).reshape(b * v * f, -1)
    if ref_faces is not None:
        if not cube:
            raise ValueError("ref_faces applies to cube maps only (an ERP has no faces to cull)")
        if not isinstance(ref_faces, torch.Tensor):
            raise TypeError(f"ref_faces must be a torch.Tensor or None, got {type(ref_faces).__name__}")
        if ref_faces.dtype != torch.bool:
            raise TypeError(f"ref_faces must be bool, got {ref_faces.dtype}")
        if tuple(ref_faces.shape) != (b, 6):
            raise ValueError(f"ref_faces must have shape ({b}, 6), got {tuple(ref_faces.shape)}")
        if ref_faces.device != device:
            raise ValueError(f"ref_faces must be on ref_feat's device {device}, got {ref_faces.device}")
    npix = dist.shape[-1]
    coop_ok = (
        ref_feat.is_cuda
        and _coop_config(c, groups, ref_feat.dtype) is not None
        and (fusion == "gwc" or per_view or v == 1)
    )
    if impl == "coop" and not coop_ok:
        raise ValueError(f"impl='coop' does not cover this call (device, dtype, C={c}, groups={groups}, fusion)")
    pixel_ok = fusion == "gwc" and groups <= _k.PIX_MAX_GROUPS
    if impl == "pixel" and not pixel_ok:
        raise ValueError(f"impl='pixel' covers gwc with groups <= {_k.PIX_MAX_GROUPS}, got {fusion!r}, groups={groups}")
    use_coop = impl in ("auto", "coop") and coop_ok
    by_pixel = impl == "pixel" or (impl == "auto" and not ref_feat.is_cuda and pixel_ok)
    if use_coop:
        ref_in, src_in = _channels_last(ref_feat, src_feats, cube, b, v, c, npix)
        # 16-byte vector loads need aligned rows (a view into a larger tensor may not be).
        ref_in, src_in = (t if t.data_ptr() % 16 == 0 else t.clone() for t in (ref_in, src_in))
        args = (ref_in, src_in, valid_rows, rot, trans, dist, cube, w, h, groups, _FUSIONS[fusion], per_view)
        out, valid = _dispatch(_sweep_coop, _sweep_coop_impl, _sweep_setup, _sweep_coop_grad, *args)
    else:
        if by_pixel:
            ref_in, src_in = _channels_last(ref_feat, src_feats, cube, b, v, c, npix)
        else:
            ref_in = ref_feat.contiguous().reshape(b * f, c, npix)
            src_in = src_feats.contiguous().reshape(b * v * f, c, npix)
        faces = None if ref_faces is None else ref_faces.contiguous().view(torch.uint8).reshape(-1)
        args = (
            ref_in,
            src_in,
            valid_rows,
            rot,
            trans,
            dist,
            cube,
            w,
            h,
            groups,
            _FUSIONS[fusion],
            per_view,
            by_pixel,
            faces,
        )
        out, valid = _dispatch(_sweep, _sweep_impl, _sweep_generic_setup, _sweep_grad, *args)
    if pending is not None:
        verdict, ready = pending
        ready.synchronize()
        _raise_on_bad_values(verdict.tolist())
        _remember_checked(src_from_ref, distances)
    d = dist.shape[2]
    lead = (b, v) if per_view else (b,)
    spatial = (6, groups, d, w, w) if cube else (groups, d, h, w)
    vspatial = (6, d, w, w) if cube else (d, h, w)
    out = out.reshape(*lead, *spatial)
    valid = valid.view(torch.bool).reshape(*lead, *vspatial)
    if ref_faces is not None and use_coop:
        # the cooperative kernels sweep every face: mask the culled ones afterwards
        keep = ref_faces.view(b, *(1,) * (len(lead) - 1), 6, 1, 1, 1, 1)
        out = torch.where(keep, out, 0.0)
        valid = valid & keep[..., 0]
    return (out.to(torch.bfloat16) if bf16 else out), valid


# ------------------------------------------------------------------------------ hypotheses


def _channels_last(ref_feat, src_feats, cube: bool, b: int, v: int, c: int, npix: int):
    """(B*F, Pf, C) and (B*V*F, Pf, C) channels-last features: free when they already are in memory."""
    f = 6 if cube else 1
    last = (0, 2, 3, 1) if not cube else (0, 1, 3, 4, 2)
    ref_in = ref_feat.permute(*last).contiguous().reshape(b * f, npix, c)
    src_in = src_feats.permute(0, 1, *[a + 1 for a in last[1:]]).contiguous().reshape(b * v * f, npix, c)
    return ref_in, src_in


def _check_range(d_min: float, d_max: float, num: int) -> None:
    if not (math.isfinite(d_min) and math.isfinite(d_max) and 0 < d_min < d_max):
        raise ValueError(f"d_min and d_max must be finite with 0 < d_min < d_max, got {d_min}, {d_max}")
    if isinstance(num, bool) or not isinstance(num, int) or num < 2:
        raise ValueError(f"num must be an integer >= 2, got {num!r}")


def reciprocal_tangent_distances(
    d_min: float, d_max: float, num: int, *, dtype: torch.dtype = torch.float32, device="cpu"
) -> torch.Tensor:
    """(num,) increasing hypotheses d = f(x) = 2 / (pi tan(pi x / 2)), x uniform between
    f^-1(d_max) and f^-1(d_min) (paper Sec. 4.5): dense near d_min, sparse towards d_max; the
    ends are exactly d_min and d_max."""
    _check_range(d_min, d_max, num)
    inv = lambda d: 2.0 / math.pi * math.atan(2.0 / (math.pi * d))  # noqa: E731
    x = torch.linspace(inv(d_min), inv(d_max), num, dtype=torch.float64)
    d = 2.0 / (math.pi * torch.tan(math.pi * x / 2.0))
    d[0], d[-1] = d_min, d_max
    return d.to(dtype=dtype, device=device)


def inverse_distances(
    d_min: float, d_max: float, num: int, *, dtype: torch.dtype = torch.float32, device="cpu"
) -> torch.Tensor:
    """(num,) increasing hypotheses uniform in inverse distance between 1/d_min and 1/d_max."""
    _check_range(d_min, d_max, num)
    d = 1.0 / torch.linspace(1.0 / d_min, 1.0 / d_max, num, dtype=torch.float64)
    d[0], d[-1] = d_min, d_max
    return d.to(dtype=dtype, device=device)


def normalise_baseline(cam_to_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Scale each sample's scene so that views 0 and 1 are one unit apart (indoor models).

    cam_to_world: (B, V, 4, 4) floating, V >= 2. Returns (cam_to_world with every translation
    divided by the sample's baseline, baseline (B,) = ||t_1 - t_0||); multiply predicted
    distances by the baseline to return to the original units.
    """
    if not isinstance(cam_to_world, torch.Tensor) or not cam_to_world.is_floating_point():
        raise TypeError("cam_to_world must be a floating torch.Tensor")
    if cam_to_world.ndim != 4 or cam_to_world.shape[1] < 2 or cam_to_world.shape[2:] != (4, 4):
        raise ValueError(f"cam_to_world must be (B, V, 4, 4) with V >= 2, got {tuple(cam_to_world.shape)}")
    baseline = torch.linalg.vector_norm(cam_to_world[:, 1, :3, 3] - cam_to_world[:, 0, :3, 3], dim=-1)
    if not bool((torch.isfinite(baseline) & (baseline > 0)).all()):
        raise ValueError("cam_to_world: views 0 and 1 must be at distinct, finite positions")
    scaled = cam_to_world.clone()
    scaled[:, :, :3, 3] = cam_to_world[:, :, :3, 3] / baseline[:, None, None]
    return scaled, baseline
