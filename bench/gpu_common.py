"""What the GPU benchmarks share (bench/gpu_sweep.py, bench/gpu_scaling.py, bench/op_overhead.py):
the device they run on (CUDA, or the CPU for their smoke modes), the header every figure needs
(card, versions, commit), timing (CUDA events on the GPU, perf_counter on the CPU), peak memory,
kernel time (CUPTI) and the op's host time per call.
"""

from __future__ import annotations

import datetime
import gc
import os
import pathlib
import statistics
import subprocess
import time
import traceback
from collections.abc import Callable

import torch

DEV = torch.device("cuda")  # where the benchmarks put their tensors; use_device moves it (read it as gpu_common.DEV)


def use_device(name: str) -> torch.device:
    """Point this module's helpers at `name` ("cuda", or "cpu" for the scripts' smoke modes)."""
    global DEV
    DEV = torch.device(name)
    return DEV


def sync() -> None:
    if DEV.type == "cuda":
        torch.cuda.synchronize()


def free() -> None:
    """Give what a failed or finished measurement held back to the device (an OOM's frames too)."""
    gc.collect()
    if DEV.type == "cuda":
        torch.cuda.empty_cache()


def git_commit() -> str:
    """HEAD of the checkout this script runs from (+dirty with uncommitted changes), else $GIT_COMMIT
    or "unknown" (a copy of the tree without .git)."""
    root = pathlib.Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        if head.returncode == 0 and head.stdout.strip():
            dirty = subprocess.run(
                ["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True, timeout=10
            )
            return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return os.environ.get("GIT_COMMIT", "unknown")


def header() -> dict:
    """Print and return what a figure needs beside it: date, card, torch, Warp, CUDA, commit."""
    import warp as wp

    info = {"date": datetime.datetime.now().isoformat(timespec="seconds")}
    if DEV.type == "cuda":
        props = torch.cuda.get_device_properties(0)
        info.update(card=props.name, sms=props.multi_processor_count, memory_gib=props.total_memory / 2**30)
    else:
        info.update(card="cpu (smoke mode)", sms=0, memory_gib=float("nan"))
    info.update(torch=torch.__version__, warp=wp.__version__, cuda=str(torch.version.cuda), commit=git_commit())
    print(f"date {info['date']}  card {info['card']}  SMs {info['sms']}  memory {info['memory_gib']:.1f} GiB")
    print(f"torch {info['torch']}  warp {info['warp']}  cuda {info['cuda']}  commit {info['commit']}", flush=True)
    return info


def kernel_ms(fn, keys: tuple[str, ...], iters: int = 6) -> dict[str, float]:
    """Mean device time per call of the kernels whose names contain each key (CUPTI, so the
    host's launch overhead is not in it)."""
    fn(0)
    torch.cuda.synchronize()
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CUDA]) as prof:
        for i in range(iters):
            fn(i % 3)
        torch.cuda.synchronize()
    out = dict.fromkeys(keys, 0.0)
    for evt in prof.key_averages():
        total = getattr(evt, "device_time_total", None)
        if total is None:
            total = evt.cuda_time_total
        for k in keys:
            if k in evt.key:
                out[k] += total / iters / 1e3
    return out


def _elapsed_ms(thunk: Callable[[], object]) -> float:
    """Time of thunk(): CUDA events on the GPU (device time between them), perf_counter on the CPU."""
    if DEV.type != "cuda":
        t0 = time.perf_counter()
        thunk()
        return (time.perf_counter() - t0) * 1e3
    start, stop = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    start.record()
    thunk()
    stop.record()
    stop.synchronize()
    return start.elapsed_time(stop)


def median_ms(fn, sets: int, budget_ms: float = 25.0, reps: int = 5, min_iters: int = 3, warmup: int = 2) -> float:
    """Median over `reps` loops of the mean time per call of fn(i % sets); each loop runs about
    `budget_ms` (at least `min_iters` calls) after `warmup` calls and one probe."""
    for i in range(warmup):
        fn(i % sets)
    sync()
    probe = _elapsed_ms(lambda: fn(0))
    iters = max(min_iters, min(200, int(budget_ms / max(probe, 1e-3))))

    def loop():
        for i in range(iters):
            fn(i % sets)

    return statistics.median(_elapsed_ms(loop) / iters for _ in range(reps))


def peak_extra_mb(fn) -> float:
    """Peak memory of fn(0) beyond what was allocated before, its output held to the end (NaN off CUDA)."""
    if DEV.type != "cuda":
        return float("nan")
    torch.cuda.synchronize()
    torch.cuda.reset_peak_memory_stats()
    base = torch.cuda.memory_allocated()
    out = fn(0)
    torch.cuda.synchronize()
    peak = torch.cuda.max_memory_allocated() - base
    del out
    return peak / 2**20


def host_ms(fn, calls: int, reps: int) -> float:
    """Host time per call: perf_counter around `calls` calls of fn(i) issued back to back, no
    synchronisation inside the loop (the device catches up between loops); median over `reps`."""
    for i in range(2):
        fn(i)
    sync()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for i in range(calls):
            fn(i)
        times.append((time.perf_counter() - t0) * 1e3 / calls)
        sync()
    return statistics.median(times)


def measure(row: dict, key: str, fn: Callable[..., float], *args, **kwargs) -> str:
    """row[key] = fn(*args, **kwargs) -> "ok"; on an error NaN, a note in row["notes"] and "OOM"
    (the memory given back) or the error's name, so that one figure cannot lose the table."""
    status = "ok"
    try:
        row[key] = fn(*args, **kwargs)
    except torch.OutOfMemoryError:
        status = "OOM"
    except Exception as exc:  # reported, not hidden: the traceback goes to stderr
        traceback.print_exc()
        status = f"{type(exc).__name__}: {str(exc)[:100]}"
    if status != "ok":
        row[key] = float("nan")
        row["notes"].append(f"{key}: {status}")
    free()
    return status
