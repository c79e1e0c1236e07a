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

`--user-layout` runs only the rows as a user calls the op (issue #33): build_cost_volume on
channels-first features, ERP 96x256, C=128, G=8, D=48 at (B, V) = (1, 1), (4, 1), (1, 2) float32
and (1, 1) float16, one fixed pose (USER_AXIS, USER_ANGLES, USER_SHIFT), against the naive sweep
with its projection eager and under torch.compile: forward and forward+backward medians, peak
extra memory, the op's host time per call; first the float32 and float16 volumes' error against
float64 references at that size and pose. Prints one markdown table; JSON to
$OUT/gpu_sweep_user_layout.json. `--device cpu --tiny` is its smoke mode (tiny shapes, wall-clock
timing, no memory figures, no torch.compile).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))  # the tests' factories and twins

import gpu_common as common  # noqa: E402
from factories import features as _features  # noqa: E402
from factories import masked_case, turned_pose  # noqa: E402
from factories import random_pose as _random_pose  # noqa: E402
from gpu_common import free, header, host_ms, kernel_ms, measure, median_ms, peak_extra_mb, sync  # noqa: E402
from twins import (  # noqa: E402
    check_masked,
    cube_pad_index,
    naive_cost_volume,
    rel,
    sampling_grid,
)

from fova_warp import build_cost_volume  # noqa: E402
from fova_warp.ops.sweep import SweepTuning, default_tuning, reciprocal_tangent_distances, sweep_with  # noqa: E402


def random_pose(b: int, v: int, gen: torch.Generator, rotate: bool = True, shift: float = 0.3) -> torch.Tensor:
    return _random_pose(b, v, gen, rotate, shift, device=common.DEV)


def features(cube: bool, b: int, v: int, c: int, h: int, w: int, dtype, gen, channels_last=False):
    return _features(cube, b, v, c, h, w, dtype, gen, channels_last, device=common.DEV)


def tuned_sweep(changes: dict) -> Callable:
    """sweep_with under the default tuning of each call's dtype and layout with `changes`
    (SweepTuning's fields) applied: what the checks and the table time."""

    def sweep(ref, src, *args, **kwargs):
        tuning = default_tuning(ref.dtype, ref.ndim == 5).replace(**changes)
        return sweep_with(ref, src, *args, tuning=tuning, **kwargs)

    return sweep


def poison() -> None:
    """Leave NaN-filled blocks in torch's cache so an unwritten output element shows up."""
    x = torch.full((1 << 28,), float("nan"), device=common.DEV)
    del x


# ------------------------------------------------------------------------------- checks

CHECK_HW = {False: (32, 64), True: (16, 16)}  # the checks' ERP (H, W) and cube (W, W), keyed by `cube`


def check_all(failures: list[str], sweep: Callable = sweep_with, grads_only: bool = False) -> None:
    """The op against float64 references on the GPU: forwards (every impl, dtype and layout)
    against the naive sweep, then masked forwards with both gradients against the generic
    kernel; `grads_only` runs the second part alone (a short lease's check of the backward).
    Each check prints as it ends; the failed ones' names go into `failures`."""
    gen = torch.Generator().manual_seed(1)
    dist = reciprocal_tangent_distances(0.5, 50.0, 40, dtype=torch.float64).to(common.DEV)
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
                idx = cube_pad_index(w, common.DEV) if cube else None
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
            case = masked_case(cube, v, gen, CHECK_HW[cube], device=common.DEV)
            failures += check_masked(cube, fusion, per_view, gen, dist, case, sweep, poison=poison)


# ------------------------------------------------------------------------------- timing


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
    dist = reciprocal_tangent_distances(0.5, 100.0, d).to(common.DEV)
    sets = [
        (*features(cube, b, v, c, h, w, dtype, gen), *features(cube, b, v, c, h, w, dtype, gen, True)) for _ in range(3)
    ]
    pose = random_pose(b, v, gen, rotate=rotate)
    comp = torch.float32
    grid = sampling_grid(cube, h, w, pose.to(comp), dist.to(comp)).to(dtype)
    idx = cube_pad_index(w, common.DEV) if cube else None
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
    seed = torch.randn(((b, 6, g, d, w, w) if cube else (b, g, d, h, w)), generator=gen).to(common.DEV, dtype)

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


# ------------------------------------------------------------------- user layout (issue #33)

# The pose of issue #33's measurements: view j turned USER_ANGLES[j] rad about USER_AXIS and moved
# 0.3 m along USER_SHIFT (both normalised), the same for every batch element.
USER_AXIS = (0.3, 1.0, 0.2)
USER_SHIFT = (1.0, 0.2, 0.1)
USER_ANGLES = (1.1, 0.7, 1.4, 0.9, 1.25)


@dataclass(frozen=True)
class UserShape:
    c: int = 128
    g: int = 8
    d: int = 48
    h: int = 96
    w: int = 256


USER_SHAPE = UserShape()
TINY_SHAPE = UserShape(c=32, g=8, d=8, h=8, w=16)
USER_ROWS = ((1, 1, torch.float32), (4, 1, torch.float32), (1, 2, torch.float32), (1, 1, torch.float16))


@dataclass(frozen=True)
class Timing:
    """How long each figure is measured: median_ms's arguments and host_ms's loop."""

    budget_ms: float = 25.0
    reps: int = 5
    min_iters: int = 3
    warmup: int = 2
    host_calls: int = 25
    host_reps: int = 5


TINY_TIMING = Timing(budget_ms=0.0, reps=1, min_iters=1, warmup=1, host_calls=2, host_reps=1)


def user_pose(b: int, v: int, angles: tuple[float, ...] = USER_ANGLES, shift: float = 0.3) -> torch.Tensor:
    """(B, V, 4, 4) float64 src_from_ref: view j rotated angles[j] rad about USER_AXIS (Rodrigues)
    and translated `shift` along USER_SHIFT."""
    if v > len(angles):
        raise ValueError(f"v must be at most {len(angles)} (one angle a view), got {v}")
    return turned_pose(b, angles[:v], USER_AXIS, USER_SHIFT, shift, device=common.DEV)


def user_naive(ref: torch.Tensor, src: torch.Tensor, pose: torch.Tensor, dist: torch.Tensor, groups: int):
    """The naive sweep as a user would write it: projection in float32 (twins.sampling_grid), then
    grid_sample into the warped volume and the group mean (twins.naive_cost_volume)."""
    h, w = ref.shape[-2:]
    grid = sampling_grid(False, h, w, pose.to(torch.float32), dist.to(torch.float32)).to(ref.dtype)
    return naive_cost_volume(ref, src, grid, dist.shape[0], groups, "gwc")


def error_stats(vol: torch.Tensor, want: torch.Tensor) -> dict:
    """Error of an ERP volume (B, G, D, H, W) against a reference, in units of max |reference|:
    overall, per reference image row (max over the rest), and the fractions above 1e-5 / 1e-4."""
    err = (vol.detach().double() - want.double()).abs() / want.abs().max().clamp(min=1e-300)
    err = torch.where(torch.isfinite(err), err, torch.full_like(err, float("inf")))
    rows = err.amax(dim=(0, 1, 2, 4)).cpu()
    order = torch.argsort(rows, descending=True)[:5]
    worst = torch.unravel_index(torch.argmax(err), err.shape)
    return {
        "max": float(err.max()),
        "worst_entry": [int(i) for i in worst],  # (B, G, D, row, column)
        "worst_row": int(order[0]),
        "rows": err.shape[-2],
        "worst_rows": [(int(i), float(rows[i])) for i in order],
        "pole_rows": (float(rows[0]), float(rows[-1])),
        "frac_1e-5": float((err > 1e-5).double().mean()),
        "frac_1e-4": float((err > 1e-4).double().mean()),
    }


def exactness(shape: UserShape, b: int = 1, v: int = 1) -> tuple[dict, bool]:
    """build_cost_volume's float32 and float16 volumes (channels-first, the user pose, float32
    hypotheses) against the naive sweep and the generic kernel in float64 on the same features
    cast to float64; no point left out. Prints each; -> (figures, float32 within 1e-5)."""
    gen = torch.Generator().manual_seed(11)
    ref32, src32 = features(False, b, v, shape.c, shape.h, shape.w, torch.float32, gen)
    pose = user_pose(b, v)
    dist = reciprocal_tangent_distances(0.5, 50.0, shape.d).to(common.DEV)
    dist64 = dist.double()
    print(
        f"\nexactness: ERP {shape.h}x{shape.w} C={shape.c} G={shape.g} D={shape.d} B={b} V={v}, the user pose, "
        "float32 hypotheses; errors in units of max |reference|",
        flush=True,
    )
    out, passed = {}, True
    for dtype in (torch.float32, torch.float16):
        r, s = ref32.to(dtype), src32.to(dtype)
        with torch.no_grad():
            vol, valid = build_cost_volume(r, s, pose, dist, groups=shape.g)
            r64, s64 = r.double(), s.double()  # float16: its own inputs, so that only the op's error is left
            grid64 = sampling_grid(False, shape.h, shape.w, pose, dist64)
            refs = {
                "naive64": naive_cost_volume(r64, s64, grid64, shape.d, shape.g),
                "generic64": sweep_with(r64, s64, pose, dist64, groups=shape.g, impl="generic")[0],
            }
        name = str(dtype)[6:]
        if dtype == torch.float32:
            agree = error_stats(refs["generic64"], refs["naive64"])["max"]
            print(f"  references: generic float64 against naive float64 {agree:.2e}")
            out["references"] = agree
            # the share of float32 geometry alone: the naive sweep on the float64 features with its
            # projection done in float32 (the op's own float32 projection is another formula)
            with torch.no_grad():
                grid32 = sampling_grid(False, shape.h, shape.w, pose.float(), dist).double()
                geo = error_stats(naive_cost_volume(r64, s64, grid32, shape.d, shape.g), refs["naive64"])
            print(
                f"  float32 projection alone (naive sweep, float64 features): max {geo['max']:.2e}, worst row "
                f"{geo['worst_row']}, fraction > 1e-5 {geo['frac_1e-5']:.2e}"
            )
            out["float32_projection_alone"] = geo
        for ref_name, want in refs.items():
            st = error_stats(vol, want)
            st["valid_fraction"] = float(valid.double().mean())
            out[f"{name}_vs_{ref_name}"] = st
            if dtype == torch.float32:
                verdict = "PASS" if st["max"] < 1e-5 else "FAIL"
                passed &= st["max"] < 1e-5
            else:  # float16 rounds the largest value itself by up to 2^-11 of it
                verdict = "(report only; float16 rounding of the largest value 4.9e-04)"
            worst = ", ".join(f"{i}: {e:.1e}" for i, e in st["worst_rows"])
            print(
                f"  {name} vs {ref_name}: max {st['max']:.2e} at (B, G, D, row, col) {tuple(st['worst_entry'])}, "
                f"worst row {st['worst_row']} of {st['rows']} "
                f"(worst rows {worst}; rows 0 / {st['rows'] - 1} {st['pole_rows'][0]:.1e} / {st['pole_rows'][1]:.1e}), "
                f"fraction > 1e-5 {st['frac_1e-5']:.2e}, > 1e-4 {st['frac_1e-4']:.2e}, "
                f"valid {st['valid_fraction']:.3f}  {verdict}",
                flush=True,
            )
        del vol, refs
        free()
    print(f"exactness float32 within 1e-5: {'PASS' if passed else 'FAIL'}", flush=True)
    return out, passed


def user_layout_row(b: int, v: int, dtype: torch.dtype, shape: UserShape, t: Timing, compile_naive: bool) -> dict:
    """One row of the user-layout table (see the module docstring)."""
    c, g, d, h, w = shape.c, shape.g, shape.d, shape.h, shape.w
    gen = torch.Generator().manual_seed(7)
    sets = [features(False, b, v, c, h, w, dtype, gen) for _ in range(3)]
    grads = [tuple(x.detach().clone().requires_grad_(True) for x in st) for st in sets]
    pose = user_pose(b, v)
    dist = reciprocal_tangent_distances(0.5, 50.0, d).to(common.DEV)
    seed = torch.randn((b, g, d, h, w), generator=gen).to(common.DEV, dtype)
    row = {"rep": f"ERP {h}x{w}", "C": c, "G": g, "D": d, "B": b, "V": v, "dtype": str(dtype)[6:], "notes": []}

    def fused(i, p=pose):
        return build_cost_volume(*sets[i % 3], p, dist, groups=g)[0]

    def fused_fb(i, p=pose):
        build_cost_volume(*grads[i % 3], p, dist, groups=g)[0].backward(seed)

    naive = {"naive": user_naive}
    if compile_naive:
        torch._dynamo.reset()  # each row compiles afresh: no recompilation limit, no dynamic shapes
        fn = torch.compile(user_naive, dynamic=False)
        t0 = time.perf_counter()
        try:  # compiles lazily, once per grad mode: both here, outside the timing
            with torch.no_grad():
                fn(*sets[0], pose, dist, g)
            fn(*grads[0], pose, dist, g).backward(seed)
            sync()
            naive["compiled"] = fn
            row["compile_s"] = time.perf_counter() - t0
            row["notes"].append(f"naive compiled in {row['compile_s']:.0f} s")
        except Exception as exc:
            traceback.print_exc()
            row["notes"].append(f"torch.compile failed: {type(exc).__name__}: {str(exc)[:120]}")
            torch._dynamo.reset()
            free()
    else:
        row["notes"].append("torch.compile not run")
    tm = {"budget_ms": t.budget_ms, "reps": t.reps, "min_iters": t.min_iters, "warmup": t.warmup}
    for name in ("naive", "compiled", "fused"):
        if name == "fused":
            fwd, fb = fused, fused_fb
        elif name in naive:
            fwd = lambda i, f=naive[name]: f(*sets[i % 3], pose, dist, g)  # noqa: E731
            fb = lambda i, f=naive[name]: f(*grads[i % 3], pose, dist, g).backward(seed)  # noqa: E731
        else:
            for key in ("fwd_ms", "fb_ms", "fwd_MB", "fb_MB"):
                row[f"{name}_{key}"] = float("nan")
            continue
        with torch.no_grad():
            measure(row, f"{name}_fwd_ms", median_ms, fwd, 3, **tm)
            measure(row, f"{name}_fwd_MB", peak_extra_mb, fwd)
        measure(row, f"{name}_fb_ms", median_ms, fb, 3, **tm)
        measure(row, f"{name}_fb_MB", peak_extra_mb, fb)
    # host time: the same pose and hypotheses every call (the op's value check then stands), and a
    # new pose tensor every call, as a training loop passes (the check reads its verdict back)
    poses = [pose.clone() for _ in range(t.host_calls)]
    with torch.no_grad():
        measure(row, "host_fwd_ms", host_ms, fused, t.host_calls, t.host_reps)
        measure(row, "host_fwd_new_pose_ms", host_ms, lambda i: fused(i, poses[i]), t.host_calls, t.host_reps)
    measure(row, "host_fb_ms", host_ms, fused_fb, t.host_calls, t.host_reps)
    measure(row, "host_fb_new_pose_ms", host_ms, lambda i: fused_fb(i, poses[i]), t.host_calls, t.host_reps)
    for mode in ("fwd", "fb"):
        for base in ("naive", "compiled"):
            row[f"x_{base}_{mode}"] = row[f"{base}_{mode}_ms"] / row[f"fused_{mode}_ms"]
    return row


def user_layout_table(rows: list[dict]) -> str:
    def f(x: float, spec: str = ".3f") -> str:
        return "—" if x is None or math.isnan(x) else format(x, spec)

    lines = [
        "| features | naive fwd | compiled fwd | fused fwd | x naive | x compiled | naive fb | compiled fb | fused fb "
        "| x naive | x compiled | host fwd | host fb | host fwd / fb, new pose a call | MiB naive fwd / fb "
        "| MiB compiled fwd / fb | MiB fused fwd / fb | notes |",
        "|---" * 18 + "|",
    ]
    for r in rows:
        lines.append(
            f"| {r['rep']} B={r['B']} V={r['V']} {r['dtype']} "
            f"| {f(r['naive_fwd_ms'])} | {f(r['compiled_fwd_ms'])} | {f(r['fused_fwd_ms'])} "
            f"| {f(r['x_naive_fwd'], '.1f')} | {f(r['x_compiled_fwd'], '.1f')} "
            f"| {f(r['naive_fb_ms'])} | {f(r['compiled_fb_ms'])} | {f(r['fused_fb_ms'])} "
            f"| {f(r['x_naive_fb'], '.1f')} | {f(r['x_compiled_fb'], '.1f')} "
            f"| {f(r['host_fwd_ms'])} | {f(r['host_fb_ms'])} | {f(r['host_fwd_new_pose_ms'])} / "
            f"{f(r['host_fb_new_pose_ms'])} "
            f"| {f(r['naive_fwd_MB'], '.0f')} / {f(r['naive_fb_MB'], '.0f')} "
            f"| {f(r['compiled_fwd_MB'], '.0f')} / {f(r['compiled_fb_MB'], '.0f')} "
            f"| {f(r['fused_fwd_MB'], '.0f')} / {f(r['fused_fb_MB'], '.0f')} | {'; '.join(r['notes'])} |"
        )
    return "\n".join(lines)


def run_user_layout(info: dict, tiny: bool, compile_naive: bool, exact_only: bool = False) -> int:
    """The --user-layout run: exactness, then (unless `exact_only`) the rows; prints the table,
    writes the JSON."""
    shape, timing = (TINY_SHAPE, TINY_TIMING) if tiny else (USER_SHAPE, Timing())
    started = time.perf_counter()
    try:
        exact, passed = exactness(shape)
    except Exception as exc:
        traceback.print_exc()
        exact, passed = {"error": f"{type(exc).__name__}: {exc}"}, False
        print("exactness: ERROR", exc, flush=True)
    free()
    if exact_only:
        if os.environ.get("OUT"):
            with open(os.path.join(os.environ["OUT"], "gpu_sweep_exactness.json"), "w") as fh:
                json.dump({**info, "exactness": exact, "exact_float32": passed}, fh, indent=1)
        return 0 if passed else 1
    rows = []
    for b, v, dtype in USER_ROWS:
        try:
            rows.append(user_layout_row(b, v, dtype, shape, timing, compile_naive))
        except Exception as exc:  # a row that cannot even start: say so and keep the others
            traceback.print_exc()
            print(f"row B={b} V={v} {dtype}: ERROR {type(exc).__name__}: {exc}", flush=True)
        else:
            print("row", json.dumps(rows[-1]), flush=True)
        free()
    if os.environ.get("OUT"):
        with open(os.path.join(os.environ["OUT"], "gpu_sweep_user_layout.json"), "w") as fh:
            json.dump({**info, "exactness": exact, "exact_float32": passed, "rows": rows}, fh, indent=1)
    print(
        f"\nuser layout: build_cost_volume (fused) on channels-first features against the naive sweep with "
        f"its projection, eager and torch.compile'd; ms a call (median), fb = forward+backward, x = naive / "
        f"fused; host = the op's Python call alone, no synchronisation; MiB = peak extra memory; card "
        f"{info['card']}, torch {info['torch']}, warp {info['warp']}, commit {info['commit']}\n"
    )
    print(user_layout_table(rows))
    print(f"\nexactness float32 within 1e-5: {'PASS' if passed else 'FAIL'}; {time.perf_counter() - started:.0f} s")
    return 0 if passed and len(rows) == len(USER_ROWS) else 1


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
    ap.add_argument(
        "--user-layout",
        action="store_true",
        help="only the user-layout rows (build_cost_volume on channels-first features, the fixed pose, against the "
        "naive sweep eager and compiled) and their float64 exactness check; one markdown table",
    )
    ap.add_argument(
        "--exact-only",
        action="store_true",
        help="--user-layout's exactness check alone (at full size on the CPU too: --device cpu)",
    )
    ap.add_argument("--device", choices=["cuda", "cpu"], default="cuda", help="cpu: --user-layout's smoke mode")
    ap.add_argument("--tiny", action="store_true", help="--user-layout at tiny shapes, one or two calls a figure")
    ap.add_argument(
        "--compile",
        choices=["auto", "on", "off"],
        default="auto",
        help="--user-layout's torch.compile'd naive sweep (auto: on CUDA only)",
    )
    args = ap.parse_args()
    if not args.user_layout and (args.device != "cuda" or args.tiny or args.compile != "auto" or args.exact_only):
        ap.error("--device, --tiny, --compile and --exact-only apply to --user-layout only")
    if args.user_layout:
        if args.device == "cpu" and not (args.tiny or args.exact_only):
            ap.error("--device cpu is the smoke mode or the exactness check: add --tiny or --exact-only")
        if args.coop != "default" or any(
            x is not None for x in (args.texel_min_blocks, args.texel_batch, args.texel_fast_math)
        ):
            ap.error("--user-layout times build_cost_volume as users call it (default tuning): no --coop/--texel-*")
        common.use_device(args.device)
        info = header()
        if common.DEV.type == "cuda":
            for dt in (torch.float32, torch.float16):
                print(f"tuning {str(dt)[6:]} ERP: {default_tuning(dt, False)}")
        compile_naive = args.compile == "on" or (args.compile == "auto" and common.DEV.type == "cuda")
        return run_user_layout(info, args.tiny, compile_naive, args.exact_only)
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
    info = header()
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
            json.dump({**info, "rows": rows, "failures": failures}, fh, indent=1)
    head = (
        f"{'shape':<13}{'V':>2}{'B':>3} {'dtype':<8}{'rot':>4} | {'naive':>7} {'n+proj':>7} {'fused':>7} "
        f"{'fusedcf':>7} {'generic':>7} {'x':>5} | {'naive fb':>8} {'fused fb':>8} {'x':>5} {'graphed':>8} {'x':>5} | "
        f"{'out MB':>7} {'naive MB':>8} {'fused MB':>8} {'cf MB':>7}"
    )
    print(
        "\nforward / forward+backward in ms (median; graphed: the op's forward+backward replayed from a CUDA "
        "graph), peak extra forward memory in MiB; card",
        info["card"],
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
