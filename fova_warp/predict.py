"""`python -m fova_warp.predict`: distance for a user's reference image from calibrated source views.

Give the reference view with --ref IMAGE CALIB POSE and each source with --src IMAGE CALIB POSE
(repeat --src for more sources). Calibrations: any format of docs/your-own-cameras.md (ours,
OpenCV FileStorage, ROS camera_info, COLMAP cameras.txt, KITTI-360, OCamCalib, a 3x3 K). Poses:
a 4x4/3x4 matrix text file (cam_to_world), KITTI pose lines (cam_to_world) or COLMAP images.txt
(world_to_cam), each in its format's own convention unless --pose-convention says otherwise.
The checkpoint may be one of ours (file or run folder) or an authors' release .ckpt.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence

from fova_warp.cameras.poses import POSE_CONVENTIONS
from fova_warp.evaluation import load_model_from
from fova_warp.pipeline import model_normalises
from fova_warp.prediction import (
    CONFIDENCE,
    OUTPUTS,
    check_out_dir,
    device_from_option,
    matched_canonical_size,
    predict,
    read_view,
    warn_if_sources_behind,
    write_outputs,
)
from fova_warp.schema import ConfigError


def _epilog() -> str:
    lines = ["outputs (in --out; {q} is distance, or z_depth with --depth z):"]
    lines += [f"  {name}: {what}" for name, what in OUTPUTS.items()]
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m fova_warp.predict",
        description=__doc__.split("\n\n", 1)[1],
        epilog=_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--checkpoint", required=True, help="our checkpoint file or run folder, or a release .ckpt")
    view = ("IMAGE", "CALIB", "POSE")
    p.add_argument("--ref", nargs=3, required=True, metavar=view, help="the reference view: image, calibration, pose")
    p.add_argument(
        "--src", nargs=3, action="append", required=True, metavar=view,
        help="a source view: image, calibration, pose; repeat --src for each further source",
    )  # fmt: skip
    p.add_argument("--out", required=True, help="output folder (created; an existing file there is an error)")
    p.add_argument(
        "--camera-id", type=int, default=None,
        help="the COLMAP CAMERA_ID to use from a cameras.txt of several cameras (default: each image's own "
        "camera through the images.txt beside it)",
    )  # fmt: skip
    p.add_argument(
        "--pose-convention", choices=POSE_CONVENTIONS, default=None,
        help="what the pose files hold (default: the format's own: cam_to_world for matrix and KITTI files, "
        "world_to_cam for COLMAP images.txt)",
    )  # fmt: skip
    p.add_argument(
        "--depth", choices=("distance", "z"), default="distance",
        help="distance along each pixel's ray (default) or z-depth along the optical axis",
    )  # fmt: skip
    p.add_argument(
        "--png-scale", type=float, default=1.0, metavar="MM",
        help="millimetres per unit of the 16-bit PNG (default 1: millimetres up to 65.535 m; larger values "
        "clip at 65535 and outputs.json counts them; e.g. 10 for up to 655.35 m)",
    )  # fmt: skip
    size = p.add_mutually_exclusive_group()
    size.add_argument(
        "--canonical-size", type=int, nargs=2, metavar=("H", "W"), default=None,
        help="canonical resolution to run at (multiples of 32; for a cube H = W = the face); default the checkpoint's",
    )  # fmt: skip
    size.add_argument(
        "--match-resolution", action="store_true",
        help="pick the canonical resolution from the reference camera's angular resolution at its centre, "
        "rounded to a multiple of 32",
    )  # fmt: skip
    p.add_argument(
        "--device", default="auto", choices=["auto", "cpu", "cuda"],
        help="where the model runs (default auto: CUDA when present)",
    )  # fmt: skip
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        out = check_out_dir(args.out)
        views = [
            read_view(i, c, q, camera_id=args.camera_id, convention=args.pose_convention)
            for i, c, q in [args.ref, *args.src]
        ]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            warn_if_sources_behind(views, where=str(args.ref[0]))
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        device = device_from_option(args.device)
        size = tuple(args.canonical_size) if args.canonical_size else None
        if args.match_resolution:
            probe = load_model_from(args.checkpoint, "cpu").config
            size = matched_canonical_size(views[0][1], probe.canonical, probe.height, probe.width)
        model = load_model_from(args.checkpoint, device, canonical_size=size)
        result = predict(model, views)
        cfg = model.config
        extra = {
            "canonical": cfg.canonical,
            "canonical_size": [cfg.height, cfg.width],
            "baseline_normalised": model_normalises(model),
            "checkpoint": str(args.checkpoint),
        }
        write_outputs(
            out, result, views[0][0], views[0][1], views[0][2], depth=args.depth, png_scale=args.png_scale, extra=extra
        )
    except (ConfigError, FileNotFoundError, ValueError, KeyError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out} (confidence: {CONFIDENCE.split(' (')[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
