"""Build a synthetic preset into the folder format: `python -m fova_warp.data.synth`.

    python -m fova_warp.data.synth --preset indoor-pinhole-train --out data/indoor-train
    python -m fova_warp.data.synth --preset fisheye-test --out data/fisheye3 --views 3 --num 20

The command line only: the work is `fova_warp.data.prerender.build_preset` (resumable; reuses
a complete build with the same settings; writes `contact_sheet.png` beside the dataset).
`--force` replaces an earlier build with other settings: it deletes only the files that build
wrote, says which, and refuses (exit code 2) a folder it did not build or one holding anything else.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from fova_warp.data.folder import FolderDataset
from fova_warp.data.prerender import CONTACT_SHEET, build_preset
from fova_warp.data.presets import PRESETS


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m fova_warp.data.synth",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--preset", required=True, choices=sorted(PRESETS))
    p.add_argument("--out", required=True, help="output folder (the dataset root)")
    p.add_argument("--num", type=int, default=None, help="number of groups (default: the preset's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--views", type=int, default=None, choices=(2, 3), help="views per group")
    p.add_argument("--size", default=None, help="image size WxH (default: the preset's)")
    p.add_argument("--workers", type=int, default=1, help="rendering processes")
    p.add_argument("--device", default="cpu", help="Warp device that renders, e.g. cuda:0")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace a dataset this tool built with other settings (deletes only its files; a folder "
        "holding anything else is refused)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    width = height = None
    if a.size:
        try:
            width, height = (int(x) for x in a.size.lower().split("x"))
        except ValueError:
            p.error(f"--size: expected WxH, e.g. 128x96, got {a.size!r}")
    try:
        root = build_preset(
            a.preset,
            a.out,
            num=a.num,
            seed=a.seed,
            views=a.views,
            width=width,
            height=height,
            workers=a.workers,
            device=a.device,
            progress=not a.quiet,
            force=a.force,
        )
    except FileExistsError as e:  # a folder it will not replace or delete: a usage error
        print(f"{p.prog}: error: {e}", file=sys.stderr)
        return 2
    print(f"{a.preset}: {len(FolderDataset(root))} groups in {root} (contact sheet: {root / CONTACT_SHEET})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
