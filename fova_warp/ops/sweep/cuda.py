"""The sweep's CUDA custom ops over the cooperative kernels (a warp per pixel, channels-last) and
the texel-correlation forward, built and scheduled as a `SweepTuning` says.
"""

from __future__ import annotations

import torch

from fova_warp._warp import WP_DTYPE, launch_stream, launch_tensors, resident_blocks, wp_device
from fova_warp.kernels import sweep as _k

from .common import fake_sweep, fake_sweep_backward, new_outputs, op_schema, sweep_args
from .schedule import texel_schedule
from .tuning import SweepTuning, default_tuning

__all__ = ["coop_config", "coop_kernels", "sweep_coop_op", "sweep_coop_impl", "sweep_coop_backward_impl"]


def coop_config(c: int, groups: int, dtype: torch.dtype) -> tuple[int, int] | None:
    """(channels per lane, lanes per group) when the cooperative kernels cover this shape, else None."""
    if dtype not in (torch.float16, torch.float32) or c % 32:
        return None
    channels_per_lane = c // 32
    per_group = c // groups
    if channels_per_lane not in (1, 2, 4) or per_group % channels_per_lane:
        return None
    lanes_per_group = per_group // channels_per_lane
    return (channels_per_lane, lanes_per_group) if lanes_per_group & (lanes_per_group - 1) == 0 else None


def coop_kernels(
    dtype: torch.dtype,
    c: int,
    groups: int,
    fusion: int = 0,
    cube: bool = False,
    npix: int = 0,
    tuning: SweepTuning | None = None,
) -> tuple:
    """(forward, backward) kernels the op launches for these features under `tuning` (the default
    for dtype and layout when None); `npix` = pixels per face."""
    if tuning is None:
        tuning = default_tuning(dtype, cube)
    channels_per_lane, lanes_per_group = coop_config(c, groups, dtype)
    wp_dtype = WP_DTYPE[dtype]
    # the backward scatters each run of equal taps once; in the quad setting its registers are
    # capped for 3 blocks a multiprocessor (bench/RESULTS.md)
    if tuning.quad and (channels_per_lane, lanes_per_group) == (4, 4):
        fwd, bwd = _k.coop_kernels(wp_dtype, 4, 4, unroll=1, min_blocks=4, quad=True, bwd_min_blocks=3)
    else:
        fwd, bwd = _k.coop_kernels(wp_dtype, channels_per_lane, lanes_per_group)
    # the texel forward: gwc in groups of 8 (any cooperative C then has 4 lanes a group), texel keys in range
    faces = 6 if cube else 1
    if tuning.texel and fusion == 0 and groups == _k.TEX_GROUPS and faces * npix < _k.TEX_MAX_KEYS:
        fwd = _k.texel_forward(
            wp_dtype,
            channels_per_lane,
            cube,
            tuning.texel_min_blocks,
            tuning.texel_batch,
            tuning.texel_fast_math,
            tuning.texel_loads_first,
        )
    return fwd, bwd


def _coop_launch(kernel, ref, src, src_valid, rot, trans, distances, flags, tuning, outputs, extra=()):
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
        slots = resident_blocks(kernel, ref.device, _k.COOP_BLOCK) if tuning.texel_balance else None
        if slots:
            blocks, big, small = texel_schedule(b * f * chunks, tiles, slots, tuning.texel_tail_quads)
        schedule = (big, small)
    args = sweep_args(
        ref.reshape(-1), src.reshape(-1), src_valid, rot, trans, distances, cube, width, height, groups, per_view
    )
    launch_tensors(
        kernel,
        _k.COOP_BLOCK * blocks,
        [
            *args,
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


# The ops' arguments: common.SWEEP_INPUTS, then the tuning as SweepTuning.as_ints().
_PATH_INPUTS = "SymInt[] tuning"


def sweep_coop_impl(
    ref, src, src_valid, rot, trans, distances, cube, width, height, groups, fusion, per_view, tuning
) -> tuple[torch.Tensor, torch.Tensor]:
    """ref (B*F, Pf, C), src (B*V*F, Pf, C) channels-last; outputs as the generic op's;
    `tuning`: SweepTuning.as_ints()."""
    out, valid = new_outputs(ref, rot, distances, groups, per_view)
    if out.numel() == 0:
        return out, valid
    tuned = SweepTuning.from_ints(tuning)
    fwd, _ = coop_kernels(ref.dtype, ref.shape[2], groups, fusion, cube, ref.shape[1], tuned)
    flags = (cube, width, height, groups, fusion, per_view)
    _coop_launch(fwd, ref, src, src_valid, rot, trans, distances, flags, tuned, [out.reshape(-1), valid])
    return out, valid


sweep_coop_op = torch.library.custom_op(
    "fova_warp::sweep_coop", sweep_coop_impl, mutates_args=(), schema=op_schema(_PATH_INPUTS)
)
sweep_coop_op.register_fake(fake_sweep)


def sweep_coop_backward_impl(
    grad_out, ref, src, src_valid, rot, trans, distances, cube, width, height, groups, fusion, per_view, tuning
) -> tuple[torch.Tensor, torch.Tensor]:
    """The gradients of ref and src for `grad_out`, the forward's volume's; then the forward's arguments."""
    grad_ref = torch.zeros(ref.shape, dtype=torch.float32, device=ref.device)
    grad_src = torch.zeros(src.shape, dtype=torch.float32, device=ref.device)
    if grad_out.numel() > 0:
        tuned = SweepTuning.from_ints(tuning)
        _, bwd = coop_kernels(ref.dtype, ref.shape[2], groups, fusion, cube, ref.shape[1], tuned)
        flags = (cube, width, height, groups, fusion, per_view)
        grads = [grad_ref.reshape(-1), grad_src.reshape(-1)]
        _coop_launch(
            bwd, ref, src, src_valid, rot, trans, distances, flags, tuned, grads, extra=(grad_out.reshape(-1),)
        )
    return grad_ref.to(ref.dtype), grad_src.to(ref.dtype)


sweep_coop_backward_op = torch.library.custom_op(
    "fova_warp::sweep_coop_backward",
    sweep_coop_backward_impl,
    mutates_args=(),
    schema=op_schema(_PATH_INPUTS, backward=True),
)
sweep_coop_backward_op.register_fake(fake_sweep_backward)


def sweep_coop_setup(ctx, inputs, output):
    ref, src, src_valid, rot, trans, distances, *flags = inputs
    ctx.save_for_backward(ref, src, src_valid, rot, trans, distances)
    ctx.flags = flags


def sweep_coop_grad(ctx, grad_out, grad_valid):
    ref, src, src_valid, rot, trans, distances = ctx.saved_tensors
    backward = sweep_coop_backward_impl if getattr(ctx, "eager", False) else sweep_coop_backward_op
    grad_ref, grad_src = backward(grad_out.contiguous(), ref, src, src_valid, rot, trans, distances, *ctx.flags)
    return grad_ref, grad_src, None, None, None, None, None, None, None, None, None, None, None


sweep_coop_op.register_autograd(sweep_coop_grad, setup_context=sweep_coop_setup)
