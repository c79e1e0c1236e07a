"""`python -m fova_warp.evaluate`: the paper's metrics for a checkpoint on a dataset.

Predictions are made in the canonical representation without ERA, warped back to the reference
camera at its full resolution and rescaled by the baseline, then compared with the dataset's
ground-truth distance: AbsRel, SqRel, RMSE, log-RMSE, delta < 1.25^k, per image then averaged,
for the coarse and refined outputs, beside the best constant-distance predictor of the same set.
The checkpoint may be one of ours or an authors' release .ckpt (its canonical size and baseline
normalisation come from the release's table; docs/release-checkpoints.md).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from fova_warp.checkpoint import load_checkpoint
from fova_warp.evaluation import evaluate_dataset, format_results, load_model_from, write_results
from fova_warp.prediction import add_canonical_size_option, device_from_option
from fova_warp.release import is_release_checkpoint
from fova_warp.run_config import EvalConfig, RunConfig, run_config_from_dict
from fova_warp.schema import ConfigError, from_dict


def default_parent(checkpoint: Path) -> Path:
    """Where results go without --out: the run folder (given itself, or holding checkpoints/X.pt),
    else the folder of the checkpoint file (a lone or release file; never the working directory)."""
    if checkpoint.is_dir():
        return checkpoint
    folder = checkpoint.parent
    return folder.parent if folder.name == "checkpoints" else folder


def safe_name(spec: str) -> str:
    """A dataset spec as a folder name (`synthetic:erp-test` -> `synthetic_erp-test`)."""
    return spec.replace(":", "_").replace("/", "_")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m fova_warp.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="our checkpoint file or run folder, or a release .ckpt")
    p.add_argument(
        "--data", nargs="+", default=None,
        help="datasets as kind:where (default: the run's test sets; required for a release .ckpt)",
    )  # fmt: skip
    p.add_argument(
        "--out", default=None,
        help="parent folder of the results: each dataset gets <out>/eval-<dataset> (default <out>: the run "
        "folder, else the folder holding the checkpoint file)",
    )  # fmt: skip
    p.add_argument(
        "--clamp", type=float, nargs=2, default=None, metavar=("LO", "HI"),
        help="clamp prediction and ground truth to [LO, HI] metres before the metrics (the release: 0.2 10)",
    )  # fmt: skip
    p.add_argument("--max-samples", type=int, default=None, help="evaluate at most this many samples per dataset")
    add_canonical_size_option(p)
    p.add_argument(
        "--device", default="auto", choices=["auto", "cpu", "cuda"],
        help="where the model runs (default auto: CUDA when present)",
    )  # fmt: skip
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        ckpt_path = Path(args.checkpoint)
        if is_release_checkpoint(ckpt_path):
            if not args.data:
                raise ValueError("--data is required for a release checkpoint (it names no test sets)")
            cfg = RunConfig()
        else:
            cfg = run_config_from_dict(load_checkpoint(ckpt_path)["run_config"])
        ev = from_dict(
            EvalConfig,
            {"clamp": args.clamp, "max_samples": args.max_samples, "figures": cfg.eval.figures},
            "eval",
        )
        cfg = replace(cfg, eval=ev)
        specs = args.data or list(cfg.data.test)
        parent = Path(args.out) if args.out else default_parent(ckpt_path)
        device = device_from_option(args.device)
        model = load_model_from(ckpt_path, device, canonical_size=args.canonical_size and tuple(args.canonical_size))
        results = {spec: evaluate_dataset(model, cfg, spec, device) for spec in specs}
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for spec, result in results.items():
        out = parent / f"eval-{safe_name(spec)}"
        write_results({spec: result}, out, f"Evaluation of {args.checkpoint} on {spec}")
        print(f"results ({spec}): {out}")
    print(format_results({s: r["summary"] for s, r in results.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
