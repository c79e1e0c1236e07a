"""Build the embedded synthetic datasets of a run config into its `data.cache` (no training):
`python bench/build_data.py [--preset small] [--set data.cache=/tmp/data_cache]`, so that a GPU
session can render them while something else runs."""

from __future__ import annotations

import argparse
import time

from fova_warp.data.registry import open_dataset
from fova_warp.run_config import compose

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="small")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args()
    cfg = compose(args.preset, overrides=args.overrides)
    for spec, split in [(cfg.data.train, "train"), *((t, "test") for t in cfg.data.test)]:
        started = time.monotonic()
        n = len(open_dataset(spec, cfg.data, split=split))
        print(f"{spec}: {n} samples ({time.monotonic() - started:.0f} s)")
