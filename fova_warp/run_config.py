"""The run configuration of `python -m fova_warp.train` / `evaluate`: one frozen dataclass per part.

A run config is composed from a model/training preset (`small`, `paper-erp`, `paper-cube`, ...),
an optional dataset preset (`synthetic`, `scannet`, `ddad`, `matterport360`, `kitti360`), an
optional `--config FILE`, and `--set key.path=value` overrides, applied in that order.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from fova_warp.data.presets import PRESETS
from fova_warp.models.config import STRIDE, ModelConfig
from fova_warp.schema import ConfigError, from_dict, merge, parse_override, read_yaml, to_dict


def _positive(key: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{key} must be finite and > 0, got {value}")


def _at_least(key: str, value: int, low: int) -> None:
    if value < low:
        raise ValueError(f"{key} must be >= {low}, got {value}")


@dataclass(frozen=True)
class DataConfig:
    train: str = "synthetic:indoor-pinhole-train"
    """Training set as `kind:where` (synthetic:PRESET, folder:PATH, scannet:ROOT, ddad:ROOT, ...)."""
    test: tuple[str, ...] = ("synthetic:erp-test", "synthetic:fisheye-test")
    """Zero-shot evaluation sets, same `kind:where` form."""
    cache: str = "data_cache"
    """Folder where synthetic presets are built (and reused when already complete)."""
    num_views: int = 2
    """Views per sample (reference + sources) taken from each dataset group."""
    train_size: int | None = None
    """Override the synthetic training preset's number of samples (None keeps the preset's)."""
    test_size: int | None = None
    """Override the synthetic test presets' number of samples."""
    workers: int = 0
    """DataLoader worker processes (0 loads in the training process)."""
    color_jitter: float = 0.2
    """Brightness/contrast/saturation jitter range shared by the views of a sample (0 disables)."""

    def __post_init__(self) -> None:
        if self.num_views < 2:
            raise ValueError(f"num_views must be >= 2 (a reference and a source), got {self.num_views}")
        _at_least("workers", self.workers, 0)
        for key in ("train_size", "test_size"):
            if getattr(self, key) is not None:
                _at_least(key, getattr(self, key), 1)
        if not 0 <= self.color_jitter < 1:
            raise ValueError(f"color_jitter must be in [0, 1), got {self.color_jitter}")
        for key, spec in [("train", self.train), *((f"test[{i}]", s) for i, s in enumerate(self.test))]:
            self._check_spec(key, spec)

    def _check_spec(self, key: str, spec: str) -> None:
        """A `kind:where` spec; a synthetic one must name a preset with at least `num_views` views
        (what else a dataset holds is only known once it is opened)."""
        kind, sep, where = spec.partition(":")
        if not sep or not where:
            raise ValueError(f"{key} must look like kind:where (synthetic:PRESET, folder:PATH, ...), got {spec!r}")
        if kind != "synthetic":
            return
        if where not in PRESETS:
            raise ValueError(f"{key}: unknown synthetic preset {where!r}; valid presets: {', '.join(sorted(PRESETS))}")
        if PRESETS[where].num_views < self.num_views:
            raise ValueError(
                f"num_views={self.num_views} but {key} {spec!r} has {PRESETS[where].num_views} views per sample"
            )


@dataclass(frozen=True)
class OptimConfig:
    lr: float = 1e-4
    """AdamW learning rate."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    milestones: tuple[float, ...] = (0.2, 0.4)
    """Learning-rate drops, as fractions of `train.steps` (or of the steps that fit
    `train.max_minutes`; the release drops at epochs 20, 40 of 100)."""
    gamma: float = 0.5
    """Learning-rate factor at each milestone."""
    grad_clip: float | None = None
    """Clip the gradient norm to this value (None: no clipping)."""

    def __post_init__(self) -> None:
        _positive("lr", self.lr)
        _positive("gamma", self.gamma)
        if self.grad_clip is not None:
            _positive("grad_clip", self.grad_clip)
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            raise ValueError(f"weight_decay must be finite and >= 0, got {self.weight_decay}")
        for i, m in enumerate(self.milestones):
            if not 0 < m <= 1:
                raise ValueError(f"milestones[{i}] must be a fraction of the steps in (0, 1], got {m}")


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 1000
    """Optimiser steps."""
    batch_size: int = 2
    """Samples per step, summed over all processes."""
    era: bool = True
    """Extrinsic rotation augmentation: one Haar-random rotation per view."""
    era_shared: bool = False
    """ERA with one Haar-random rotation per sample, applied to every view relative to its own
    camera (the rig turned as a whole) instead of one per view: the views keep the relative
    orientation they have at test time, so matching needs no features invariant to in-plane
    rotation, while the canonical regions are still spanned. The authors' ERA is the default
    (False); without `era` this has no effect."""
    normalise_baseline: bool = True
    """Divide translations and distances by the reference-to-source baseline."""
    canonical_scale: float = 1.0
    """The canonical frame the training batches are warped into, as a fraction of the model's
    `model.height` x `model.width` (rounded to multiples of the model's stride, the aspect kept),
    which evaluation, prediction and the learning curve keep. The networks are fully convolutional
    and the sweep's geometry is exact at any size, so a model may train coarser than it is read."""
    crop: bool = False
    """Train an ERP FovaDepth on windows around each view's footprint (`fova_warp.models.crop`):
    the feature net and regulariser skip the empty part of the sphere; evaluation sees the whole
    frame."""
    amp: bool = True
    """Mixed precision: float16 autocast (with loss scaling) on CUDA; bfloat16 autocast on a CPU
    with native bfloat16 (AMX or AVX512-BF16), float32 on other CPUs."""
    freeze_bn: bool = False
    """Keep batch-norm layers in eval mode (used to compare DDP with one process exactly)."""
    seed: int = 0
    """Seed of the data order, ERA rotations, colour jitter and initial weights."""
    log_every: int = 10
    """Steps between TensorBoard scalars."""
    checkpoint_every: int = 200
    """Steps between checkpoints (one is always written at the end and on SIGINT/SIGTERM)."""
    max_minutes: float | None = None
    """A wall-time budget: early in the run the step count is set to what fits it at the
    measured rate (never above `steps`) and the learning-rate milestones move with it; training
    stops with a checkpoint at that count, or when the time is up. A resumed run keeps the plan
    of the run it continues (the clock restarts with it)."""
    hypothesis_ce: float = 0.0
    """Weight of a cross-entropy term on the coarse probability volume toward the two hypotheses
    that bracket the ground truth (`fova_warp.losses.hypothesis_cross_entropy`), beside the paper's
    log-L1; FovaDepth models only. 0: the paper's loss alone."""
    min_steps: int | None = None
    """With `max_minutes`: the fewest steps the budget may be fitted to (at most `steps`). A
    machine too slow to fit them in `max_minutes` trains this many instead, says so when it plans
    (with the minutes that takes at its rate), and the clock stops it no earlier. None: the budget
    alone decides."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """'auto' (CUDA when present), 'cpu' or 'cuda'."""
    ema: float | None = None
    """Decay of an exponential moving average of the weights and batch-norm statistics
    (`fova_warp.averaging`), updated every step; the checkpoint keeps it beside the weights, and
    evaluation, prediction and the learning curve use it. None: the last step's weights."""
    cuda_graphs: bool = False
    """Replay each training step from one CUDA graph (fova_warp.graphs; one GPU, ERP models;
    with `amp` the autocast is bfloat16, which needs no loss scaling)."""

    def __post_init__(self) -> None:
        for key in ("steps", "batch_size", "log_every", "checkpoint_every"):
            if getattr(self, key) < 1:
                raise ValueError(f"{key} must be >= 1, got {getattr(self, key)}")
        _positive("canonical_scale", self.canonical_scale)
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ValueError(f"max_minutes must be > 0 or null (no budget), got {self.max_minutes}")
        if not self.hypothesis_ce >= 0:
            raise ValueError(f"hypothesis_ce must be >= 0 (0: off), got {self.hypothesis_ce}")
        if self.min_steps is not None and self.min_steps < 1:
            raise ValueError(f"min_steps must be >= 1 or null, got {self.min_steps}")
        if self.ema is not None and not 0 < self.ema < 1:
            raise ValueError(f"ema must lie in (0, 1) or be null (no average), got {self.ema}")


@dataclass(frozen=True)
class EvalConfig:
    clamp: tuple[float, float] | None = None
    """Clamp prediction and ground truth to [lo, hi] metres before the metrics (release: [0.2, 10])."""
    max_samples: int | None = None
    """Evaluate at most this many samples per test set."""
    figures: int = 1
    """Figure PNGs written per test set."""
    curve_samples: int = 4
    """Samples of the first test set whose AbsRel is measured at every checkpoint while training:
    the held-out half of the report's learning curve (0: none)."""

    def __post_init__(self) -> None:
        _at_least("figures", self.figures, 0)
        _at_least("curve_samples", self.curve_samples, 0)
        if self.max_samples is not None:
            _at_least("max_samples", self.max_samples, 1)
        if self.clamp is not None and not 0 <= self.clamp[0] < self.clamp[1]:
            raise ValueError(f"clamp must be [lo, hi] with 0 <= lo < hi, got {list(self.clamp)}")


@dataclass(frozen=True)
class RunConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    name: str = "run"
    """Run name, the prefix of the run folder."""
    runs_dir: str = "runs"
    """Parent folder of run folders."""

    def training_model(self) -> ModelConfig:
        """The model config at the canonical size of the training batches (`train.canonical_scale`);
        rounded to the stride with the aspect kept, it is always a size the model allows."""
        scale = self.train.canonical_scale
        if scale == 1.0:
            return self.model
        h, w = self.model.height, self.model.width
        height = max(STRIDE, round(h * scale / STRIDE) * STRIDE)
        width = max(STRIDE, round(height * w / h / STRIDE) * STRIDE)
        return dataclasses.replace(self.model, height=height, width=width)


def compose(
    preset: str = "small",
    data: str | None = None,
    config_file: str | Path | None = None,
    overrides: Sequence[str] = (),
) -> RunConfig:
    """Preset, then dataset preset, then a config file, then `key=value` overrides."""
    merged = read_yaml(preset)
    for extra in (data, config_file):
        if extra is not None:
            merged = merge(merged, read_yaml(extra))
    for text in overrides:
        merged = merge(merged, parse_override(text))
    return from_dict(RunConfig, merged, "config")


def run_config_from_dict(data: dict) -> RunConfig:
    """A RunConfig saved by `to_dict` (e.g. inside a checkpoint) back to the dataclass."""
    return from_dict(RunConfig, data, "saved config")


# What `--resume RUN --set KEY=VALUE` may change: the learning rate (to recover from a diverging
# run; the schedule's milestones already passed still apply) and how long the run goes on (its
# milestones stay at the steps the run placed them; a run that fitted its length to
# train.max_minutes keeps that plan). Everything else would make the checkpoint's state mean
# something else (another model, other data), so it needs a new run.
RESUMABLE_KEYS = ("optim.lr", "train.steps", "train.max_minutes")


def resume_overrides(cfg: RunConfig, overrides: Sequence[str]) -> RunConfig:
    """A resumed run's `cfg` with `key=value` overrides of `RESUMABLE_KEYS` applied (validated
    like `compose`); ConfigError naming any other key."""
    merged = to_dict(cfg)
    for text in overrides:
        update = parse_override(text)
        key = text.split("=", 1)[0].strip()
        if key not in RESUMABLE_KEYS:
            raise ConfigError(
                f"--set {key}: a resumed run can change only {', '.join(RESUMABLE_KEYS)}; start a new run instead"
            )
        merged = merge(merged, update)
    return from_dict(RunConfig, merged, "config")


__all__ = ["RunConfig", "DataConfig", "OptimConfig", "TrainConfig", "EvalConfig", "compose", "ConfigError"]
__all__ += ["RESUMABLE_KEYS", "resume_overrides", "run_config_from_dict", "to_dict"]
