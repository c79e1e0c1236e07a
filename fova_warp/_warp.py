"""Warp start-up and the torch <-> Warp boundary shared by every op.

Warp is initialised once, quietly, when the package is imported; tensors cross into Warp
without copies, launches go to torch's current stream, and CPU launches can be split over
torch's intra-op threads (`host_parallel`).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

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


# Warp's CPU backend runs a launch's threads one after another on the calling thread, and calls
# the compiled kernel through ctypes, which releases the GIL: launches of disjoint work from
# several host threads run in parallel. Torch's intra-op threads are the ones to use: a thread
# pool of our own would share the cores with them, and OpenMP workers keep spinning for a while
# after each torch op (with libgomp a forward at the benchmark's shape took 7.1-8.1 ms on a
# thread pool, 5.0-5.9 on torch's OpenMP team; 2-core VM, bench/RESULTS.md).
_POOL: list = [None, 0]  # fallback (executor, its thread count)
_POOL_LOCK = threading.Lock()
_INSIDE = threading.local()  # set while a thread runs a host_parallel body: nested calls run serially
_OMP_BODY = ctypes.CFUNCTYPE(None, ctypes.c_void_p)


@functools.cache
def _openmp() -> tuple | None:
    """(GOMP_parallel, omp_get_thread_num, omp_get_num_threads) of the libgomp torch runs its
    intra-op threads on (Linux wheels), or None (another runtime or platform: a thread pool)."""
    if "parallel backend: OpenMP" not in torch.__config__.parallel_info():
        return None
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({line.split()[-1] for line in f if "libgomp" in line and "/" in line})
        lib = ctypes.CDLL(paths[0])
        parallel, thread_num, num_threads = lib.GOMP_parallel, lib.omp_get_thread_num, lib.omp_get_num_threads
    except (OSError, IndexError, AttributeError):
        return None
    parallel.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint]
    parallel.restype = None
    thread_num.restype = num_threads.restype = ctypes.c_int
    return parallel, thread_num, num_threads


def host_parallel(n: int, fn: Callable[[int], None]) -> None:
    """fn(0), ..., fn(n - 1) on up to n of torch's intra-op threads (the caller's among them);
    the first exception raised is re-raised here once all have returned. Called from inside a
    body, it runs serially (a pool thread waiting on the pool it belongs to could deadlock)."""
    if n <= 1 or getattr(_INSIDE, "active", False):
        for i in range(n):
            fn(i)
        return
    omp = _openmp()
    errors: list[BaseException] = []

    def guarded(i: int) -> None:
        _INSIDE.active = True
        try:
            fn(i)
        finally:
            _INSIDE.active = False

    if omp is not None:
        parallel, thread_num, num_threads = omp

        def body(_data) -> None:
            # the team may be smaller than asked (nested regions get one thread): stride over it
            for i in range(thread_num(), n, max(1, num_threads())):
                try:
                    guarded(i)
                except BaseException as e:  # an exception must not unwind through OpenMP's C frames
                    errors.append(e)

        callback = _OMP_BODY(body)
        parallel(ctypes.cast(callback, ctypes.c_void_p), None, n, 0)
    else:
        with _POOL_LOCK:
            if _POOL[1] < n - 1:
                if _POOL[0] is not None:
                    _POOL[0].shutdown(wait=False)
                _POOL[0], _POOL[1] = ThreadPoolExecutor(n - 1, thread_name_prefix="fova-warp"), n - 1
            pool = _POOL[0]
        futures = [pool.submit(guarded, i) for i in range(1, n)]
        try:
            guarded(0)
        except BaseException as e:
            errors.append(e)
        for f in futures:
            if f.exception() is not None:
                errors.append(f.exception())
    if errors:
        raise errors[0]
