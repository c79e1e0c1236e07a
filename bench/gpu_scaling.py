"""How the sweep's time and memory grow (issue #33, goal 4), on a CUDA machine: `python bench/gpu_scaling.py`.

build_cost_volume against the naive sweep with its projection (bench/gpu_sweep.py's user_naive:
tests/twins.py's sampling_grid + naive_cost_volume), channels-first float32 features, C=128, G=8,
the fixed pose of gpu_sweep's user layout (view j turned USER_ANGLES[j] about one tilted axis,
moved 0.3 m), reciprocal-tangent hypotheses over [0.5, 50]. One axis at a time from the base
(ERP 96x256, D=48, V=2, B=1): D in 48, 96, 192; V in 2, 3, 5; B in 1, 4; canonical size in
96x256, 128x384, 256x768, 512x1536; and the full-size corner 512x1536 at D=96. Forward and
forward+backward medians (each measurement capped in time: big shapes get few calls), peak extra
memory; a measurement that runs out of memory prints OOM and the run goes on. Then the smallest
size at which the naive sweep runs out of memory, and where its memory, linear in pixels, would
cross the card's. `--quick`: a reduced set; `--device cpu --tiny`: the smoke mode (tiny shapes,
wall-clock timing, no memory figures). Writes $OUT/gpu_scaling.json when OUT is set.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import sys
import time
from dataclasses import asdict, dataclass, replace

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))  # gpu_sweep, gpu_common beside this file
import gpu_common as common  # noqa: E402
from gpu_common import free, header, measure, median_ms, peak_extra_mb  # noqa: E402
from gpu_sweep import user_naive, user_pose  # noqa: E402

from fova_warp import build_cost_volume  # noqa: E402
from fova_warp.ops.sweep import reciprocal_tangent_distances  # noqa: E402


@dataclass(frozen=True)
class Config:
    h: int
    w: int
    d: int
    v: int
    b: int
    c: int = 128
    g: int = 8

    @property
    def label(self) -> str:
        return f"{self.h}x{self.w}"


SIZES = ((96, 256), (128, 384), (256, 768), (512, 1536))
FULL = {"base": Config(96, 256, 48, 2, 1), "sizes": SIZES, "D": (48, 96, 192), "V": (2, 3, 5), "B": (1, 4)}
FULL["corner_D"] = (48, 96)
QUICK = {**FULL, "D": (48, 192), "V": (2, 5), "corner_D": (48,)}
TINY = {"base": Config(8, 16, 4, 2, 1, c=32), "sizes": ((8, 16), (16, 32)), "D": (4, 8), "V": (2, 3), "B": (1, 2)}
TINY["corner_D"] = (4, 8)


def plan(axes: dict) -> list[tuple[str, Config]]:
    """(axis, config) in the order they run: the base, the cheap axes, then growing sizes and the
    full-size corner (last, so that a run out of time loses the least)."""
    base = axes["base"]
    out = [("base", base)]
    out += [("D", replace(base, d=d)) for d in axes["D"] if d != base.d]
    out += [("V", replace(base, v=v)) for v in axes["V"] if v != base.v]
    out += [("B", replace(base, b=b)) for b in axes["B"] if b != base.b]
    out += [("size", replace(base, h=h, w=w)) for h, w in axes["sizes"] if (h, w) != (base.h, base.w)]
    h, w = axes["sizes"][-1]
    out += [("corner", replace(base, h=h, w=w, d=d)) for d in axes["corner_D"] if d != base.d]
    return out


def run_config(axis: str, cfg: Config, reps: int, cap_ms: float) -> dict:
    """One row: the naive sweep, then the fused op, each forward and forward+backward, on the same
    features (leaves requiring grad; forwards under no_grad)."""
    dev = common.DEV
    row = {"axis": axis, **asdict(cfg), "notes": [], "status": {}}
    row["out_MB"] = cfg.b * cfg.g * cfg.d * cfg.h * cfg.w * 4 / 2**20
    set_bytes = cfg.b * (cfg.v + 1) * cfg.c * cfg.h * cfg.w * 4
    sets = 3 if set_bytes < 2**28 else 1  # rotate small inputs out of L2; big ones do not fit it anyway
    gen = torch.Generator(device=dev).manual_seed(3)  # drawn on the device: the big sizes' 10^8 values
    feats = []
    for _ in range(sets):
        ref = torch.randn((cfg.b, cfg.c, cfg.h, cfg.w), generator=gen, device=dev)
        src = torch.randn((cfg.b, cfg.v, cfg.c, cfg.h, cfg.w), generator=gen, device=dev)
        feats.append((ref.requires_grad_(True), src.requires_grad_(True)))
    pose = user_pose(cfg.b, cfg.v)
    dist = reciprocal_tangent_distances(0.5, 50.0, cfg.d).to(dev)
    seed = torch.randn((cfg.b, cfg.g, cfg.d, cfg.h, cfg.w), generator=gen, device=dev)

    def naive(r, s):
        # cuDNN's grid sampler refuses large inputs (CUDNN_STATUS_NOT_SUPPORTED from 256x768 on):
        # there the naive sweep goes on with torch's own kernel, as a user would, and says so
        if not row.get("naive_no_cudnn"):
            try:
                return user_naive(r, s, pose, dist, cfg.g)
            except RuntimeError as exc:
                if "CUDNN_STATUS_NOT_SUPPORTED" not in str(exc):
                    raise
                row["naive_no_cudnn"] = True
                row["notes"].append("naive: grid_sample without cuDNN (cuDNN refuses this size)")
        with torch.backends.cudnn.flags(enabled=False):
            return user_naive(r, s, pose, dist, cfg.g)

    sweeps = {
        "naive": naive,
        "fused": lambda r, s: build_cost_volume(r, s, pose, dist, groups=cfg.g)[0],
    }
    timing = {"budget_ms": cap_ms / reps, "reps": reps, "min_iters": 1, "warmup": 1}
    for name, sweep in sweeps.items():

        def fwd(i, sweep=sweep):
            return sweep(*feats[i % sets])

        def fb(i, sweep=sweep):
            sweep(*feats[i % sets]).backward(seed)

        with torch.no_grad():
            status = row["status"][f"{name}_fwd"] = measure(row, f"{name}_fwd_ms", median_ms, fwd, sets, **timing)
            if status == "ok":
                measure(row, f"{name}_fwd_MB", peak_extra_mb, fwd)
        if status == "OOM":  # the backward needs the forward's memory and more: not tried
            row[f"{name}_fb_ms"] = float("nan")
            row["status"][f"{name}_fb"] = "OOM"
        else:
            status = row["status"][f"{name}_fb"] = measure(row, f"{name}_fb_ms", median_ms, fb, sets, **timing)
            if status == "ok":
                measure(row, f"{name}_fb_MB", peak_extra_mb, fb)
        for t in (x for pair in feats for x in pair):
            t.grad = None
        free()
    for mode in ("fwd", "fb"):
        row[f"x_{mode}"] = row[f"naive_{mode}_ms"] / row[f"fused_{mode}_ms"]
    return row


def warm_up(base: Config) -> float:
    """One small forward+backward of each sweep with the base's C, G and dtype: Warp builds or loads
    the op's kernels here, before the time budget starts. -> seconds taken."""
    t0 = time.perf_counter()
    small = replace(base, h=8, w=16, d=4)
    run_config("warm-up", small, reps=1, cap_ms=0.0)
    common.sync()
    return time.perf_counter() - t0


def fmt(r: dict, key: str, spec: str) -> str:
    """A figure of a row; a time or memory whose measurement ran out of memory reads OOM."""
    x = r.get(key, math.nan)
    if not math.isnan(x):
        return format(x, spec)
    return "OOM" if r["status"].get(key.rsplit("_", 1)[0]) == "OOM" else "—"


def table(rows: list[dict]) -> str:
    lines = [
        "| axis | ERP | D | V | B | naive fwd | fused fwd | x | naive fb | fused fb | x "
        "| MiB naive fwd / fb | MiB fused fwd / fb | MiB volume | notes |",
        "|---" * 15 + "|",
    ]
    for r in rows:
        notes = [n for n in r["notes"] if not n.endswith("_ms: OOM")]  # those read OOM in their cells
        lines.append(
            f"| {r['axis']} | {r['h']}x{r['w']} | {r['d']} | {r['v']} | {r['b']} "
            f"| {fmt(r, 'naive_fwd_ms', '.3f')} | {fmt(r, 'fused_fwd_ms', '.3f')} | {fmt(r, 'x_fwd', '.1f')} "
            f"| {fmt(r, 'naive_fb_ms', '.3f')} | {fmt(r, 'fused_fb_ms', '.3f')} | {fmt(r, 'x_fb', '.1f')} "
            f"| {fmt(r, 'naive_fwd_MB', '.0f')} / {fmt(r, 'naive_fb_MB', '.0f')} "
            f"| {fmt(r, 'fused_fwd_MB', '.0f')} / {fmt(r, 'fused_fb_MB', '.0f')} | {r['out_MB']:.0f} "
            f"| {'; '.join(notes)} |"
        )
    return "\n".join(lines)


def oom_summary(rows: list[dict], card_gib: float) -> dict:
    """Along the size axis (the base's D, V, B): the smallest size whose naive forward /
    forward+backward ran out of memory, and the pixels at which the largest fitting size's peak,
    scaled linearly in pixels, would fill the card."""
    sized = sorted((r for r in rows if r["axis"] in ("base", "size")), key=lambda r: r["h"] * r["w"])
    out = {}
    for mode in ("fwd", "fb"):
        oom = [r for r in sized if r["status"].get(f"naive_{mode}") == "OOM"]
        fit = [r for r in sized if not math.isnan(r.get(f"naive_{mode}_MB", math.nan))]
        entry = {"smallest_oom": f"{oom[0]['h']}x{oom[0]['w']}" if oom else None}
        if fit and not math.isnan(card_gib):
            big = fit[-1]
            per_px = big[f"naive_{mode}_MB"] / 2**10 / (big["h"] * big["w"])  # GiB a pixel
            entry.update(
                {
                    "from": f"{big['h']}x{big['w']}",
                    "GiB_per_Mpx": per_px * 1e6,
                    "fills_card_at_Mpx": card_gib / per_px / 1e6,
                }
            )
        out[mode] = entry
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a reduced set (D 48/192, V 2/5, no D=96 corner), fewer calls")
    ap.add_argument("--device", choices=["cuda", "cpu"], default="cuda", help="cpu: the smoke mode (with --tiny)")
    ap.add_argument("--tiny", action="store_true", help="tiny shapes, one or two calls a figure (the smoke mode)")
    ap.add_argument(
        "--budget-s",
        type=float,
        default=None,
        help="skip the configurations left after this many seconds from the warm-up's end (300; --quick 120)",
    )
    args = ap.parse_args()
    if args.device == "cpu" and not args.tiny:
        ap.error("--device cpu is the smoke mode: add --tiny (the full sizes need a GPU's memory)")
    common.use_device(args.device)
    info = header()
    axes = TINY if args.tiny else QUICK if args.quick else FULL
    reps, cap_ms = (1, 0.0) if args.tiny else (2, 300.0) if args.quick else (3, 600.0)
    budget_s = args.budget_s if args.budget_s is not None else (120.0 if args.quick else 300.0)
    print(f"warm-up (the op's kernels built or loaded): {warm_up(axes['base']):.0f} s", flush=True)
    started = time.perf_counter()
    rows = []
    for axis, cfg in plan(axes):
        if time.perf_counter() - started > budget_s:
            print(f"skipped {axis} {cfg} (past --budget-s {budget_s:.0f})", flush=True)
            continue
        t0 = time.perf_counter()
        try:
            rows.append(run_config(axis, cfg, reps, cap_ms))
        except Exception as exc:  # a configuration that cannot even start (its inputs do not fit, say)
            print(f"{axis} {cfg}: {type(exc).__name__}: {exc}", flush=True)
            free()
            continue
        rows[-1]["wall_s"] = time.perf_counter() - t0
        print("row", json.dumps(rows[-1]), flush=True)
    summary = oom_summary(rows, info["memory_gib"])
    if os.environ.get("OUT"):
        with open(os.path.join(os.environ["OUT"], "gpu_scaling.json"), "w") as fh:
            json.dump({**info, "rows": rows, "naive_oom": summary}, fh, indent=1)
    base = axes["base"]
    print(
        f"\nscaling: build_cost_volume (fused) against the naive sweep with its projection, channels-first float32, "
        f"C={base.c}, G={base.g}, base ERP {base.label} D={base.d} V={base.v} B={base.b}; ms a call (median), "
        f"fb = forward+backward, x = naive / fused, MiB = peak extra memory; card {info['card']}, torch "
        f"{info['torch']}, warp {info['warp']}, commit {info['commit']}\n"
    )
    print(table(rows))
    print()
    for mode, name in (("fwd", "forward"), ("fb", "forward+backward")):
        s = summary[mode]
        line = f"naive {name}: smallest size out of memory {s['smallest_oom'] or 'none of the sizes run'}"
        if "from" in s:
            line += (
                f"; from {s['from']}'s peak, {s['GiB_per_Mpx']:.1f} GiB a megapixel, it would fill the card's "
                f"{info['memory_gib']:.0f} GiB at {s['fills_card_at_Mpx']:.2f} Mpx (512x1536 = 0.79 Mpx)"
            )
        print(line)
    print(f"{len(rows)} configurations in {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
