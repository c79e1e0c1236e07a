"""`python -m fova_warp.evaluate`: the paper's metrics for a checkpoint on a dataset.

Predictions are made in the canonical representation without ERA, warped back to the reference
camera at its full resolution and rescaled by the baseline, then compared with the dataset's
ground-truth distance: AbsRel, SqRel, RMSE, log-RMSE, delta < 1.25^k, per image then averaged,
for the coarse and refined outputs, beside the best constant-distance predictor of the same set.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from fova_warp.checkpoint import load_checkpoint
from fova_warp.evaluation import evaluate_checkpoint, format_results, write_results
from fova_warp.run_config import EvalConfig, run_config_from_dict
from fova_warp.schema import ConfigError, from_dict


def _default_out(checkpoint: Path) -> Path:
    """Where results go without --out: in the run folder (given itself, or its checkpoints/X.pt),
    else beside the checkpoint file (never the working directory)."""
    if checkpoint.is_dir():
        return checkpoint / "eval"
    folder = checkpoint.parent
    return (folder.parent if folder.name == "checkpoints" else folder) / "eval"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m fova_warp.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="a checkpoint file or a run folder")
    p.add_argument("--data", nargs="+", default=None, help="datasets as kind:where (default: the run's test sets)")
    p.add_argument("--out", default=None, help="output folder (default: <run>/eval-<dataset>)")
    p.add_argument("--clamp", type=float, nargs=2, default=None, metavar=("LO", "HI"))
    p.add_argument("--max-samples", type=int, default=None)
    args = p.parse_args(argv)
    try:
        state = load_checkpoint(args.checkpoint)
        cfg = run_config_from_dict(state["run_config"])
        ev = from_dict(
            EvalConfig,
            {"clamp": args.clamp, "max_samples": args.max_samples, "figures": cfg.eval.figures},
            "eval",
        )
        cfg = replace(cfg, eval=ev)
        specs = args.data or list(cfg.data.test)
        out = Path(args.out) if args.out else _default_out(Path(args.checkpoint))
        results = evaluate_checkpoint(cfg, args.checkpoint, specs)
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_results(results, out, f"Evaluation of {args.checkpoint}")
    print(format_results({s: r["summary"] for s, r in results.items()}))
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
