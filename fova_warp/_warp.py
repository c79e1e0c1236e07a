"""Warp start-up and the torch <-> Warp boundary shared by every op.

Warp is initialised once, quietly, when the package is imported; tensors cross into Warp
without copies, launches go to torch's current stream, a kernel's repeated launches replay a
recorded one (`launch_tensors`), and CPU launches can be split over torch's intra-op threads
(`host_parallel`).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor

import torch
import warp as wp

wp.config.log_level = wp.LOG_WARNING
_NO_DRIVER = b"Could not find or load the NVIDIA CUDA driver"


def _init_warp() -> None:
    """wp.init(), without the line Warp's native start-up prints (C stderr, no config silences
    it) when there is no CUDA driver: torch already finds no CUDA there, and a command that asks
    for CUDA says so itself. Every other line of the start-up reaches stderr unchanged."""
    if torch.cuda.is_available():
        wp.init()
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as caught:
        os.dup2(caught.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        caught.seek(0)
        kept = [line for line in caught.read().splitlines(keepends=True) if _NO_DRIVER not in line]
    if kept:  # through sys.stderr, which need not be a byte stream (a notebook's)
        sys.stderr.write(b"".join(kept).decode(errors="replace"))
        sys.stderr.flush()


_init_warp()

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


@functools.cache
def cuda_driver() -> ctypes.CDLL | None:
    """The CUDA driver library (libcuda.so.1), or None where it cannot be loaded."""
    try:
        return ctypes.CDLL("libcuda.so.1")
    except OSError:
        return None


@functools.cache
def _multiprocessors(index: int) -> int:
    return torch.cuda.get_device_properties(index).multi_processor_count


@functools.cache
def _resident_blocks(kernel: wp.Kernel, index: int, block_dim: int) -> int | None:
    lib = cuda_driver()
    if lib is None:
        return None
    device = wp.get_device(f"cuda:{index}")
    hooks = kernel.module.load(device, block_dim).get_kernel_hooks(kernel)
    per_sm = ctypes.c_int(0)
    func, smem = ctypes.c_void_p(hooks.forward), ctypes.c_size_t(hooks.forward_smem_bytes)
    status = lib.cuOccupancyMaxActiveBlocksPerMultiprocessor(ctypes.byref(per_sm), func, ctypes.c_int(block_dim), smem)
    return per_sm.value * _multiprocessors(index) if status == 0 and per_sm.value > 0 else None


def resident_blocks(kernel: wp.Kernel, device: torch.device, block_dim: int) -> int | None:
    """Blocks of `block_dim` threads of `kernel` that the CUDA `device` runs at once (the driver's
    occupancy calculator, times the multiprocessors), or None where the driver cannot say (no
    CUDA, another platform's driver library): a wave of the kernel's blocks."""
    if device.type != "cuda":
        return None
    index = device.index if device.index is not None else torch.cuda.current_device()
    return _resident_blocks(kernel, index, block_dim)


# Warp's CPU backend runs a launch's threads one after another on the calling thread, and calls
# the compiled kernel through ctypes, which releases the GIL: launches of disjoint work from
# several host threads run in parallel. Torch's intra-op threads are the ones to use: a thread
# pool of our own would share the cores with them, and OpenMP workers keep spinning for a while
# after each torch op, slowing a pool's launches down (with libgomp; bench/RESULTS.md).
_POOL: list = [None, 0]  # fallback (executor, its thread count)
_POOL_LOCK = threading.Lock()
_INSIDE = threading.local()  # set while a thread runs a host_parallel body: nested calls run serially
_OMP_BODY = ctypes.CFUNCTYPE(None, ctypes.c_void_p)


def _forget_pool() -> None:
    """In a forked child: none of the parent's pool threads exist, and the lock may have been
    held by one of them."""
    global _POOL_LOCK
    _POOL[0], _POOL[1] = None, 0
    _POOL_LOCK = threading.Lock()


if hasattr(os, "register_at_fork"):  # POSIX only
    os.register_at_fork(after_in_child=_forget_pool)


@functools.cache
def _openmp() -> tuple | None:
    """(GOMP_parallel, omp_get_thread_num, omp_get_num_threads) of the libgomp that torch's CPU
    library links (Linux wheels), or None (another runtime or platform: a thread pool). The
    symbols are looked up through libtorch_cpu, whose dependencies dlsym searches, so another
    libgomp loaded in the process (a system copy, another wheel's) is not picked by mistake."""
    if "parallel backend: OpenMP" not in torch.__config__.parallel_info():
        return None
    try:
        lib = ctypes.CDLL(os.path.join(os.path.dirname(torch.__file__), "lib", "libtorch_cpu.so"))
        parallel, thread_num, num_threads = lib.GOMP_parallel, lib.omp_get_thread_num, lib.omp_get_num_threads
    except (OSError, AttributeError):
        return None
    parallel.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint, ctypes.c_uint]
    parallel.restype = None
    thread_num.restype = num_threads.restype = ctypes.c_int
    return parallel, thread_num, num_threads


def host_parallel(n: int, fn: Callable[[int], None]) -> None:
    """fn(0), ..., fn(n - 1) in parallel: on torch's OpenMP team (the calling thread among them)
    where torch runs libgomp, else on a thread pool. Every index runs exactly once; once all have
    returned, the exception of the lowest failed index is raised here. Called from inside a body,
    it runs serially (a pool thread waiting on the pool it belongs to could deadlock)."""
    if n <= 1 or getattr(_INSIDE, "active", False):
        for i in range(n):
            fn(i)
        return
    errors: dict[int, BaseException] = {}
    done = [False] * n

    def guarded(i: int) -> None:
        _INSIDE.active = True
        try:
            fn(i)
        except BaseException as e:
            errors[i] = e
        finally:
            done[i] = True
            _INSIDE.active = False

    omp = _openmp()
    if omp is not None:
        parallel, thread_num, num_threads = omp

        def body(_data) -> None:
            # Nothing may escape: ctypes would print and drop it (a Ctrl-C included) and the
            # indices left would never run. The team may be smaller than asked (a nested region
            # gets one thread), so each thread strides over it; anything missed runs below.
            try:
                for i in range(thread_num(), n, max(1, num_threads())):
                    guarded(i)
            except BaseException as e:
                errors.setdefault(-1, e)

        callback = _OMP_BODY(body)
        parallel(ctypes.cast(callback, ctypes.c_void_p), None, n, 0)
    else:
        with _POOL_LOCK:  # submitted under the lock, so no other call replaces this pool meanwhile
            if _POOL[1] < n - 1:
                if _POOL[0] is not None:
                    _POOL[0].shutdown(wait=False)  # its queued work still runs
                _POOL[0], _POOL[1] = ThreadPoolExecutor(n - 1, thread_name_prefix="fova-warp"), n - 1
            futures = [_POOL[0].submit(guarded, i) for i in range(1, n)]
        guarded(0)
        for f in futures:
            f.result()
    if -1 not in errors:
        for i in range(n):
            if not done[i]:
                guarded(i)
    if errors:
        raise errors[min(errors)]


def cpu_parts(device: torch.device, work: int, min_work: int, most: int | None = None) -> int:
    """Parts a CPU launch over `work` items splits into: one per torch thread, at least
    `min_work` items each, at most `most`; 1 on CUDA (one launch)."""
    if device.type != "cpu":
        return 1
    n = min(torch.get_num_threads(), work // min_work)
    return max(1, n if most is None else min(n, most))


def part_bounds(total: int, parts: int) -> list[int]:
    """Starts of `parts` contiguous ranges that tile 0 .. total - 1, then `total`."""
    return [total * k // parts for k in range(parts + 1)]


# Recorded launches (`wp.launch(record_cmd=True)`) by kernel, device, launch size and argument
# layout. wp.launch converts and packs every argument on each call, which can take as long as the
# sweep's forward kernel at B=1 (bench/RESULTS.md); replaying a record rewrites only its array
# descriptors' data pointers. One table per
# thread: the CPU sweep launches its ranges from torch's threads at once, and a record is
# rewritten, then launched.
_RECORDS = threading.local()
RECORDS_MAX = 256  # a thread's table starts over past this many layouts


def launch_tensors(kernel: wp.Kernel, dim: int | tuple, args: list, device, stream=None, block_dim=None) -> None:
    """wp.launch(kernel, dim, inputs=args) with zero-copy arrays: each torch.Tensor in `args`
    becomes an array of the kernel's declared dtype (a vector or matrix dtype takes its trailing
    dimensions); a (tensor, Warp dtype) pair names the dtype (a generic kernel's arrays); int
    and float entries pass as they are, anything else raises TypeError. The first launch of a layout
    is recorded, later ones replay the record (`_RECORDS`). The caller keeps the tensors alive until
    the launch is queued."""
    table = getattr(_RECORDS, "table", None)
    if table is None:
        table = _RECORDS.table = {}
    key = [kernel, dim, block_dim, getattr(device, "alias", device)]  # (a Warp device is unhashable)
    tensors = []  # (the launch parameter's index, tensor)
    for i, a in enumerate(args):
        # a tensor's device is in the key, so that one on another device than the record's is
        # converted (and refused by wp.launch) instead of its pointer replayed into the kernel
        if isinstance(a, torch.Tensor):
            key.append((a.dtype, a.shape, a.stride(), a.device))
            tensors.append((i + 1, a))  # parameter 0 is the launch bounds
        elif type(a) is tuple:
            key.append((a[1], a[0].dtype, a[0].shape, a[0].stride(), a[0].device))
            tensors.append((i + 1, a[0]))
        elif isinstance(a, (int, float)):
            key.append((type(a), a))
        else:
            raise TypeError(
                f"launch_tensors({kernel.key}): argument {i} must be a torch.Tensor, a (tensor, Warp dtype) "
                f"pair, an int or a float, got {type(a).__name__}"
            )
    key = tuple(key)
    record = table.get(key)
    if record is not None:
        params = record.params
        for i, t in tensors:
            params[i].data = t.data_ptr()
        record.launch(stream)
        return
    wp_args = []
    for i, a in enumerate(args):
        if isinstance(a, torch.Tensor):
            # a generic kernel's dtype comes from the tensor (vector and matrix arrays: pairs)
            a = to_wp(a, None if kernel.is_generic else kernel.adj.args[i].type.dtype)
        elif type(a) is tuple:
            a = to_wp(*a)
        wp_args.append(a)
    record = wp.launch(kernel, dim=dim, inputs=wp_args, device=device, block_dim=block_dim, record_cmd=True)
    if record is None:  # nothing to launch (no threads)
        return
    if type(record) is wp.Launch:  # not another launcher (Warp's deterministic mode)
        # the record keeps its packed descriptors, not the first call's arrays (and their tensors)
        record.fwd_args = None
        if len(table) >= RECORDS_MAX:
            table.clear()
        table[key] = record
    record.launch(stream)


_LOADED: set = set()  # (kernel, argument types, device) launched once: its module is loaded


def launch_parallel(kernel: wp.Kernel, launches: list[tuple], device) -> None:
    """launch_tensors(kernel, dim, inputs + outputs) for each (dim, inputs, outputs) of `launches`,
    in parallel through host_parallel (CPU work split into disjoint parts). A kernel's first
    launch builds or loads its module, so the first call with these argument types runs the
    parts one after another."""

    def run(w: int) -> None:
        dim, inputs, outputs = launches[w]
        launch_tensors(kernel, dim, [*inputs, *outputs], device)

    if len(launches) == 1:
        run(0)
        return
    _, inputs, outputs = launches[0]
    kinds = tuple(a[1] if type(a) is tuple else getattr(a, "dtype", type(a)) for a in (*inputs, *outputs))
    key = (kernel, kinds, str(device))
    if key in _LOADED:
        host_parallel(len(launches), run)
        return
    for w in range(len(launches)):
        run(w)
    _LOADED.add(key)
