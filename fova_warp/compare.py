"""`python -m fova_warp.compare`: the paper's Table 2 on the embedded synthetic benchmark.

The CLI of `fova_warp.comparison`, whose docstring says what is compared, how, what is written and
how parts merge and resume.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from fova_warp.comparison import DEFAULT_METHODS, METHODS, SIZES, merge_comparisons, run_compare
from fova_warp.schema import ConfigError
from fova_warp.training import TrainingInterrupted, TrainingStopped


def main(argv: Sequence[str] | None = None) -> int:
    summary = " ".join(__doc__.split("\n\n")[0].split())  # the first paragraph, whole
    p = argparse.ArgumentParser(prog="python -m fova_warp.compare", description=summary)
    p.add_argument("--budget-steps", type=int, default=None, help="training steps of every method (default: presets')")
    p.add_argument(
        "--device", choices=["auto", "cpu", "cuda"], default="auto", help="where every method trains (default auto)"
    )
    p.add_argument(
        "--methods", nargs="+", choices=list(METHODS), default=list(DEFAULT_METHODS),
        help="the rows to train and evaluate (default: all of the table)",
    )  # fmt: skip
    p.add_argument("--size", choices=sorted(SIZES), default="small", help="canonical sizes shared by every method")
    p.add_argument("--test", nargs="+", default=["synthetic:erp-test"], help="test sets as kind:where")
    p.add_argument("--max-samples", type=int, default=None, help="evaluate at most this many images per test set")
    p.add_argument("--runs-dir", default="runs", help="parent of the comparison's folder (default runs)")
    p.add_argument("--merge", nargs="+", metavar="PART", help="join comparison parts (folders or compare.json)")
    p.add_argument("--resume", metavar="DIR", help="continue an interrupted comparison (same options as it had)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override applied to every method (e.g. train.batch_size=4)")  # fmt: skip
    args = p.parse_args(argv)
    if args.budget_steps is not None and args.budget_steps < 1:
        print("error: --budget-steps must be >= 1", file=sys.stderr)
        return 2
    if args.merge:
        try:
            root = merge_comparisons(args.merge, args.runs_dir)
        except (ConfigError, FileNotFoundError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(f"merged comparison: {root / 'compare.md'}")
        return 0
    try:
        run_compare(
            args.methods,
            size=args.size,
            steps=args.budget_steps,
            device=args.device,
            tests=args.test,
            max_samples=args.max_samples,
            runs_dir=args.runs_dir,
            overrides=args.overrides,
            resume=args.resume,
        )
    except TrainingInterrupted as exc:  # Ctrl-C / SIGTERM stops the whole comparison
        print(f"{exc}\ncomparison stopped; continue it with the same options and --resume <its folder>")
        return 0
    except (ConfigError, TrainingStopped, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
