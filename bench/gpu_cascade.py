"""GPU benchmark of the cascade against the single-stage model: `python bench/gpu_cascade.py` (CUDA, no network).

At the paper's sizes (ERP 384x1024 and cube 6x256x256, two views, every canonical pixel valid,
48 first-stage hypotheses) it measures, for FovaDepth, the 3-stage cascade (strides 16/8/4,
48/32/8 hypotheses, CasMVSNet's), the 2-stage cascade (strides 8/4, 48/8) and, on the ERP, the
360MVSNet-style baseline (48/32/8):
  train   one training step (forward, loss over every stage, backward, AdamW with GradScaler),
          batch 1, float16 autocast (float32 on CPU);
  infer   inference (eval, no_grad), batch 1, float32 and float16 autocast;
median ms, peak memory, and both as a ratio to FovaDepth in the same kind, mode and dtype. The
rows carry the refinement (as the presets); `--no-refine` adds rows without it, where the sweep
and regularisers are all that differ (360MVSNet, which has none, is then compared with those).
Each configuration runs on its own: an out-of-memory or other error is recorded in its row.
Rows print as they finish; the table prints at the end (rows past `--budget-s` are skipped);
JSON goes to $OUT/gpu_cascade.json when OUT is set.
`--device cpu --sizes small --quick` is a smoke run of the same code paths (ERP 128x256, cube 64).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gpu_model import (  # noqa: E402
    Timer,
    eager_infer,
    eager_train_step,
    fmt,
    guarded,
    open_run,
    print_table,
    random_inputs,
    run_name,
    write_json,
)

from fova_warp.models import ModelConfig, build_model  # noqa: E402

SIZES = {"paper": {"erp": (384, 1024), "cube": (256, 256)}, "small": {"erp": (128, 256), "cube": (64, 64)}}
# name: (architecture, strides, later-stage hypotheses, extra fields)
VARIANTS = {
    "fova": ("fova", (16, 8, 4), (32, 8), {}),
    "cascade-3": ("cascade", (16, 8, 4), (32, 8), {}),
    "cascade-2": ("cascade", (8, 4), (8,), {}),
    "360mvsnet": ("360mvsnet", (16, 8, 4), (32, 8), {"refine": False, "fusion": "variance"}),
}


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda", help="cuda (default) or cpu for a smoke run")
    p.add_argument("--sizes", choices=sorted(SIZES), default="paper")
    p.add_argument("--kinds", nargs="+", choices=["erp", "cube"], default=["erp", "cube"])
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    p.add_argument("--hypotheses", type=int, default=48, help="first-stage (and FovaDepth's) hypotheses")
    p.add_argument("--views", type=int, default=2)
    p.add_argument("--no-refine", action="store_true", help="also measure every model without refinement")
    p.add_argument("--iters", type=int, default=5, help="timed iterations per configuration")
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--quick", action="store_true", help="2 timed iterations, 1 warm-up")
    p.add_argument("--budget-s", type=float, default=70.0, help="skip rows once this much wall time is spent (0: none)")
    return p.parse_args()


def make_config(kind: str, variant: str, refine: bool, args) -> ModelConfig:
    arch, strides, later, extra = VARIANTS[variant]
    h, w = SIZES[args.sizes][kind]
    fields = dict(canonical=kind, height=h, width=w, num_hypotheses=args.hypotheses, refine=refine)
    if arch != "fova":
        fields.update(architecture=arch, cascade_strides=strides, cascade_hypotheses=later)
    return ModelConfig(**{**fields, **extra})


def bench_train(cfg: ModelConfig, device: torch.device, timer: Timer, args) -> dict:
    amp = device.type == "cuda"
    model = build_model(cfg).to(device).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4, foreach=True)
    inputs = random_inputs(cfg, 1, args.views, device, torch.Generator().manual_seed(0))
    step = eager_train_step(model, opt, inputs, amp)

    return timer.measure(step, args)


def bench_infer(cfg: ModelConfig, dtype: str, device: torch.device, timer: Timer, args) -> dict:
    amp = dtype == "float16"
    model = build_model(cfg).to(device).eval()
    images, valid, poses, _ = random_inputs(cfg, 1, args.views, device, torch.Generator().manual_seed(0))
    return timer.measure(eager_infer(model, (images, valid, poses), amp), args)


def plan(args, device: torch.device) -> list[tuple[str, str, bool, str, str]]:
    """(kind, variant, refine, mode, dtype), most wanted first: refined models' training steps,
    then their inference, then (with --no-refine) the rows without refinement."""
    cuda = device.type == "cuda"
    modes = [("train", "float16" if cuda else "float32"), ("infer", "float32")] + (
        [("infer", "float16")] if cuda else []
    )
    rows = []
    for refine in (True, False) if args.no_refine else (True,):
        for mode, dtype in modes:
            for kind in args.kinds:
                for variant in args.variants:
                    if variant != "360mvsnet":
                        rows.append((kind, variant, refine, mode, dtype))
                    elif kind == "erp" and refine:  # ERP only, no refinement: measured once
                        rows.append((kind, variant, False, mode, dtype))
    return rows


COLUMNS = "kind  variant     stages  D         R  mode   dtype     ms       min ms   peak GiB  x time  x mem  status"


def table_line(r: dict) -> str:
    return (
        f"{r['kind']:<5} {r['variant']:<11} {r['stages']:<7} {r['D']:<9} {'y' if r['refine'] else 'n'}  "
        f"{r['mode']:<6} {r['dtype']:<8} {fmt(r.get('ms')):>8} {fmt(r.get('min_ms')):>8} "
        f"{fmt(r.get('peak_gib'), '.2f'):>9} {fmt(r.get('x_time'), '.2f'):>7} {fmt(r.get('x_mem'), '.2f'):>6}  "
        f"{r['status']}"
    )


def add_ratios(rows: list[dict]) -> None:
    """Time and peak memory of each row over FovaDepth's in the same kind, mode, dtype and refinement."""
    base = {
        (r["kind"], r["mode"], r["dtype"], r["refine"]): r
        for r in rows
        if r["variant"] == "fova" and r["status"] == "ok"
    }
    for r in rows:
        key = (r["kind"], r["mode"], r["dtype"])
        ref = base.get((*key, r["refine"])) or base.get((*key, True))  # 360mvsnet: unrefined FovaDepth if measured
        if ref is None or r["status"] != "ok":
            continue
        r["x_time"] = r["ms"] / ref["ms"]
        if r.get("peak_gib") is not None and ref.get("peak_gib"):
            r["x_mem"] = r["peak_gib"] / ref["peak_gib"]


def main() -> int:
    args = parse_args()
    if args.quick:
        args.iters, args.warmup = 2, 1
    opened = open_run("gpu_cascade", args, COLUMNS, "--device cpu --sizes small --quick", sizes=SIZES[args.sizes])
    if opened is None:
        return 2
    device, timer, header = opened
    started = time.monotonic()
    rows: list[dict] = []
    for kind, variant, refine, mode, dtype in plan(args, device):
        _, strides, later, _ = VARIANTS[variant]
        stages = "1" if variant == "fova" else "/".join(str(s) for s in strides)
        counts = (args.hypotheses,) if variant == "fova" else (args.hypotheses, *later)
        row = {"kind": kind, "variant": variant, "stages": stages, "D": "/".join(map(str, counts))}
        row.update(refine=refine, mode=mode, dtype=dtype)
        if args.budget_s and time.monotonic() - started > args.budget_s:
            row["status"] = "skipped (time budget)"
        else:

            def run(kind=kind, variant=variant, refine=refine, mode=mode, dtype=dtype) -> dict:
                cfg = make_config(kind, variant, refine, args)
                if mode == "train":
                    return bench_train(cfg, device, timer, args)
                return bench_infer(cfg, dtype, device, timer, args)

            row.update(guarded(run, device))
        rows.append(row)
        print(table_line(row), flush=True)
        write_json(header, rows, "gpu_cascade.json")  # a timeout still leaves what was measured
    add_ratios(rows)
    write_json(header, rows, "gpu_cascade.json")
    title = (
        f"Cascade vs single-stage on {run_name(header)}, {args.views} views, batch 1, median of {args.iters} "
        f"({time.monotonic() - started:.0f} s); x time / x mem: over FovaDepth in the same kind, mode, dtype "
        "and refinement"
    )
    print_table(title, COLUMNS, map(table_line, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
