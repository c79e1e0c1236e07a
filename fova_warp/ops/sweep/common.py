"""What the sweep's CPU and CUDA custom ops share: their inputs' schema, the output buffers, the
stand-in for an absent mask, and the launch arguments every sweep kernel starts with
(kernels.sweep's layouts).
"""

from __future__ import annotations

import torch
import warp as wp

__all__ = [
    "FUSIONS",
    "GEOMETRY_DTYPE",
    "SWEEP_INPUTS",
    "compute_dtype",
    "dummy_valid",
    "fake_sweep",
    "fake_sweep_backward",
    "new_outputs",
    "op_schema",
    "sweep_args",
]

FUSIONS = {"gwc": 0, "variance": 1}

# The dtype of the sweep's geometry (poses, hypotheses, rays, projections) whatever the features'
# (kernels.sweep.geometry says why).
GEOMETRY_DTYPE = torch.float64


# The inputs every sweep op takes first, in this order: features (B*F rows), the sources' mask
# ((B*V*F, Pf) uint8 or None), rotations (B*V, 3, 3) and translations (B*V, 3) and distances
# (B, F, D, Pf) in GEOMETRY_DTYPE, then the layout. Written once for the four custom ops' schemas;
# their implementations take the same arguments positionally.
SWEEP_INPUTS = (
    "Tensor ref, Tensor src, Tensor? src_valid, Tensor rot, Tensor trans, Tensor distances, "
    "bool cube, SymInt width, SymInt height, SymInt groups, SymInt fusion, bool per_view"
)


def op_schema(path_inputs: str, backward: bool = False) -> str:
    """A sweep op's schema: (the incoming gradient, for a backward), `SWEEP_INPUTS`, then the
    path's own `path_inputs`; every sweep op returns two tensors."""
    grad = "Tensor grad_out, " if backward else ""
    return f"({grad}{SWEEP_INPUTS}, {path_inputs}) -> (Tensor, Tensor)"


def compute_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype the features are summed in: float64 for float64 features, else float32."""
    return torch.float64 if dtype == torch.float64 else torch.float32


_DUMMIES: dict[torch.device, torch.Tensor] = {}


def dummy_valid(device: torch.device) -> torch.Tensor:
    """A (1, 1) uint8 one standing in for an absent mask; kept per device (a fill launch per call
    costs more than the sweep's host path can spare), except one made inside CUDA-graph capture,
    whose memory belongs to the graph."""
    dummy = _DUMMIES.get(device)
    if dummy is None:
        dummy = torch.ones((1, 1), dtype=torch.uint8, device=device)
        if not (dummy.is_cuda and torch.cuda.is_current_stream_capturing()):
            _DUMMIES[device] = dummy
    return dummy


def new_outputs(ref, rot, distances, groups, per_view):
    """The sweep's `(volume, valid)` buffers: `(B*V'*F, G, D, P)` in ref's dtype and `(B*V'*F, D, P)` uint8."""
    b, f, d, npix = distances.shape
    rows = (rot.shape[0] if per_view else b) * f  # rot holds B*V rotations (B may be 0)
    return ref.new_empty((rows, groups, d, npix)), ref.new_empty((rows, d, npix), dtype=torch.uint8)


def fake_sweep(ref, src, src_valid, rot, trans, distances, cube, width, height, groups, fusion, per_view, *rest):
    """The forward ops' fake (meta) implementation."""
    return new_outputs(ref, rot, distances, groups, per_view)


def fake_sweep_backward(grad_out, ref, src, *rest):
    """The backward ops' fake (meta) implementation: the gradients of ref and src."""
    return ref.new_empty(ref.shape), src.new_empty(src.shape)


def sweep_args(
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
    per_view: bool,
) -> list:
    """The launch arguments (`launch_tensors`) every sweep kernel starts with, in its parameter
    order: features, mask, rotations and translations (naming their Warp types, for the generic
    kernels), distances, then the layout's scalars."""
    valid = src_valid if src_valid is not None else dummy_valid(rot.device)
    views = rot.shape[0] // distances.shape[0]
    return [
        ref,
        src,
        valid,
        (rot, wp.mat33d),
        (trans, wp.vec3d),
        distances,
        int(cube),
        width,
        height,
        views,
        groups,
        int(per_view),
        int(src_valid is not None),
    ]
