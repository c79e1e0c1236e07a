"""The training loop library behind `python -m fova_warp.train`: `train()` (one run into a run
folder: config.yaml, checkpoints/, TensorBoard scalars under tb/), the deterministic data order
(`EpochOrder`), one step's "this rank's batch -> loss" pieces, the time-budget fitting and the
stop/interrupt exceptions. Under torchrun every process runs `train()` (DDP, `fova_warp.runtime`).
"""

from __future__ import annotations

import signal
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import torch
import torch.distributed as dist
import yaml
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from fova_warp.averaging import WeightAverage
from fova_warp.cameras import Cube, Equirect
from fova_warp.checkpoint import load_checkpoint, save_checkpoint
from fova_warp.data.folder import DatasetFileError
from fova_warp.data.registry import open_dataset
from fova_warp.data.sample import Batch, collate_samples
from fova_warp.evaluation import heldout_abs_rel
from fova_warp.losses import distance_loss
from fova_warp.models import build_model, inference_weights
from fova_warp.pipeline import CanonicalBatch, canonical_camera, to_canonical
from fova_warp.release import (
    convert_state_dict,
    detect_key_set,
    is_release_checkpoint,
    read_release_state_dict,
    release_config,
)
from fova_warp.run_config import RESUMABLE_KEYS, RunConfig, to_dict
from fova_warp.runtime import autocast_dtype, barrier, init_distributed, pick_device
from fova_warp.schema import ConfigError


class TrainingStopped(RuntimeError):
    """Training cannot go on (e.g. a non-finite loss); the last good checkpoint is kept."""


class TrainingInterrupted(TrainingStopped):
    """SIGINT/SIGTERM: a checkpoint was written; the caller stops too (no evaluation, no next run)."""


# ------------------------------------------------------------------------------ time budget


# Steps after the start (or resume): the rate is timed from _RATE_FROM (after warm-up); the step
# count is fitted to train.max_minutes at _PLAN_AT, 2x, 4x, ... as long as the first learning-rate
# milestone is still ahead (the early steps can be slower than the later ones).
_RATE_FROM, _PLAN_AT = 3, 13


def _is_plan_point(done: int) -> bool:
    q, r = divmod(done, _PLAN_AT)
    return r == 0 and q > 0 and q & (q - 1) == 0


def _milestones(cfg: RunConfig, total: int) -> list[int]:
    return sorted({max(1, int(round(m * total))) for m in cfg.optim.milestones})


def _min_steps(cfg: RunConfig) -> int:
    """The fewest steps a budgeted run trains: train.min_steps, capped by train.steps (0: none)."""
    return min(cfg.train.min_steps or 0, cfg.train.steps)


def _fit_budget(
    cfg: RunConfig, step: int, rate_from: tuple[int, float], started: float, world: int, device: torch.device
) -> tuple[int, int, float]:
    """`(planned, fits, minutes)`: the steps to train, the steps that fit train.max_minutes at the
    rate measured since `rate_from`, and the minutes the plan takes at that rate.

    A run cut by the clock before its learning-rate milestones never anneals, so the schedule is
    fitted to the budget instead (rank 0 decides for every process): at most `train.steps`, and
    at least `train.min_steps`, which a slow machine then takes longer than the budget to train.
    """
    now = time.monotonic()
    rate = (step - rate_from[0]) / max(now - rate_from[1], 1e-9)
    remaining = 60.0 * cfg.train.max_minutes - (now - started)
    fits = min(cfg.train.steps, step + max(1, int(0.97 * remaining * rate)))
    planned = max(fits, _min_steps(cfg))
    plan = torch.tensor([planned, fits], device=device)
    if world > 1:
        dist.broadcast(plan, src=0)
    planned, fits = (int(n) for n in plan)
    return planned, fits, ((now - started) + (planned - step) / max(rate, 1e-9)) / 60.0


# ------------------------------------------------------------------------------ data order


class EpochOrder:
    """Deterministic sample order: epoch e is a permutation seeded by (seed, e).

    The position (epoch, batch index) is all a resumed run needs to continue on the very batch
    the interrupted run would have taken next. Each rank takes its slice of every global batch.
    """

    def __init__(self, size: int, batch_size: int, seed: int, rank: int = 0, world: int = 1) -> None:
        if size < batch_size:
            raise ConfigError(f"train.batch_size={batch_size} is larger than the training set ({size} samples)")
        if batch_size % world:
            raise ConfigError(f"train.batch_size={batch_size} must be divisible by the {world} processes")
        self.size, self.batch_size, self.seed, self.rank, self.world = size, batch_size, seed, rank, world
        self.per_epoch = size // batch_size

    def indices(self, epoch: int, index: int) -> list[int]:
        gen = torch.Generator().manual_seed(self.seed * 100_003 + epoch)
        perm = torch.randperm(self.size, generator=gen)
        start = index * self.batch_size
        chunk = perm[start : start + self.batch_size]
        per_rank = self.batch_size // self.world
        return chunk[self.rank * per_rank : (self.rank + 1) * per_rank].tolist()

    def position(self, step: int) -> tuple[int, int]:
        return divmod(step, self.per_epoch)


def _jitter(batch: Batch, amount: float, gen: torch.Generator) -> Batch:
    """Brightness/contrast/saturation jitter shared by all views of a sample (the release's ColorJitterBatch)."""
    if amount <= 0:
        return batch
    b = batch.images.shape[0]
    factors = 1.0 + (torch.rand(b, 3, generator=gen) * 2.0 - 1.0) * amount
    img = batch.images * factors[:, 0].view(b, 1, 1, 1, 1)
    mean = img.mean(dim=(-1, -2, -3), keepdim=True)
    img = (img - mean) * factors[:, 1].view(b, 1, 1, 1, 1) + mean
    grey = img.mean(dim=-3, keepdim=True)
    img = (img - grey) * factors[:, 2].view(b, 1, 1, 1, 1) + grey
    return replace(batch, images=img.clamp(0.0, 1.0))


# ------------------------------------------------------------------------------ one step


def rank_batch(
    dataset: torch.utils.data.Dataset,
    order: EpochOrder,
    step: int,
    cfg: RunConfig,
    camera: Equirect | Cube,
    generator: torch.Generator,
    device: torch.device,
    dtype: torch.dtype | None = None,
) -> CanonicalBatch:
    """This process's share of global batch `step`: its `order` slice, colour-jittered and warped
    into the canonical `camera` (with ERA when `cfg.train.era`), on `device`. `dtype` casts the
    floating tensors (float64 lets a test compare gradients to float64 rounding)."""
    epoch, index = order.position(step)
    batch = collate_samples([dataset[i] for i in order.indices(epoch, index)])
    batch = _jitter(batch, cfg.data.color_jitter, generator)
    canon = to_canonical(
        batch,
        camera,
        era=cfg.train.era,
        era_shared=cfg.train.era_shared,
        generator=generator,
        normalise=cfg.train.normalise_baseline,
        device=device,
    )
    if dtype is None:
        return canon
    cast = {k: getattr(canon, k) for k in ("images", "canon_to_world", "gt")}
    return replace(canon, **{k: None if t is None else t.to(dtype) for k, t in cast.items()})


def distribute(model: torch.nn.Module, device: torch.device, local_rank: int, world: int) -> torch.nn.Module:
    """`model` wrapped in DistributedDataParallel for a `world`-process run (itself for one): the
    backward pass all-reduces the gradients to their mean over the processes."""
    if world <= 1:
        return model
    # find_unused_parameters: a model variant may leave some parameters out of a step
    return torch.nn.parallel.DistributedDataParallel(
        model, device_ids=[local_rank] if device.type == "cuda" else None, find_unused_parameters=True
    )


def step_loss(
    net: torch.nn.Module,
    canon: CanonicalBatch,
    *,
    freeze_bn: bool,
    amp_dtype: torch.dtype | None,
    crop: bool = False,
    hypothesis_ce: float = 0.0,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The training forward of one batch and its loss `(loss, parts)` (`distance_loss`).

    `net` runs in training mode, its batch-norm layers in eval mode under `freeze_bn`, inside
    autocast to `amp_dtype` (None: the inputs' dtype), on footprint windows with `crop`
    (`FovaDepth.forward`), with a `hypothesis_ce`-weighted cross-entropy on the volume. The caller
    runs the backward pass.
    """
    net.train()
    if freeze_bn:
        for m in net.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()
    device_type = canon.images.device.type
    with torch.autocast(device_type, dtype=amp_dtype or torch.float32, enabled=amp_dtype is not None):
        kwargs = {"crop": True} if crop else {}
        if hypothesis_ce:
            kwargs["logits"] = True
        out = net(canon.images, canon.valid, canon.canon_to_world, **kwargs)
        return distance_loss(out, canon.gt, hypothesis_ce=hypothesis_ce)


# ------------------------------------------------------------------------------ the loop


class _StopFlag:
    """SIGINT/SIGTERM ask the loop to checkpoint and leave after the current step; a second SIGINT aborts."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._old: dict[int, object] = {}

    def __enter__(self) -> _StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: object) -> None:
        if self.signal is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signal = signum

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def _rng_state(era_gen: torch.Generator) -> dict[str, torch.Tensor]:
    state = {"torch": torch.get_rng_state(), "era": era_gen.get_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def recovery_hint(cfg: RunConfig, last_path: Path, run_dir: Path, history: Sequence[dict] = ()) -> str:
    """What a stopped run keeps and the command that continues it with a lower learning rate
    (a new run when no good checkpoint was written yet): the rate a resume raised it from, if one
    did (`history`), else a tenth of this one."""
    earlier = [h["old"] for h in history if h["key"] == "optim.lr" and h["old"] is not None and h["old"] < cfg.optim.lr]
    lower = f"optim.lr={earlier[-1] if earlier else cfg.optim.lr / 10:g}"
    if last_path.is_file():
        return (
            f"the last good checkpoint {last_path} is kept; continue it with a lower learning rate: "
            f"python -m fova_warp.train --resume {run_dir} --set {lower}"
        )
    return f"no good checkpoint was written; start a new run with a lower learning rate (--set {lower})"


def _stop_if_non_finite(loss, grad_norm, step: int, hint: Callable[[], str], bar) -> None:
    """Raise TrainingStopped for a non-finite loss or gradient norm (either may be None: not checked)."""
    if loss is not None and not torch.isfinite(loss):
        bar.close()
        raise TrainingStopped(f"loss became non-finite ({loss.item()}) at step {step}; {hint()}")
    if grad_norm is not None and not torch.isfinite(grad_norm):
        bar.close()
        raise TrainingStopped(f"gradients became non-finite at step {step}; {hint()}")


# A checkpoint is kept only while every parameter stays within this factor of the initial
# weights' largest magnitude (and at least of 1): a diverging step (too high a learning rate) can
# leave finite but huge weights whose next loss is the first non-finite one, and such weights must
# never replace the last good checkpoint. Healthy training moves weights by far less.
_WEIGHT_GROWTH = 1e4


def weight_bound(model: torch.nn.Module) -> float:
    """The largest |parameter| a kept checkpoint may hold, from `model`'s initial weights."""
    largest = max((float(p.detach().abs().max()) for p in model.parameters() if p.numel()), default=0.0)
    return _WEIGHT_GROWTH * max(1.0, largest)


def weights_problem(model: torch.nn.Module, bound: float) -> str | None:
    """Why `model`'s state must not be checkpointed (non-finite values, a parameter above
    `bound`), or None when it is sane."""
    # one device-to-host read per question, not one per tensor (NaN and inf survive amax)
    floats = {k: t for k, t in model.state_dict().items() if t.is_floating_point() and t.numel()}
    if floats and not bool(torch.isfinite(torch.stack([t.abs().amax().float() for t in floats.values()])).all()):
        name = next(k for k, t in floats.items() if not bool(torch.isfinite(t).all()))
        return f"{name} holds non-finite values"
    params = [p.detach().abs().amax().float() for p in model.parameters() if p.numel()]
    largest = float(torch.stack(params).max()) if params else 0.0
    if largest > bound:
        return f"max |param| is {largest:.3g}, above {bound:.3g} ({_WEIGHT_GROWTH:g}x the initial weights' largest)"
    return None


def _config_changes(saved: dict, cfg: RunConfig, step: int) -> list[dict]:
    """The `RESUMABLE_KEYS` a resumed run changes, as checkpoint history entries."""
    now = to_dict(cfg)
    changes = []
    for key in RESUMABLE_KEYS:
        part, name = key.split(".")
        old, new = saved.get(part, {}).get(name), now[part][name]
        if old != new:
            changes.append({"step": step, "key": key, "old": old, "new": new})
    return changes


def _set_lr(opt: torch.optim.Optimizer, sched: torch.optim.lr_scheduler.MultiStepLR, lr: float) -> None:
    """A resumed run's new base learning rate, decayed by the milestones already passed."""
    passed = sum(n for m, n in sched.milestones.items() if m <= sched.last_epoch)
    for group in opt.param_groups:
        group["initial_lr"] = lr
        group["lr"] = lr * sched.gamma**passed
    sched.base_lrs = [lr] * len(opt.param_groups)
    sched._last_lr = [group["lr"] for group in opt.param_groups]


def _plain_lr(state: dict) -> dict:
    """An optimiser state_dict with float learning rates (a CUDA-graph run keeps them as tensors),
    so that any run, graphed or not, resumes from it."""
    for group in state["param_groups"]:
        if isinstance(group.get("lr"), torch.Tensor):
            group["lr"] = float(group["lr"])
    return state


def _adamw_flags(device: torch.device, graphs: bool) -> dict:
    """How AdamW runs here: fused (one kernel per update) on CUDA; on CPU foreach, one multi-tensor
    pass per update instead of a loop over the tensors; capturable under CUDA graphs."""
    fused = device.type == "cuda"
    return {"fused": fused, "foreach": not fused, "capturable": graphs}


def _set_adamw_flags(opt: torch.optim.Optimizer, flags: dict, device: torch.device) -> None:
    """After loading a state_dict saved by another kind of run (CPU or CUDA, with or without
    CUDA graphs): this run's flags win. AdamW keeps its step counters on the device when fused or
    capturable, on the CPU otherwise."""
    for group in opt.param_groups:
        group.update(flags)
    on_device = flags["fused"] or flags["capturable"]
    for state in opt.state.values():
        if isinstance(state.get("step"), torch.Tensor):
            state["step"] = state["step"].to(device if on_device else "cpu", torch.float32)


def make_run_dir(cfg: RunConfig) -> Path:
    """A new folder `<runs_dir>/<name>-<time>` (numbered when that exists already)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_dir = Path(cfg.runs_dir) / f"{cfg.name}-{stamp}"
    n = 1
    while run_dir.exists():
        n += 1
        run_dir = Path(cfg.runs_dir) / f"{cfg.name}-{stamp}-{n}"
    return run_dir


_WEIGHT_FREE_FIELDS = ("height", "width", "resnet_weights", "estimate")  # may differ: the weights do not depend on them


def load_initial_weights(model: torch.nn.Module, source: str | Path) -> None:
    """The weights of checkpoint `source` (ours, or an authors' release .ckpt; of ours, its weight
    average where it keeps one) into `model`, whose config must equal the file's but for the
    fields the weights do not depend on (`_WEIGHT_FREE_FIELDS`: the canonical size, the estimate);
    ConfigError listing the differing fields (`model.FIELD: run VALUE, file VALUE`) otherwise."""
    if is_release_checkpoint(source):
        state = read_release_state_dict(source)
        key_set = detect_key_set(list(state))
        theirs = release_config(key_set, model.config.height, model.config.width).to_dict()
    else:
        saved = load_checkpoint(source)
        theirs = dict(saved["model_config"])
    ours = model.config.to_dict()
    differ = [k for k in ours if k not in _WEIGHT_FREE_FIELDS and ours[k] != theirs.get(k)]
    if differ:
        listed = "; ".join(f"model.{k}: run {ours[k]!r}, file {theirs.get(k)!r}" for k in differ)
        raise ConfigError(f"--init-from {source}: the run's model differs from the file's: {listed}")
    if is_release_checkpoint(source):
        model.load_state_dict(convert_state_dict(state, model, key_set))
    else:
        model.load_state_dict(inference_weights(saved))


def train(
    cfg: RunConfig,
    run_dir: Path,
    *,
    resume: bool = False,
    progress: bool = True,
    init_from: str | Path | None = None,
) -> Path:
    """Train `cfg` into `run_dir` (resuming from `run_dir/checkpoints/last.pt` if `resume`).

    `init_from` starts a new run from the weights of a checkpoint (ours or a release .ckpt) with a
    fresh optimiser (`load_initial_weights`).

    Returns the path of the final checkpoint. Raises `TrainingStopped` on a non-finite loss or
    gradient, or weights that are no longer sane (`weights_problem`), leaving the last good
    checkpoint in place; its message names the resume command that lowers `optim.lr`. A resume
    may change `RESUMABLE_KEYS` (a new `optim.lr` replaces the schedule's base rate); each change
    is appended to the checkpoint's `history` as `{step, key, old, new}`.
    """
    rank, world, local_rank = init_distributed()
    device = pick_device(cfg.train.device, local_rank)
    graphs = cfg.train.cuda_graphs
    if graphs and (device.type != "cuda" or world > 1 or cfg.model.canonical != "erp" or cfg.train.freeze_bn):
        raise ConfigError(
            "train.cuda_graphs needs one CUDA device, an ERP model (model.canonical: erp) and "
            f"train.freeze_bn false; got device {device}, {world} process(es), canonical {cfg.model.canonical!r}"
        )
    m = cfg.model
    if cfg.train.crop and (graphs or m.canonical != "erp" or m.architecture != "fova" or m.release_compat):
        raise ConfigError(
            "train.crop needs a FovaDepth ERP model (model.architecture: fova, model.canonical: erp, "
            "model.release_compat: false) without train.cuda_graphs (a window's size changes from step "
            f"to step); got {m.architecture!r}, {m.canonical!r}, release_compat {m.release_compat}, "
            f"cuda_graphs {graphs}: set train.crop=false"
        )
    if cfg.train.hypothesis_ce and m.architecture != "fova":
        raise ConfigError(
            f"train.hypothesis_ce={cfg.train.hypothesis_ce:g} needs a FovaDepth model (model.architecture: fova), "
            f"whose training forward returns its volume's logits; got {m.architecture!r}: set train.hypothesis_ce=0"
        )
    ckpt_dir = run_dir / "checkpoints"

    torch.manual_seed(cfg.train.seed)
    try:
        dataset = open_dataset(cfg.data.train, cfg.data, split="train", rank=rank, world=world)
    except (ConfigError, DatasetFileError):
        raise
    except ValueError as exc:  # e.g. data.num_views above the folder's group size
        raise ConfigError(f"data.train={cfg.data.train!r}: {exc}") from exc
    order = EpochOrder(len(dataset), cfg.train.batch_size, cfg.train.seed, rank, world)
    sized = cfg.training_model()  # training may warp into a coarser canonical than the model is read at
    camera = canonical_camera(sized.canonical, sized.height, sized.width)

    model = build_model(cfg.model)
    if init_from is not None and not resume:
        load_initial_weights(model, init_from)
    model = model.to(device)
    bound = weight_bound(model)
    adamw = _adamw_flags(device, graphs)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay, **adamw)
    total = cfg.train.steps  # re-fitted to train.max_minutes early in the run (_fit_budget), at most this
    sched = torch.optim.lr_scheduler.MultiStepLR(opt, milestones=_milestones(cfg, total), gamma=cfg.optim.gamma)
    amp_dtype = None if graphs else autocast_dtype(cfg.train.amp, device)  # graphs: bfloat16, no scaler
    use_scaler = amp_dtype == torch.float16  # bfloat16 has float32's range: no loss scaling
    scaler = torch.amp.GradScaler("cuda", enabled=use_scaler)
    era_gen = torch.Generator().manual_seed(cfg.train.seed * 7919 + rank)

    # The learning curve: the mean training loss of every log interval, and the AbsRel of a few
    # samples of the first test set at every checkpoint (opened, and built, before the clock starts).
    heldout = None
    curve: dict = {"loss": [], "heldout": [], "heldout_set": cfg.data.test[0] if cfg.data.test else None}
    if rank == 0 and cfg.eval.curve_samples > 0 and cfg.data.test and not graphs:
        heldout = open_dataset(cfg.data.test[0], cfg.data, split="test")
    step = 0
    seconds_before = 0.0  # training-loop time of the segments before a resume
    fit_budget = cfg.train.max_minutes is not None
    history: list[dict] = []
    if resume:
        state = load_checkpoint(ckpt_dir / "last.pt", map_location="cpu")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        _set_adamw_flags(opt, adamw, device)
        sched.load_state_dict(state["scheduler"])
        scaler.load_state_dict(state["scaler"])
        torch.set_rng_state(state["rng"]["torch"])
        era_gen.set_state(state["rng"]["era"])
        if "cuda" in state["rng"] and torch.cuda.is_available():
            torch.cuda.set_rng_state(state["rng"]["cuda"])
        step = int(state["step"])
        seconds_before = float(state.get("train_seconds", 0.0))
        if state.get("planned_steps") is not None:  # the interrupted run had fitted its budget:
            total = min(int(state["planned_steps"]), total)  # keep its plan and its moved milestones
            fit_budget = False
        changes = _config_changes(state.get("run_config", {}), cfg, step)
        replanned = [c["key"] for c in changes if c["key"].startswith("train.")]
        if replanned and state.get("planned_steps") is not None:
            raise ConfigError(
                f"{', '.join(replanned)}: this run fitted its schedule to train.max_minutes "
                f"({state['planned_steps']} steps) and a resume keeps that plan; start a new run for another length"
            )
        if any(c["key"] == "optim.lr" for c in changes):
            _set_lr(opt, sched, cfg.optim.lr)
        history = [*state.get("history", []), *changes]
        curve = state.get("curve", curve)
    # built from the weights the run continues from; a run that kept no average starts one there
    average = WeightAverage(model, cfg.train.ema) if cfg.train.ema is not None else None
    if average is not None and resume and "ema" in state:
        average.load_state_dict(state["ema"])
    # the run folder appears only once the run can start: a failed start leaves nothing behind
    if rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    net = distribute(model, device, local_rank, world)

    def checkpoint(path_step: int) -> Path:
        path = ckpt_dir / "last.pt"
        # every rank checks (DDP keeps their weights equal), so all stop together before the barrier
        problem = weights_problem(model, bound)
        if problem is not None:
            bar.close()
            raise TrainingStopped(
                f"the weights after step {path_step} are not sane ({problem}), so no checkpoint was "
                f"written for them; {hint()}"
            )
        if heldout is not None and (not curve["heldout"] or curve["heldout"][-1][0] != path_step):
            value = heldout_abs_rel(
                model if average is None else average.average,
                heldout,
                cfg.eval.curve_samples,
                normalise=cfg.train.normalise_baseline,
                clamp=cfg.eval.clamp,
            )
            curve["heldout"].append([path_step, value])
            if writer is not None:
                writer.add_scalar("heldout/abs_rel", value, path_step)
        if rank == 0:
            save_checkpoint(
                {
                    "run_config": to_dict(cfg),
                    "model_config": to_dict(cfg.model),
                    "model": model.state_dict(),
                    **({} if average is None else {"ema": average.state_dict()}),
                    "optimizer": _plain_lr(opt.state_dict()),
                    "scheduler": sched.state_dict(),
                    "scaler": scaler.state_dict(),
                    "rng": _rng_state(era_gen),
                    "step": path_step,
                    "planned_steps": total if total != cfg.train.steps else None,
                    "train_seconds": seconds_before + time.monotonic() - started,  # every segment's loop
                    "history": history,  # the keys a resume changed: [{step, key, old, new}, ...]
                    "curve": curve,
                },
                path,
            )
        barrier(world)
        return path

    writer = SummaryWriter(str(run_dir / "tb")) if rank == 0 else None
    bar = tqdm(total=total, initial=step, desc="train", unit="step", disable=not progress or rank != 0)
    started = time.monotonic()
    first_step = step
    last_path = ckpt_dir / "last.pt"
    hint = lambda: recovery_hint(cfg, last_path, run_dir, history)  # noqa: E731
    graphed = None
    rate_from: tuple[int, float] | None = None
    interval: list[float] = []  # the losses since the curve's last point
    try:
        with _StopFlag() as stop:
            while step < total:
                canon = rank_batch(dataset, order, step, cfg, camera, era_gen, device)
                if graphs:
                    if graphed is None:
                        from fova_warp.graphs import GraphedTrainStep

                        graphed = GraphedTrainStep(
                            model,
                            opt,
                            canon.images,
                            canon.valid,
                            canon.canon_to_world,
                            canon.gt,
                            autocast_dtype=torch.bfloat16 if cfg.train.amp else None,
                            grad_clip=cfg.optim.grad_clip,
                            hypothesis_ce=cfg.train.hypothesis_ce,
                        )
                    # the step (update included) has run when the loss is seen: a non-finite one
                    # stops the run before the next checkpoint, so the last good one is kept
                    loss, parts, grad_norm = graphed(canon.images, canon.valid, canon.canon_to_world, canon.gt)
                    _stop_if_non_finite(loss, grad_norm, step, hint, bar)
                else:
                    loss, parts = step_loss(
                        net,
                        canon,
                        freeze_bn=cfg.train.freeze_bn,
                        amp_dtype=amp_dtype,
                        crop=cfg.train.crop,
                        hypothesis_ce=cfg.train.hypothesis_ce,
                    )
                    _stop_if_non_finite(loss, None, step, hint, bar)
                    opt.zero_grad(set_to_none=True)
                    scaler.scale(loss).backward()
                    scaler.unscale_(opt)
                    grads = [p.grad for p in model.parameters() if p.grad is not None]
                    grad_norm = torch.nn.utils.get_total_norm(grads)
                    if cfg.optim.grad_clip is not None:
                        torch.nn.utils.clip_grads_with_norm_(model.parameters(), cfg.optim.grad_clip, grad_norm)
                    if not use_scaler:  # the scaler skips steps with non-finite gradients itself
                        _stop_if_non_finite(None, grad_norm, step, hint, bar)
                    scaler.step(opt)
                    scaler.update()
                if average is not None:
                    average.update(model)
                sched.step()
                step += 1
                bar.update(1)
                loss_value = loss.item()
                bar.set_postfix(loss=f"{loss_value:.4f}")
                interval.append(loss_value)
                if step % cfg.train.log_every == 0 or step == total:
                    curve["loss"].append([step, sum(interval) / len(interval)])
                    interval = []
                if writer is not None and (step % cfg.train.log_every == 0 or step == 1):
                    elapsed = time.monotonic() - started
                    scalars = {"train/loss": loss_value, "train/lr": sched.get_last_lr()[0]}
                    scalars["train/steps_per_s"] = (step - first_step) / max(elapsed, 1e-9)
                    if device.type == "cuda":
                        scalars["train/peak_mem_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
                    scalars.update({f"train/{k}": float(v) for k, v in parts.items()})
                    for tag, value in scalars.items():
                        writer.add_scalar(tag, value, step)
                out_of_time = (
                    cfg.train.max_minutes is not None
                    and time.monotonic() - started > 60.0 * cfg.train.max_minutes
                    and step >= _min_steps(cfg)
                )
                if world > 1 and cfg.train.max_minutes is not None:  # every rank stops on the same step
                    flag = torch.tensor([float(out_of_time)], device=device)
                    dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                    out_of_time = bool(flag.item())
                done = step - first_step
                if fit_budget and done == _RATE_FROM:
                    rate_from = (step, time.monotonic())
                # re-fit while no milestone has fired (a slow start must not lock in a short plan)
                if rate_from is not None and _is_plan_point(done) and step < min(sched.milestones, default=total):
                    new_total, fits, minutes = _fit_budget(cfg, step, rate_from, started, world, device)
                    if new_total != total:
                        total = new_total
                        # a milestone already passed would never fire: it moves to the next step
                        sched.milestones = Counter(max(m, step + 1) for m in _milestones(cfg, total))
                        bar.total = total
                        if rank == 0:
                            budget = f"train.max_minutes={cfg.train.max_minutes:g}: {fits} of {cfg.train.steps} steps"
                            if fits < total:
                                budget = (
                                    f"{budget} fit at this machine's rate, fewer than "
                                    f"train.min_steps={cfg.train.min_steps}, the steps this configuration needs "
                                    f"to learn: training takes {total} steps, about {minutes:.1f} minutes at this rate"
                                )
                            else:
                                budget += " fit at this machine's rate"
                            bar.write(f"{budget}; learning-rate milestones moved to {sorted(sched.milestones)}")
                if step % cfg.train.checkpoint_every == 0 or step == total or stop.signal or out_of_time:
                    last_path = checkpoint(step)
                if stop.signal is not None:
                    name = signal.Signals(stop.signal).name
                    raise TrainingInterrupted(
                        f"{name}: checkpoint at step {step} in {last_path}; resume with --resume {run_dir}"
                    )
                if out_of_time:
                    print(f"train.max_minutes reached at step {step}; checkpoint {last_path}")
                    break
    finally:  # a stopped run keeps its curves too
        bar.close()
        if writer is not None:
            writer.close()
    return last_path
