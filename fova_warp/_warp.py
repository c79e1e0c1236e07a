"""Warp start-up and the torch <-> Warp boundary shared by every op.

Warp is initialised once, quietly, when the package is imported; tensors cross into Warp
without copies and launches go to torch's current stream.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
import warp as wp

wp.config.log_level = wp.LOG_WARNING
wp.init()

# Warp's scalar type for each torch dtype the kernels take
WP_DTYPE = {
    torch.float16: wp.float16,
    torch.float32: wp.float32,
    torch.float64: wp.float64,
    torch.int32: wp.int32,
    torch.int64: wp.int64,
    torch.uint8: wp.uint8,
    torch.bool: wp.bool,
}


def wp_device(t: torch.Tensor) -> wp.context.Device:
    """The Warp device holding tensor `t`."""
    return wp.device_from_torch(t.device)


def to_wp(t: torch.Tensor, dtype=None) -> wp.array:
    """Zero-copy Warp view of `t` (never allocates `t.grad`)."""
    if dtype is None:
        return wp.from_torch(t.detach(), requires_grad=False)
    return wp.from_torch(t.detach(), dtype=dtype, requires_grad=False)


@contextlib.contextmanager
def torch_stream(t: torch.Tensor) -> Iterator[None]:
    """Run Warp launches on torch's current stream for `t`'s device (no-op on CPU)."""
    if t.is_cuda:
        # No sync with Warp's own stream: every buffer is torch-owned and ordered on torch's
        # stream, and an event wait on Warp's (uncaptured) stream would break CUDA-graph capture.
        with wp.ScopedStream(wp.stream_from_torch(t.device), sync_enter=False):
            yield
    else:
        yield
