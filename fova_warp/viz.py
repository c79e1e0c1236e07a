"""`python -m fova_warp.viz`: look at an image in the canonical representations (ERP, cube cross).

With --image and --calib it warps that photo; with no arguments it builds a labelled test pattern
on the sphere, renders it through a ~190 degree Kannala-Brandt fisheye, and warps that fisheye
image back into the ERP and the cube, with and without a random ERA rotation. PNGs are written
with cv2. Invalid pixels (outside the camera's field of view) are drawn dark grey.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from fova_warp.canonical_views import check_view_size, load_input, synthetic_input, write_canonical_views


def main(argv: Sequence[str] | None = None) -> list[Path]:
    """Run the command line; returns the PNG paths written."""
    p = argparse.ArgumentParser(prog="python -m fova_warp.viz", description=__doc__.split("\n\n")[0])
    p.add_argument("--image", help="input image (any format cv2 reads)")
    p.add_argument("--calib", help="its calibration file (fova_warp.cameras.load_camera)")
    p.add_argument("--out", default="viz", help="output folder (default: ./viz)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random ERA rotation")
    p.add_argument("--size", type=int, default=256, help="ERP height; the ERP is 2x as wide, cube faces size/2")
    args = p.parse_args(argv)
    if (args.image is None) != (args.calib is None):
        p.error("--image and --calib go together")
    try:
        check_view_size(args.size)
    except ValueError as exc:
        p.error(f"--{exc}")
    try:
        if args.image is None:
            image, camera = synthetic_input(args.size)
        else:
            image, camera = load_input(args.image, args.calib)
    except (FileNotFoundError, ValueError) as exc:  # DatasetFileError, CalibrationError, a size mismatch
        p.exit(2, f"error: {exc}\n")
    written = write_canonical_views(image, camera, Path(args.out), size=args.size, seed=args.seed)
    for path in written:
        print(path)
    return written


if __name__ == "__main__":
    main()
