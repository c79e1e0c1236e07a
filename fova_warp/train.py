"""`python -m fova_warp.train`: train FovaDepth on pinhole images with ERA, then evaluate zero-shot.

With no arguments it builds (or reuses) the embedded synthetic pinhole training set and the
synthetic ERP and fisheye test sets, trains the `small` preset on the CPU or GPU, and writes a
run folder: config.yaml, checkpoints/, TensorBoard logs, metrics.json, report.md and figures.
Multi-GPU: `torchrun --nproc_per_node=N -m fova_warp.train ...` (DDP through torch.distributed).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import yaml

from fova_warp.ablation import run_ablation
from fova_warp.checkpoint import CheckpointError, load_checkpoint
from fova_warp.data.folder import DatasetFileError
from fova_warp.evaluation import evaluate_run
from fova_warp.run_config import compose, resume_overrides, run_config_from_dict, to_dict
from fova_warp.runtime import process_rank, shutdown_distributed
from fova_warp.schema import ConfigError, preset_names
from fova_warp.training import TrainingInterrupted, TrainingStopped, make_run_dir, train


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m fova_warp.train", description=__doc__.split("\n")[0])
    data_presets = ("synthetic", "scannet", "ddad", "matterport360", "kitti360")
    models = ", ".join(n for n in preset_names() if n not in data_presets)
    p.add_argument("--preset", default="small", help=f"model/training preset: {models} (default small)")
    p.add_argument("--data", default=None, help="dataset preset (synthetic, scannet, ddad, matterport360, kitti360)")
    p.add_argument("--config", default=None, help="a YAML file merged over the presets")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override one config value, e.g. --set train.steps=500 (repeatable; applied after the presets "
        "and --config; see --print-config for the keys)",
    )  # fmt: skip
    p.add_argument(
        "--init-from", default=None, metavar="FILE",
        help="start from the weights of a checkpoint (ours or an authors' release .ckpt; optimiser fresh); "
        "the run's model config must match the file's but for the canonical size",
    )  # fmt: skip
    p.add_argument(
        "--resume",
        default=None,
        metavar="RUN_DIR",
        help="continue a run from its last checkpoint (--set may change optim.lr, train.steps, train.max_minutes)",
    )
    p.add_argument(
        "--ablation", choices=["era", "cube_padding", "sampling"], default=None,
        help="train and evaluate the config with this switch on and off for each of --seeds, writing "
        "ablation-<switch>.md/.json under runs_dir",
    )  # fmt: skip
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds of an --ablation")
    p.add_argument("--no-eval", action="store_true", help="skip the zero-shot evaluation at the end")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.resume:
            run_dir = Path(args.resume)
            state = load_checkpoint(run_dir / "checkpoints" / "last.pt")
            cfg = resume_overrides(run_config_from_dict(state["run_config"]), args.overrides)
        else:
            cfg = compose(args.preset, args.data, args.config, args.overrides)
            run_dir = None
        if args.print_config:
            print(yaml.safe_dump(to_dict(cfg), sort_keys=False))
            return 0
        if args.ablation:
            run_ablation(cfg, args.ablation, args.seeds)
            return 0
        run_dir = run_dir or make_run_dir(cfg)
        final = train(cfg, run_dir, resume=bool(args.resume), init_from=args.init_from)
        rank = process_rank()
        if not args.no_eval and rank == 0:
            evaluate_run(cfg, final, run_dir)
        if rank == 0:
            print(f"run folder: {run_dir}")
    except TrainingInterrupted as exc:  # a clean stop asked for by the user: exit 0, evaluate nothing
        print(exc)
        return 0
    except (ConfigError, TrainingStopped, FileNotFoundError, CheckpointError, DatasetFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        shutdown_distributed()
    return 0


if __name__ == "__main__":
    sys.exit(main())
