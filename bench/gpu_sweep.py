"""GPU benchmark of build_cost_volume against the naive torch sweep (run from a checkout on a CUDA
machine, no network): `python bench/gpu_sweep.py`.

First checks the CUDA results (cooperative and generic kernels, float32 and float16, forward
and gradients, seams, masks, per-view) against float64 references on the GPU: the naive torch
sweep (an independent projection and grid_sample) and the generic kernel in float64 (itself
checked against the tests' twin on CPU). Then times, at the paper's sizes (ERP 96x256 and cube
6x64x64, C=128, G=8, D=48, V=1 and 2, B=1 and 4, float32 and float16), with a random ERA-like
rotation and a translation between the views:
  naive      grid_sample into the warped volume + group mean, sampling grid precomputed;
  naive+proj the same with its projection computed in torch inside the timed region;
  fused      build_cost_volume (cooperative kernels) on channels-last features (used in place);
  fused cf   the same on channels-first features (includes their transpose into a copy);
  generic    the thread-per-(hypothesis, pixel) channels-first kernel.
Forward and forward+backward medians (CUDA events, inputs rotated over 3 sets), the op's
forward+backward replayed from CUDA graphs (its host path out of the timing), and the
forward's peak extra memory next to the output's size. Prints one table last; writes JSON
to $OUT/gpu_sweep.json when OUT is set.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import statistics
import sys
from collections.abc import Callable

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))  # the tests' factories and twins

from factories import features as _features  # noqa: E402
from factories import masked_case  # noqa: E402
from factories import random_pose as _random_pose  # noqa: E402
from twins import (  # noqa: E402
    check_masked,
    cube_pad_index,
    naive_cost_volume,
    rel,
    sampling_grid,
)

from fova_warp.ops.sweep import SweepTuning, default_tuning, reciprocal_tangent_distances, sweep_with  # noqa: E402

DEV = torch.device("cuda")


def random_pose(b: int, v: int, gen: torch.Generator, rotate: bool = True, shift: float = 0.3) -> torch.Tensor:
    return _random_pose(b, v, gen, rotate, shift, device=DEV)


def features(cube: bool, b: int, v: int, c: int, h: int, w: int, dtype, gen, channels_last=False):
    return _features(cube, b, v, c, h, w, dtype, gen, channels_last, device=DEV)


def tuned_sweep(changes: dict) -> Callable:
    """sweep_with under the default tuning of each call's dtype and layout with `changes`
    (SweepTuning's fields) applied: what the checks and the table time."""

    def sweep(ref, src, *args, **kwargs):
        tuning = default_tuning(ref.dtype, ref.ndim == 5).replace(**changes)
        return sweep_with(ref, src, *args, tuning=tuning, **kwargs)

    return sweep


def poison() -> None:
    """Leave NaN-filled blocks in torch's cache so an unwritten output element shows up."""
    x = torch.full((1 << 28,), float("nan"), device=DEV)
    del x


# ------------------------------------------------------------------------------- checks

CHECK_HW = {False: (32, 64), True: (16, 16)}  # the checks' ERP (H, W) and cube (W, W), keyed by `cube`


def check_all(failures: list[str], sweep: Callable = sweep_with, grads_only: bool = False) -> None:
    """The op against float64 references on the GPU: forwards (every impl, dtype and layout)
    against the naive sweep, then masked forwards with both gradients against the generic
    kernel; `grads_only` runs the second part alone (a short lease's check of the backward).
    Each check prints as it ends; the failed ones' names go into `failures`."""
    gen = torch.Generator().manual_seed(1)
    dist = reciprocal_tangent_distances(0.5, 50.0, 40, dtype=torch.float64).to(DEV)
    for cube in (False, True):
        h, w = CHECK_HW[cube]
        fwd_cases = (
            () if grads_only else ((1, "gwc", False), (2, "gwc", False), (1, "variance", False), (2, "gwc", True))
        )
        for v, fusion, per_view in fwd_cases:
            pose = random_pose(2, v, gen)
            ref64, src64 = features(cube, 2, v, 128, h, w, torch.float64, gen)
            if not per_view:
                grid = sampling_grid(cube, h, w, pose, dist)
                idx = cube_pad_index(w, DEV) if cube else None
                want = naive_cost_volume(ref64, src64, grid, len(dist), 8, fusion, idx)
            else:
                want, _ = sweep(ref64, src64, pose, dist, fusion=fusion, per_view=True, impl="generic")
            for dtype, tol in ((torch.float32, 1e-5), (torch.float16, 3e-3)):
                for impl in ("coop", "generic"):
                    for cl in (False, True) if impl == "coop" else (False,):
                        r, s = features(cube, 2, v, 128, h, w, dtype, torch.Generator().manual_seed(0), cl)
                        r.copy_(ref64.to(dtype))
                        s.copy_(src64.to(dtype))
                        poison()
                        vol, valid = sweep(r, s, pose, dist, fusion=fusion, per_view=per_view, impl=impl)
                        torch.cuda.synchronize()
                        e = rel(vol, want)
                        ok = e < tol and bool(valid.all())
                        name = (
                            f"{'cube' if cube else 'erp'} V={v} {fusion}{' per_view' if per_view else ''} "
                            f"{str(dtype)[6:]} {impl}{' channels-last' if cl else ''}"
                        )
                        print(f"check fwd {name}: rel err {e:.2e} {'ok' if ok else 'FAIL'}", flush=True)
                        if not ok:
                            failures.append(name)
        # masks, corners, gradients: against the generic kernel in float64
        for v, fusion, per_view in ((2, "gwc", False), (1, "variance", False), (2, "variance", True)):
            case = masked_case(cube, v, gen, CHECK_HW[cube], device=DEV)
            failures += check_masked(cube, fusion, per_view, gen, dist, case, sweep, poison=poison)


# ------------------------------------------------------------------------------- timing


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


def median_ms(fn, sets: int, budget_ms: float = 25.0, reps: int = 5) -> float:
    for i in range(2):
        fn(i % sets)
    torch.cuda.synchronize()
    start, stop = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    start.record()
    fn(0)
    stop.record()
    stop.synchronize()
    iters = max(3, min(200, int(budget_ms / max(start.elapsed_time(stop), 1e-3))))
    times = []
    for _ in range(reps):
        start.record()
        for i in range(iters):
            fn(i % sets)
        stop.record()
        stop.synchronize()
        times.append(start.elapsed_time(stop) / iters)
    return statistics.median(times)


def peak_extra_mb(fn) -> float:
    torch.cuda.synchronize()
    torch.cuda.reset_peak_memory_stats()
    base = torch.cuda.memory_allocated()
    out = fn(0)
    torch.cuda.synchronize()
    peak = torch.cuda.max_memory_allocated() - base
    del out
    return peak / 2**20


def graphed(fn, sets: int):
    """fn(i) for each input set i captured into a CUDA graph of its own -> a function replaying
    graph i: the op with its host path (Python, autograd, launches) out of the timing, as a
    training step under CUDA graphs runs it (fova_warp.graphs)."""
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):  # warm-up off the capture: kernels loaded, .grad buffers made
        for i in range(sets):
            fn(i)
    torch.cuda.current_stream().wait_stream(side)
    graphs = []
    for i in range(sets):
        g = torch.cuda.CUDAGraph()
        with torch.cuda.graph(g):
            fn(i)
        graphs.append(g)
    return lambda i: graphs[i].replay()


def bench_row(
    cube: bool, v: int, b: int, dtype, sweep: Callable = sweep_with, rotate: bool = True, generic: bool = True
) -> dict:
    c, g, d = 128, 8, 48
    h, w = (64, 64) if cube else (96, 256)
    gen = torch.Generator().manual_seed(5)
    dist = reciprocal_tangent_distances(0.5, 100.0, d).to(DEV)
    sets = [
        (*features(cube, b, v, c, h, w, dtype, gen), *features(cube, b, v, c, h, w, dtype, gen, True)) for _ in range(3)
    ]
    pose = random_pose(b, v, gen, rotate=rotate)
    comp = torch.float32
    grid = sampling_grid(cube, h, w, pose.to(comp), dist.to(comp)).to(dtype)
    idx = cube_pad_index(w, DEV) if cube else None
    out_mb = b * g * d * (6 * w * w if cube else h * w) * torch.finfo(dtype).bits / 8 / 2**20
    row = {"rep": "cube 6x64x64" if cube else "ERP 96x256", "V": v, "B": b, "dtype": str(dtype)[6:]}
    row["rotated"] = rotate
    row["out_MB"] = out_mb

    def naive(i, proj=False):
        r, s = sets[i][:2]
        gr = sampling_grid(cube, h, w, pose.to(comp), dist.to(comp)).to(dtype) if proj else grid
        return naive_cost_volume(r, s, gr, d, g, "gwc", idx)

    def fused(i, cl=True, impl="coop"):
        r, s = sets[i][2:] if cl else sets[i][:2]
        return sweep(r, s, pose, dist, groups=g, impl=impl)[0]

    grads = [tuple(t.detach().clone().requires_grad_(True) for t in (s[0], s[1], s[2], s[3])) for s in sets]
    seed = torch.randn(((b, 6, g, d, w, w) if cube else (b, g, d, h, w)), generator=gen).to(DEV, dtype)

    def naive_fb(i):
        r, s = grads[i][:2]
        naive_cost_volume(r, s, grid, d, g, "gwc", idx).backward(seed)

    def fused_fb(i):
        r, s = grads[i][2:]
        sweep(r, s, pose, dist, groups=g, impl="coop")[0].backward(seed)

    with torch.no_grad():
        row["naive_fwd_ms"] = median_ms(naive, 3)
        row["naive_proj_fwd_ms"] = median_ms(lambda i: naive(i, True), 3)
        row["fused_fwd_ms"] = median_ms(fused, 3)
        row["fused_cf_fwd_ms"] = median_ms(lambda i: fused(i, False), 3)
        row["generic_fwd_ms"] = median_ms(lambda i: fused(i, False, "generic"), 3) if generic else float("nan")
        row["naive_mem_MB"] = peak_extra_mb(naive)
        row["fused_mem_MB"] = peak_extra_mb(fused)
        row["fused_cf_mem_MB"] = peak_extra_mb(lambda i: fused(i, False))
    row["naive_fb_ms"] = median_ms(naive_fb, 3)
    row["fused_fb_ms"] = median_ms(fused_fb, 3)
    row["fused_fb_graph_ms"] = median_ms(graphed(fused_fb, 3), 3)
    try:
        kern = kernel_ms(fused_fb, ("coop_fwd", "coop_bwd", "texel_fwd"))
    except Exception as exc:  # the profiler is optional
        print("profiler failed:", repr(exc))
        kern = dict.fromkeys(("coop_fwd", "coop_bwd", "texel_fwd"), float("nan"))
    row["fused_fwd_kernel_ms"] = kern["coop_fwd"] + kern["texel_fwd"]
    row["fused_bwd_kernel_ms"] = kern["coop_bwd"]
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-checks", action="store_true")
    ap.add_argument("--quick", action="store_true", help="only ERP 96x256 B=1 V=1 float32")
    ap.add_argument(
        "--grads-only",
        action="store_true",
        help="only the masked forward+gradient checks against float64 (a short run; no table)",
    )
    ap.add_argument("--no-table", action="store_true", help="skip the fused-against-naive table")
    ap.add_argument(
        "--coop",
        choices=["default", "shuffle", "quad"],
        default="default",
        help="forward the op uses for the checks and the table: the default tuning (texel-correlation forward "
        "for gwc, G=8), the quad forward, or the shuffle forward (SweepTuning's texel and quad)",
    )
    ap.add_argument("--texel-min-blocks", type=int, default=None, help="register cap of the op's texel forward")
    ap.add_argument("--texel-batch", type=int, default=None, help="texels per step of the op's texel forward")
    ap.add_argument("--texel-fast-math", type=int, choices=[0, 1], default=None, help="its approximate trigonometry")
    args = ap.parse_args()
    if args.grads_only and args.skip_checks:
        ap.error("--grads-only runs checks only; it cannot be combined with --skip-checks")
    changes = {"texel": args.coop == "default", "quad": args.coop != "shuffle"}
    for name, value in (
        ("texel_min_blocks", args.texel_min_blocks),
        ("texel_batch", args.texel_batch),
        ("texel_fast_math", None if args.texel_fast_math is None else bool(args.texel_fast_math)),
    ):
        if value is not None:
            changes[name] = value
    SweepTuning().replace(**changes)  # refuses a bad value before the run starts
    sweep = tuned_sweep(changes)
    for dt in (torch.float32, torch.float16):
        for cube in (False, True):
            layout = "cube" if cube else "ERP"
            print(f"tuning {str(dt)[6:]} {layout}: {default_tuning(dt, cube).replace(**changes)}")
    import warp as wp

    props = torch.cuda.get_device_properties(0)
    now = datetime.datetime.now().isoformat(timespec="seconds")
    print(f"date {now}  card {props.name}  SMs {props.multi_processor_count}")
    print(f"torch {torch.__version__}  warp {wp.__version__}  cuda {torch.version.cuda}")
    failures: list[str] = []
    if not args.skip_checks:
        check_all(failures, sweep, args.grads_only)
    if args.grads_only:
        print("checks:", "all passed" if not failures else f"FAILED {failures}")
        return 1 if failures else 0
    rows = []
    configs = [(False, 1, 1, torch.float32)]
    if not args.quick:
        configs = [
            (cube, v, b, dt)
            for cube in (False, True)
            for v in (1, 2)
            for b in (1, 4)
            for dt in (torch.float32, torch.float16)
        ]
    if args.no_table:
        configs = []
    for cube, v, b, dt in configs:
        rows.append(bench_row(cube, v, b, dt, sweep))
        print("row", json.dumps(rows[-1]), flush=True)
    if configs:
        rows.append(bench_row(False, 1, 1, torch.float32, sweep, rotate=False))
        print("row", json.dumps(rows[-1]), flush=True)
    if os.environ.get("OUT"):
        with open(os.path.join(os.environ["OUT"], "gpu_sweep.json"), "w") as fh:
            json.dump({"card": props.name, "rows": rows, "failures": failures}, fh, indent=1)
    head = (
        f"{'shape':<13}{'V':>2}{'B':>3} {'dtype':<8}{'rot':>4} | {'naive':>7} {'n+proj':>7} {'fused':>7} "
        f"{'fusedcf':>7} {'generic':>7} {'x':>5} | {'naive fb':>8} {'fused fb':>8} {'x':>5} {'graphed':>8} {'x':>5} | "
        f"{'out MB':>7} {'naive MB':>8} {'fused MB':>8} {'cf MB':>7}"
    )
    print(
        "\nforward / forward+backward in ms (median; graphed: the op's forward+backward replayed from a CUDA "
        "graph), peak extra forward memory in MiB; card",
        props.name,
    )
    print(head)
    for r in rows:
        print(
            f"{r['rep']:<13}{r['V']:>2}{r['B']:>3} {r['dtype']:<8}{'y' if r['rotated'] else 'n':>4} | "
            f"{r['naive_fwd_ms']:7.3f} {r['naive_proj_fwd_ms']:7.3f} {r['fused_fwd_ms']:7.3f} "
            f"{r['fused_cf_fwd_ms']:7.3f} {r['generic_fwd_ms']:7.3f} {r['naive_fwd_ms'] / r['fused_fwd_ms']:5.1f} | "
            f"{r['naive_fb_ms']:8.3f} {r['fused_fb_ms']:8.3f} {r['naive_fb_ms'] / r['fused_fb_ms']:5.1f} "
            f"{r['fused_fb_graph_ms']:8.3f} {r['naive_fb_ms'] / r['fused_fb_graph_ms']:5.1f} | "
            f"{r['out_MB']:7.1f} {r['naive_mem_MB']:8.1f} {r['fused_mem_MB']:8.1f} {r['fused_cf_mem_MB']:7.1f}"
        )
    print("\nkernel-only (CUPTI) fused forward / backward in us:")
    for r in rows:
        print(
            f"{r['rep']:<13}{r['V']:>2}{r['B']:>3} {r['dtype']:<8}{'y' if r['rotated'] else 'n':>4} | "
            f"fwd {r['fused_fwd_kernel_ms'] * 1e3:8.1f}  bwd {r['fused_bwd_kernel_ms'] * 1e3:8.1f}  "
            f"naive fb / kernels fb {r['naive_fb_ms'] / (r['fused_fwd_kernel_ms'] + r['fused_bwd_kernel_ms']):5.1f}"
        )
    if failures:
        print(f"checks: FAILED {failures}")
    else:
        print("checks:", "skipped (--skip-checks)" if args.skip_checks else "all passed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
