"""The sweep's custom ops over the generic and pixel kernels: the CPU's path (split over torch's
host threads), and CUDA's where the cooperative kernels do not apply.
"""

from __future__ import annotations

import torch

from fova_warp._warp import cpu_parts, launch_parallel, part_bounds, torch_stream, wp_device
from fova_warp.kernels import sweep as _k

from .common import compute_dtype, dummy_valid, fake_sweep, fake_sweep_backward, new_outputs, op_schema, sweep_args

__all__ = ["sweep_op", "sweep_impl", "sweep_backward_impl", "sweep_grad", "sweep_setup"]

_FWD = (_k.sweep_gwc_fwd, _k.sweep_variance_fwd)
_BWD = (_k.sweep_gwc_bwd, _k.sweep_variance_bwd)


def _generic_kernels(by_pixel: bool, fusion: int, groups: int) -> tuple:
    """(forward, backward) of the `sweep` op: gwc's pixel kernels (a thread per pixel) or the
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
# own pixel's, so that one is shared). One range per host thread: each extra launch costs
# GIL-held Python, more than finer ranges gained in balance (bench/RESULTS.md).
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


def _inputs(ref, src, src_valid, rot, trans, distances, cube, width, height, groups, per_view, ref_faces) -> list:
    """The generic and pixel kernels' arguments before `start`: the sweep's, then the optional
    per-(B*6) face mask of the reference (cube culling)."""
    faces = ref_faces if ref_faces is not None else dummy_valid(ref.device).reshape(-1)
    args = sweep_args(ref, src, src_valid, rot, trans, distances, cube, width, height, groups, per_view)
    return [*args, faces, int(ref_faces is not None)]


# The ops' arguments: common.SWEEP_INPUTS, then these (ref_faces: the (B*6,) uint8 mask of the
# reference faces to sweep, or None for all).
_PATH_INPUTS = "bool by_pixel, Tensor? ref_faces"


def sweep_impl(
    ref, src, src_valid, rot, trans, distances, cube, width, height, groups, fusion, per_view, by_pixel, ref_faces
) -> tuple[torch.Tensor, torch.Tensor]:
    """The forward; arguments as the op's schema: common.SWEEP_INPUTS, then `_PATH_INPUTS`."""
    fwd, _ = _generic_kernels(by_pixel, fusion, groups)
    bf = ref.shape[0]  # channels-first (B*F, C, Pf), or channels-last for the pixel kernels
    d, npix = distances.shape[2:]
    out, valid = new_outputs(ref, rot, distances, groups, per_view)
    if out.numel() == 0:
        return out, valid
    total = bf * npix * (1 if by_pixel else d)
    inputs = _inputs(ref, src, src_valid, rot, trans, distances, cube, width, height, groups, per_view, ref_faces)
    with torch_stream(ref):
        _launch_parts(fwd, total, inputs, [[out, valid]] * _cpu_workers(total, ref.device), wp_device(ref))
    return out, valid


sweep_op = torch.library.custom_op("fova_warp::sweep", sweep_impl, mutates_args=(), schema=op_schema(_PATH_INPUTS))
sweep_op.register_fake(fake_sweep)


def sweep_backward_impl(
    grad_out,
    ref,
    src,
    src_valid,
    rot,
    trans,
    distances,
    cube,
    width,
    height,
    groups,
    fusion,
    per_view,
    by_pixel,
    ref_faces,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The gradients of ref and src for `grad_out`, the forward's volume's; then the forward's arguments."""
    _, bwd = _generic_kernels(by_pixel, fusion, groups)
    comp = compute_dtype(ref.dtype)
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
        inputs = _inputs(ref, src, src_valid, rot, trans, distances, cube, width, height, groups, per_view, ref_faces)
        outputs = [[grad_ref[w % grad_ref.shape[0]], grad_src[w]] for w in range(workers)]
        with torch_stream(ref):
            _launch_parts(bwd, total, inputs, outputs, wp_device(ref), after=[grad_out])
    grad_ref = grad_ref[0] if grad_ref.shape[0] == 1 else grad_ref.sum(0)
    grad_src = grad_src[0] if workers == 1 else grad_src.sum(0)
    return grad_ref.to(ref.dtype), grad_src.to(ref.dtype)


sweep_backward_op = torch.library.custom_op(
    "fova_warp::sweep_backward", sweep_backward_impl, mutates_args=(), schema=op_schema(_PATH_INPUTS, backward=True)
)
sweep_backward_op.register_fake(fake_sweep_backward)


def sweep_setup(ctx, inputs, output):
    ref, src, src_valid, rot, trans, distances, *flags, ref_faces = inputs
    ctx.save_for_backward(ref, src, src_valid, rot, trans, distances, ref_faces)
    ctx.flags = flags


def sweep_grad(ctx, grad_out, grad_valid):
    *saved, ref_faces = ctx.saved_tensors
    backward = sweep_backward_impl if getattr(ctx, "eager", False) else sweep_backward_op
    grads = backward(grad_out.contiguous(), *saved, *ctx.flags, ref_faces)
    return *grads, None, None, None, None, None, None, None, None, None, None, None, None


sweep_op.register_autograd(sweep_grad, setup_context=sweep_setup)
