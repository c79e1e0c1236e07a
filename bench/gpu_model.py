"""GPU benchmark of FovaDepth at the paper's sizes: `python bench/gpu_model.py` (CUDA, no network).

Measures, for ERP 384x1024 and cube 6x256x256 (D=48, two views, every canonical pixel valid,
i.e. the 360-degree worst case with no cube face culled):
  train      one training step (forward, loss, backward, AdamW with GradScaler) under float16
             autocast (or float32), batch 1..4: median ms and peak memory, and the share of the
             sweep (build_cost_volume forward+backward timed alone at the same shapes and dtype);
  infer      inference latency (eval mode, no_grad), batch 1, float32 and float16 autocast,
             with a per-stage breakdown (features / sweep and glue / regulariser / refinement);
  infer+fold the same after `model.fold_batch_norm()` (BatchNorms folded into the convs);
  infer+graph folded, replayed from one CUDA graph (fova_warp.graphs.GraphedInference; ERP);
  train+graph a training step replayed from one CUDA graph (GraphedTrainStep, bfloat16
             autocast, capturable foreach AdamW; ERP);
  train+graph+fused  the same with the fused AdamW (one kernel per update; what
             `python -m fova_warp.train` uses on CUDA).
Each configuration runs on its own; an out-of-memory or other error is recorded in its row and
the next one goes on. Batch-1 rows of both kinds run first; configurations not started within
--budget-s (default 130 s, for a 150 s session slot; 0 for none) are marked skipped. Each row is
printed as it completes and one table at the end; JSON goes to $OUT/gpu_model.json (rewritten
after every row) when OUT is set. `--device cpu --sizes small --quick` is a smoke run of the same code paths on CPU.

The release (H200, 384x1024, two views): inference 25.3 ms float32 / 26.0 ms float16, 1.43 GiB;
a float16 training step at batch 1: 71 ms, 2.42 GiB.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import os
import statistics
import sys
import time
import traceback
from collections.abc import Callable

import torch

from fova_warp.graphs import GraphedInference, GraphedTrainStep
from fova_warp.losses import distance_loss
from fova_warp.models import FovaDepth, ModelConfig, model_preset
from fova_warp.ops.sweep import build_cost_volume, inverse_distances, reciprocal_tangent_distances
from fova_warp.release import KEY_SETS, release_config

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))
from factories import random_rotations  # noqa: E402  (the tests' factories)

SIZES = {"paper": ("paper-erp", "paper-cube"), "small": ("small", "small-cube")}


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda", help="cuda (default) or cpu for a smoke run")
    p.add_argument("--sizes", choices=sorted(SIZES), default="paper")
    p.add_argument("--kinds", nargs="+", choices=["erp", "cube"], default=["erp", "cube"])
    p.add_argument("--batches", nargs="+", type=int, default=[1, 2, 3, 4], help="training batch sizes")
    p.add_argument("--views", type=int, default=2)
    p.add_argument("--train-dtype", choices=["float16", "float32"], default="float16")
    p.add_argument("--iters", type=int, default=20, help="timed iterations per configuration")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="3 timed iterations, 1 warm-up")
    p.add_argument("--channels-last", action="store_true", help="Conv2d weights in channels_last (experiment)")
    p.add_argument("--channels-last-3d", action="store_true", help="Conv3d weights in channels_last_3d (experiment)")
    p.add_argument("--no-graphs", action="store_true", help="skip the CUDA-graph rows")
    p.add_argument(
        "--release",
        action="store_true",
        help="also time the erp_scannet release configuration (release-compatible mode) beside our preset",
    )
    p.add_argument("--no-train", action="store_true")
    p.add_argument("--no-infer", action="store_true")
    p.add_argument(
        "--budget-s", type=float, default=130.0, help="skip configurations started after this many seconds (0: none)"
    )
    return p.parse_args()


# ---------------------------------------------------------------------------------- timing


class Timer:
    """Median wall time of a callable: CUDA events on the GPU, perf_counter on the CPU."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.cuda = device.type == "cuda"

    def sync(self) -> None:
        if self.cuda:
            torch.cuda.synchronize()

    def __call__(self, fn: Callable[[], object], iters: int, warmup: int) -> list[float]:
        for _ in range(warmup):
            fn()
        self.sync()
        times = []
        for _ in range(iters):
            if self.cuda:
                start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                start.record()
                fn()
                end.record()
                end.synchronize()
                times.append(start.elapsed_time(end))
            else:
                t0 = time.perf_counter()
                fn()
                times.append((time.perf_counter() - t0) * 1e3)
        return times

    def measure(self, fn: Callable[[], object], args) -> dict:
        """A row's time and memory: median and min ms of `fn` over args.iters calls after
        args.warmup, and their peak memory, once a first untimed call has done what happens once
        (cuDNN autotuning, Warp module loads, optimiser state)."""
        fn()
        reset_peak(self.device)
        times = self(fn, args.iters, args.warmup)
        return {"ms": statistics.median(times), "min_ms": min(times), "peak_gib": peak_gib(self.device)}


def reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats(device)


def peak_gib(device: torch.device) -> float | None:
    return torch.cuda.max_memory_allocated(device) / 2**30 if device.type == "cuda" else None


def release(device: torch.device) -> None:
    gc.collect()
    if device.type == "cuda":
        torch.cuda.empty_cache()


# ---------------------------------------------------------------------------------- inputs


def random_inputs(cfg: ModelConfig, b: int, v: int, device: torch.device, gen: torch.Generator):
    """Images in [0, 1], all valid, poses with a random rotation and a unit baseline, GT in [0.5, 20]."""
    w = cfg.width
    img_shape = (b, v, 6, 3, w, w) if cfg.canonical == "cube" else (b, v, 3, cfg.height, w)
    images = torch.rand(img_shape, generator=gen)
    valid = torch.ones(img_shape[:-3] + img_shape[-2:], dtype=torch.bool)
    q = random_rotations(b * v, gen)
    poses = torch.eye(4, dtype=torch.float64).repeat(b, v, 1, 1)
    poses[:, :, :3, :3] = q.reshape(b, v, 3, 3)
    t = torch.randn(b, v, 3, generator=gen, dtype=torch.float64)
    poses[:, :, :3, 3] = t / t.norm(dim=-1, keepdim=True) * 0.5
    gt_shape = (b, 6, 1, w, w) if cfg.canonical == "cube" else (b, 1, cfg.height, w)
    gt = 0.5 + 19.5 * torch.rand(gt_shape, generator=gen)
    return images.to(device), valid.to(device), poses.float().to(device), gt.to(device)


def build(cfg: ModelConfig, device: torch.device, args: argparse.Namespace) -> FovaDepth:
    model = FovaDepth(cfg).to(device)
    # per module: Module.to(memory_format=) refuses a model holding both 4-D and 5-D weights; a
    # convolution whose weight is channels-last makes its output channels-last, so it spreads
    formats = {torch.nn.Conv2d: torch.channels_last} if args.channels_last else {}
    if args.channels_last_3d:
        formats[torch.nn.Conv3d] = torch.channels_last_3d
    for m in model.modules():
        for kind, memory_format in formats.items():
            if isinstance(m, kind):
                m.weight.data = m.weight.data.contiguous(memory_format=memory_format)
    return model


# ------------------------------------------------------------------------------ benchmarks


def sweep_ms(cfg: ModelConfig, b: int, v: int, dtype: torch.dtype, backward: bool, device, timer, args) -> float:
    """build_cost_volume alone at the model's feature shapes (channels-first, as the model feeds it)."""
    gen = torch.Generator().manual_seed(1)
    h, w = cfg.height // 4, cfg.width // 4
    shape = (b, 6, 128, w, w) if cfg.canonical == "cube" else (b, 128, h, w)
    ref = torch.randn(shape, generator=gen).to(device, dtype).requires_grad_(backward)
    src = torch.randn((b, v - 1, *shape[1:]), generator=gen).to(device, dtype).requires_grad_(backward)
    vshape = (b, v - 1, 6, w, w) if cfg.canonical == "cube" else (b, v - 1, h, w)
    src_valid = torch.ones(vshape, dtype=torch.bool, device=device)
    _, _, poses, _ = random_inputs(cfg, b, v, torch.device("cpu"), gen)
    pose = poses.double()
    src_from_ref = (torch.linalg.inv(pose[:, 1:]) @ pose[:, :1]).float().to(device)
    make = reciprocal_tangent_distances if cfg.sampling == "reciprocal_tangent" else inverse_distances
    d = make(cfg.d_min, cfg.d_max, cfg.num_hypotheses).to(device)

    def run() -> None:
        vol, _ = build_cost_volume(ref, src, src_from_ref, d, fusion=cfg.fusion, groups=cfg.groups, src_valid=src_valid)
        if backward:
            vol.backward(torch.ones_like(vol))
            ref.grad = src.grad = None

    if backward:
        return statistics.median(timer(run, args.iters, args.warmup))
    with torch.no_grad():
        return statistics.median(timer(run, args.iters, args.warmup))


def eager_train_step(model, opt, inputs: tuple, amp: bool) -> Callable[[], None]:
    """One eager training step on fixed inputs (images, valid, poses, gt): distance loss, in
    float16 autocast with loss scaling when `amp`, then the optimiser's step."""
    images, valid, poses, gt = inputs
    device = images.device
    scaler = torch.amp.GradScaler(device.type, enabled=amp)

    def step() -> None:
        with torch.autocast(device.type, dtype=torch.float16, enabled=amp):
            loss, _ = distance_loss(model(images, valid, poses), gt)
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()

    return step


def eager_infer(model, inputs: tuple, amp: bool) -> Callable[[], None]:
    """One inference forward on fixed inputs (images, valid, poses), without gradients, in float16
    autocast when `amp`."""
    images, valid, poses = inputs

    def infer() -> None:
        with torch.no_grad(), torch.autocast(images.device.type, dtype=torch.float16, enabled=amp):
            model(images, valid, poses)

    return infer


def bench_train(
    cfg: ModelConfig, b: int, device: torch.device, timer: Timer, args, graph: bool = False, fused: bool = False
) -> dict:
    gen = torch.Generator().manual_seed(0)
    amp = args.train_dtype == "float16" and device.type == "cuda"
    model = build(cfg, device, args).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4)
    images, valid, poses, gt = random_inputs(cfg, b, args.views, device, gen)
    step = eager_train_step(model, opt, (images, valid, poses, gt), amp)
    if graph:
        # fused: one kernel per update instead of foreach's dozen passes over the 37 M weights
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4, capturable=True, fused=fused)
        graphed = GraphedTrainStep(model, opt, images, valid, poses, gt, autocast_dtype=torch.bfloat16)
        step = functools.partial(graphed, images, valid, poses, gt)

    return timer.measure(step, args)


class StageTimer:
    """CUDA events around the model's sub-networks (forward hooks): per-stage ms of one call."""

    STAGES = ("features", "regulariser", "refinement")

    def __init__(self, model: FovaDepth) -> None:
        self.events: dict[str, list] = {}
        self.handles = []
        for name in self.STAGES:
            module = getattr(model, name)
            if module is None:
                continue
            self.handles.append(module.register_forward_pre_hook(self._pre(name)))
            self.handles.append(module.register_forward_hook(self._post(name)))

    def _pre(self, name: str):
        def hook(module, inputs):
            ev = torch.cuda.Event(enable_timing=True)
            ev.record()
            self.events.setdefault(name, []).append([ev, None])

        return hook

    def _post(self, name: str):
        def hook(module, inputs, output):
            ev = torch.cuda.Event(enable_timing=True)
            ev.record()
            self.events[name][-1][1] = ev

        return hook

    def collect(self) -> dict[str, float]:
        torch.cuda.synchronize()
        out = {name: sum(a.elapsed_time(b) for a, b in pairs) for name, pairs in self.events.items()}
        self.events = {}
        return out

    def remove(self) -> None:
        for h in self.handles:
            h.remove()


def bench_infer(
    cfg: ModelConfig, dtype: str, fold: bool, device: torch.device, timer: Timer, args, graph: bool = False
) -> dict:
    gen = torch.Generator().manual_seed(0)
    amp = dtype == "float16"
    if amp and device.type != "cuda":
        raise RuntimeError("float16 autocast inference is measured on CUDA only")
    model = build(cfg, device, args).eval()
    if fold:
        model.fold_batch_norm()
    images, valid, poses, _ = random_inputs(cfg, 1, args.views, device, gen)

    if graph:
        graphed = GraphedInference(model, images, valid, poses, autocast_dtype=torch.float16 if amp else None)
        infer = functools.partial(graphed, images, valid, poses)
    else:
        infer = eager_infer(model, (images, valid, poses), amp)
    row = timer.measure(infer, args)
    if device.type == "cuda" and not graph:  # hooks fire only while a graph is captured
        stages = StageTimer(model)
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        infer()
        end.record()
        per = stages.collect()
        stages.remove()
        per["sweep+glue"] = start.elapsed_time(end) - sum(per.values())
        row["stages_ms"] = per
    return row


def with_sweep(row: dict, cfg: ModelConfig, backward: bool, device, timer, args) -> dict:
    """Add the sweep's time alone at the row's shapes and dtype, and its share of the row's time."""
    if row["status"] != "ok":
        return row
    dtype = torch.float16 if row["dtype"] == "float16" else torch.float32
    sweep = guarded(
        lambda: {"ms": sweep_ms(cfg, row["batch"], args.views, dtype, backward, device, timer, args)}, device
    )
    if sweep["status"] == "ok":
        row["sweep_ms"] = sweep["ms"]
        row["sweep_share"] = sweep["ms"] / row["ms"]
    return row


def guarded(fn: Callable[[], dict], device: torch.device) -> dict:
    """Run one configuration; an OOM or any other error becomes the row's status."""
    try:
        return {"status": "ok", **fn()}
    except torch.OutOfMemoryError:
        return {"status": "OOM"}
    except Exception as exc:  # one broken configuration must not lose the table
        traceback.print_exc(file=sys.stderr)
        return {"status": f"error: {type(exc).__name__}: {str(exc)[:80]}"}
    finally:
        release(device)


# ------------------------------------------------------------------------------------ main


def fmt(x: float | None, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


COLUMNS = "kind        size        mode              B  dtype     ms       min ms   peak GiB  sweep ms  sweep %  status"


def table_line(r: dict) -> str:
    share = 100 * r["sweep_share"] if "sweep_share" in r else None
    return (
        f"{r['kind']:<11} {r['size']:<11} {r['mode']:<17} {r['batch']:<2} {r['dtype']:<8} "
        f"{fmt(r.get('ms')):>8} {fmt(r.get('min_ms')):>8} {fmt(r.get('peak_gib'), '.2f'):>9} "
        f"{fmt(r.get('sweep_ms'), '.2f'):>9} {fmt(share):>8}  {r['status']}"
    )


def plan(args, device: torch.device) -> list[tuple[ModelConfig, str, int, str]]:
    """(config, mode, batch, dtype) in priority order: batch-1 rows of both kinds before larger batches."""
    cfgs = [model_preset(n) for n in SIZES[args.sizes]]
    cfgs = [c for c in cfgs if c.canonical in args.kinds]
    if args.release:
        ours = next((c for c in cfgs if c.canonical == "erp"), None)
        if ours is not None:  # the release's ERP model at our preset's size, so the rows compare
            cfgs.insert(cfgs.index(ours) + 1, release_config(KEY_SETS["erp-2image"], ours.height, ours.width))
    infer_dtypes = ("float32", "float16") if device.type == "cuda" else ("float32",)
    train_dtype = args.train_dtype if device.type == "cuda" else "float32"
    first, later = [], []
    for cfg in cfgs:
        graphs = device.type == "cuda" and cfg.canonical == "erp" and not args.no_graphs
        if not args.no_infer:
            first += [(cfg, mode, 1, d) for d in infer_dtypes for mode in ("infer", "infer+fold")]
            first += [(cfg, "infer+graph", 1, d) for d in infer_dtypes if graphs]
        if not args.no_train:
            batches = sorted(args.batches)
            first += [(cfg, "train", b, train_dtype) for b in batches[:1]]
            graphed = ("train+graph", "train+graph+fused") if graphs else ()
            first += [(cfg, m, b, "bfloat16") for b in batches[:1] for m in graphed]
            later += [(cfg, "train", b, train_dtype) for b in batches[1:]]
            later += [(cfg, m, b, "bfloat16") for b in batches[1:] for m in graphed]
    return first + later


def write_json(header: dict, rows: list[dict], name: str = "gpu_model.json") -> None:
    """Rows so far into $OUT/name (when OUT is set), rewritten after every row."""
    out = os.environ.get("OUT")
    if out:
        with open(os.path.join(out, name), "w") as f:
            json.dump({"header": header, "rows": rows}, f, indent=1)


def open_run(name: str, args, columns: str, smoke: str, **settings) -> tuple[torch.device, Timer, dict] | None:
    """A GPU benchmark's start: its device (None, said why, where CUDA is missing; `smoke`: the
    options of a CPU smoke run), timer and header (card, versions, `settings`), printed with the
    table's columns."""
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(f"CUDA is not available: run on a GPU machine, or pass {smoke} for a smoke run.")
        return None
    torch.backends.cudnn.benchmark = True
    import warp

    header = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "torch": torch.__version__,
        "warp": warp.__version__,
        "views": args.views,
        **settings,
        "iters": args.iters,
    }
    print(f"{name}:", header, flush=True)
    print(columns, flush=True)
    return device, Timer(device), header


def run_name(header: dict) -> str:
    """The card and versions of a run, for its table's title."""
    return f"{header['device']} (torch {header['torch']}, warp {header['warp']})"


def print_table(title: str, columns: str, lines) -> None:
    """A benchmark's closing table: its title, columns and one line a row."""
    print(f"\n{title}")
    print(columns)
    print("-" * len(columns))
    for line in lines:
        print(line)


def main() -> int:
    args = parse_args()
    if args.quick:
        args.iters, args.warmup = 3, 1
    if not args.budget_s:
        args.budget_s = None
    opened = open_run(
        "gpu_model",
        args,
        COLUMNS,
        "--device cpu --sizes small",
        channels_last=args.channels_last,
        channels_last_3d=args.channels_last_3d,
    )
    if opened is None:
        return 2
    device, timer, header = opened
    started = time.monotonic()
    rows = []
    for cfg, mode, b, dtype in plan(args, device):
        size = f"6x{cfg.width}x{cfg.width}" if cfg.canonical == "cube" else f"{cfg.height}x{cfg.width}"
        kind = cfg.canonical + ("-release" if cfg.release_compat else "")
        row = {"kind": kind, "size": size, "D": cfg.num_hypotheses, "mode": mode, "batch": b, "dtype": dtype}
        if args.budget_s is not None and time.monotonic() - started > args.budget_s:
            row["status"] = "skipped (time budget)"
        elif mode.startswith("infer"):
            fold, graph = mode in ("infer+fold", "infer+graph"), mode == "infer+graph"
            run = functools.partial(bench_infer, cfg, dtype, fold, device, timer, args, graph)
            row.update(guarded(run, device))
            with_sweep(row, cfg, False, device, timer, args)
        else:
            graph, fused = mode.startswith("train+graph"), mode.endswith("+fused")
            run = functools.partial(bench_train, cfg, b, device, timer, args, graph, fused)
            row.update(guarded(run, device))
            with_sweep(row, cfg, True, device, timer, args)
        rows.append(row)
        print(table_line(row), flush=True)
        write_json(header, rows)  # a timeout still leaves what was measured

    title = f"FovaDepth on {run_name(header)}, {args.views} views, median of {args.iters}"
    print_table(f"{title} ({time.monotonic() - started:.0f} s)", COLUMNS, map(table_line, rows))
    for r in rows:
        if "stages_ms" in r:
            stages = ", ".join(f"{k} {v:.2f}" for k, v in r["stages_ms"].items())
            print(f"stages ms, {r['kind']} {r['mode']} {r['dtype']}: {stages}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
