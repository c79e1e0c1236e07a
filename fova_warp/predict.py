"""`python -m fova_warp.predict`: distance for a user's reference image from calibrated source views.

Any camera model of `fova_warp.cameras` works for any view (a fisheye reference with pinhole
sources, say); calibrations may be our YAML or KITTI-360/COLMAP/plain-intrinsics files. Poses are
4x4 (or 3x4) `cam_to_world` text files in the OpenCV camera convention. Writes, for the reference
camera: `distance.npy` (float32 metres, NaN unknown), `distance_mm.png` (16-bit millimetres, 0
unknown), `distance_color.png`, `points.ply` (coloured, world frame), and the canonical prediction
`canonical_distance.npy` / `canonical_distance.png`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from fova_warp.cameras import load_camera
from fova_warp.evaluation import load_model_from
from fova_warp.prediction import predict, read_image, read_pose, write_outputs
from fova_warp.runtime import pick_device


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m fova_warp.predict", description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="checkpoint file or run folder")
    p.add_argument("--ref", nargs=3, required=True, metavar=("IMAGE", "CALIB", "POSE"))
    p.add_argument("--src", nargs=3, action="append", required=True, metavar=("IMAGE", "CALIB", "POSE"))
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    args = p.parse_args(argv)
    try:
        model = load_model_from(args.checkpoint, pick_device(args.device))
        cfg = model.config
        views = [(read_image(i), load_camera(c), read_pose(q)) for i, c, q in [args.ref, *args.src]]
        result = predict(model, views, canonical=cfg.canonical, height=cfg.height, width=cfg.width)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_outputs(Path(args.out), result, views[0][0], views[0][1], views[0][2])
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
