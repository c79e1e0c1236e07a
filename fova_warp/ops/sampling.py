"""Torch ops over kernels/sampling.py: cube maps sampled at directions, ERPs at normalised (u, v).

Each op is a `torch.library.custom_op` (so `torch.compile` sees around it) with a hand-written
backward op giving gradients to the map. Tensors cross into Warp without copies and the kernels
run on torch's current stream.
"""

from __future__ import annotations

import torch
import warp as wp

from fova_warp._warp import launch_stream, launch_tensors, wp_device
from fova_warp.checks import check_tensor
from fova_warp.kernels import sampling as _k

__all__ = ["sample_cube", "sample_erp", "check_tensor"]

_MODES = {"bilinear": 0, "nearest": 1}
_VEC2 = {torch.float32: wp.vec2f, torch.float64: wp.vec2d}
_VEC3 = {torch.float32: wp.vec3f, torch.float64: wp.vec3d}


def mode_flag(mode: str) -> int:
    """'bilinear' -> 0, 'nearest' -> 1 (the kernels' `nearest` flag)."""
    if mode not in _MODES:
        raise ValueError(f"mode must be one of {sorted(_MODES)}, got {mode!r}")
    return _MODES[mode]


def _run(op, grid: torch.Tensor, coords: torch.Tensor, mode: str) -> torch.Tensor:
    """A checked sampling call: `op` (`_sample_cube` or `_sample_erp`) at `coords` (no gradient),
    in grid's dtype; float16 is computed in float32."""
    nearest = mode_flag(mode)
    if grid.dtype == torch.float16:
        return op(grid.float(), coords.detach().float(), nearest).half()
    return op(grid, coords.detach().to(grid.dtype), nearest)


def _vec_arg(t: torch.Tensor, table: dict) -> tuple[torch.Tensor, type]:
    # vec dtypes need a contiguous trailing axis; everything else keeps torch's strides.
    if t.stride(-1) != 1:
        t = t.contiguous()
    return t, table[t.dtype]


def _cube_view(cube: torch.Tensor) -> torch.Tensor:
    b, f, c, w, _ = cube.shape
    return cube.reshape(b * f, c, w, w)  # a view whenever (B, 6) merge, which they do for any slice of C


def cube_args(cube: torch.Tensor, dirs: torch.Tensor) -> list:
    """The cube op's launch arguments (`launch_tensors`) for a (B, 6, C, W, W) cube and (B, N, 3)
    directions: views of both wherever their strides allow (they cross into Warp uncopied)."""
    return [_cube_view(cube), _vec_arg(dirs, _VEC3)]


def erp_args(erp: torch.Tensor, uv: torch.Tensor) -> list:
    """The ERP op's launch arguments for a (B, C, H, W) ERP and (B, N, 2) coordinates, as views."""
    return [erp, _vec_arg(uv, _VEC2)]


# --------------------------------------------------------------------------------- cube op


@torch.library.custom_op("fova_warp::sample_cube", mutates_args=())
def _sample_cube(cube: torch.Tensor, dirs: torch.Tensor, nearest: int) -> torch.Tensor:
    b, _, c, _, _ = cube.shape
    out = torch.empty((b, c, dirs.shape[1]), dtype=cube.dtype, device=cube.device)
    if out.numel() == 0:
        return out
    launch_tensors(
        _k.sample_cube_fwd,
        (b, dirs.shape[1]),
        [*cube_args(cube, dirs), nearest, out],
        wp_device(cube),
        launch_stream(cube),
    )
    return out


@_sample_cube.register_fake
def _(cube, dirs, nearest):
    return cube.new_empty((cube.shape[0], cube.shape[2], dirs.shape[1]))


@torch.library.custom_op("fova_warp::sample_cube_backward", mutates_args=())
def _sample_cube_backward(grad_out: torch.Tensor, dirs: torch.Tensor, width: int, nearest: int) -> torch.Tensor:
    b, c, n = grad_out.shape
    grad = torch.zeros((b, 6, c, width, width), dtype=grad_out.dtype, device=grad_out.device)
    if grad_out.numel() == 0:
        return grad
    launch_tensors(
        _k.sample_cube_bwd,
        (b, n),
        [grad_out, _vec_arg(dirs, _VEC3), nearest, _cube_view(grad)],
        wp_device(grad_out),
        launch_stream(grad_out),
    )
    return grad


@_sample_cube_backward.register_fake
def _(grad_out, dirs, width, nearest):
    return grad_out.new_empty((grad_out.shape[0], 6, grad_out.shape[1], width, width))


def _cube_setup(ctx, inputs, output):
    cube, dirs, nearest = inputs
    ctx.save_for_backward(dirs)
    ctx.width = cube.shape[-1]
    ctx.nearest = nearest


def _cube_backward(ctx, grad_out):
    (dirs,) = ctx.saved_tensors
    return _sample_cube_backward(grad_out, dirs, ctx.width, ctx.nearest), None, None


_sample_cube.register_autograd(_cube_backward, setup_context=_cube_setup)


def sample_cube(cube: torch.Tensor, dirs: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Sample a cube map at directions, seamlessly across faces and corners.

    cube: (B, 6, C, W, W) float16/32/64, faces +X, -X, +Y, -Y, +Z, -Z (docs/conventions.md); float16 is
        computed in float32 and returned as float16.
    dirs: (B, N, 3) floating, any non-zero length (cast to cube's dtype); zero or non-finite
        directions give NaN.
    mode: "bilinear" (taps past an edge read the neighbouring face; past a corner, the mean of
        the two texels adjacent to it) or "nearest".
    Returns (B, C, N) of cube's dtype, differentiable w.r.t. cube (not dirs).
    """
    check_tensor("cube", cube, (None, 6, None, None, None))
    if cube.shape[3] != cube.shape[4]:
        raise ValueError(f"cube faces must be square (B, 6, C, W, W), got {tuple(cube.shape)}")
    check_tensor("dirs", dirs, (cube.shape[0], None, 3), device=cube.device)
    return _run(_sample_cube, cube, dirs, mode)


# ---------------------------------------------------------------------------------- ERP op


@torch.library.custom_op("fova_warp::sample_erp", mutates_args=())
def _sample_erp(erp: torch.Tensor, uv: torch.Tensor, nearest: int) -> torch.Tensor:
    b, c, _, _ = erp.shape
    out = torch.empty((b, c, uv.shape[1]), dtype=erp.dtype, device=erp.device)
    if out.numel() == 0:
        return out
    launch_tensors(
        _k.sample_erp_fwd, (b, uv.shape[1]), [*erp_args(erp, uv), nearest, out], wp_device(erp), launch_stream(erp)
    )
    return out


@_sample_erp.register_fake
def _(erp, uv, nearest):
    return erp.new_empty((erp.shape[0], erp.shape[1], uv.shape[1]))


@torch.library.custom_op("fova_warp::sample_erp_backward", mutates_args=())
def _sample_erp_backward(
    grad_out: torch.Tensor, uv: torch.Tensor, height: int, width: int, nearest: int
) -> torch.Tensor:
    b, c, n = grad_out.shape
    grad = torch.zeros((b, c, height, width), dtype=grad_out.dtype, device=grad_out.device)
    if grad_out.numel() == 0:
        return grad
    launch_tensors(
        _k.sample_erp_bwd,
        (b, n),
        [grad_out, _vec_arg(uv, _VEC2), nearest, grad],
        wp_device(grad_out),
        launch_stream(grad_out),
    )
    return grad


@_sample_erp_backward.register_fake
def _(grad_out, uv, height, width, nearest):
    return grad_out.new_empty((grad_out.shape[0], grad_out.shape[1], height, width))


def _erp_setup(ctx, inputs, output):
    erp, uv, nearest = inputs
    ctx.save_for_backward(uv)
    ctx.size = (erp.shape[2], erp.shape[3])
    ctx.nearest = nearest


def _erp_backward(ctx, grad_out):
    (uv,) = ctx.saved_tensors
    return _sample_erp_backward(grad_out, uv, *ctx.size, ctx.nearest), None, None


_sample_erp.register_autograd(_erp_backward, setup_context=_erp_setup)


def sample_erp(erp: torch.Tensor, uv: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Sample an equirectangular map at normalised coordinates, wrapping in longitude and over the poles.

    erp: (B, C, H, W) float16/32/64 with W even (a tap over a pole moves half the width); row 0
        looks up, the centre column forward (docs/conventions.md); float16 is computed in float32.
    uv: (B, N, 2) floating (cast to erp's dtype), normalised like grid_sample(align_corners=False):
        u = lon/pi wraps with period 2, v = 2*colatitude/pi - 1 continues over a pole past +-1;
        non-finite coordinates give NaN.
    mode: "bilinear" or "nearest".
    Returns (B, C, N) of erp's dtype, differentiable w.r.t. erp (not uv).
    """
    check_tensor("erp", erp, (None, None, None, None))
    if erp.shape[3] % 2:
        raise ValueError(f"erp width must be even (pole crossing shifts by W/2), got {erp.shape[3]}")
    check_tensor("uv", uv, (erp.shape[0], None, 2), device=erp.device)
    return _run(_sample_erp, erp, uv, mode)
