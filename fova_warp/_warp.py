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


# Warp's wrappers of torch's CUDA streams, by (device, raw stream handle): building one costs
# tens of microseconds, a large share of a small launch's host time. The wrapper does not own
# the stream; a handle that torch reuses for a new stream names that stream, so it stays right.
_STREAMS: dict[tuple[int, int], wp.Stream] = {}


def launch_stream(t: torch.Tensor) -> wp.Stream | None:
    """Warp's view of torch's current stream on `t`'s device (None on CPU), for `wp.launch(stream=)`."""
    if not t.is_cuda:
        return None
    current = torch.cuda.current_stream(t.device)
    key = (t.device.index, current.cuda_stream)
    stream = _STREAMS.get(key)
    if stream is None:
        if len(_STREAMS) >= 64:  # streams made and dropped by the caller: keep the cache small
            _STREAMS.clear()
        stream = _STREAMS[key] = wp.stream_from_torch(current)
    return stream


@contextlib.contextmanager
def torch_stream(t: torch.Tensor) -> Iterator[None]:
    """Run Warp launches on torch's current stream for `t`'s device (no-op on CPU)."""
    if t.is_cuda:
        # No sync with Warp's own stream: every buffer is torch-owned and ordered on torch's
        # stream, and an event wait on Warp's (uncaptured) stream would break CUDA-graph capture.
        with wp.ScopedStream(launch_stream(t), sync_enter=False):
            yield
    else:
        yield
