"""`python -m fova_warp.predict`: distance for a user's reference image from calibrated source views.

Give the reference view with --ref IMAGE CALIB POSE and each source with --src IMAGE CALIB POSE
(repeat --src for more sources), or a whole capture with --folder DIR (the fova-folder format) or
--colmap DIR (a COLMAP text model): every frame then serves as reference once. Calibrations:
any format of docs/your-own-cameras.md (ours, OpenCV FileStorage, ROS camera_info, COLMAP
cameras.txt, KITTI-360, OCamCalib, a 3x3 K). Poses:
a 4x4/3x4 matrix text file (cam_to_world), KITTI pose lines (cam_to_world) or COLMAP images.txt
(world_to_cam), each in its format's own convention unless --pose-convention says otherwise.
The checkpoint may be one of ours (file or run folder) or an authors' release .ckpt.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from fova_warp.cameras.poses import POSE_CONVENTIONS
from fova_warp.evaluation import load_model_from
from fova_warp.pipeline import model_normalises
from fova_warp.prediction import (
    CONFIDENCE,
    OUTPUTS,
    add_canonical_size_option,
    check_out_dir,
    device_from_option,
    matched_canonical_size,
    predict,
    read_view,
    warn_if_sources_behind,
    write_outputs,
)
from fova_warp.schema import ConfigError
from fova_warp.sequences import colmap_frames, folder_frames, nearest_sources, predict_sequence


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
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--ref", nargs=3, metavar=view, help="the reference view: image, calibration, pose")
    what.add_argument(
        "--folder", metavar="DIR",
        help="predict every frame of a fova-folder dataset (dataset.yaml, cameras/, frames.txt, images/; "
        "docs/your-own-cameras.md) into <out>/<frame>/",
    )  # fmt: skip
    what.add_argument(
        "--colmap", metavar="DIR",
        help="predict every image of a COLMAP text model (DIR/cameras.txt, DIR/images.txt, DIR/images/) "
        "into <out>/<frame>/",
    )  # fmt: skip
    p.add_argument(
        "--src", nargs=3, action="append", metavar=view,
        help="a source view for --ref: image, calibration, pose; repeat --src for each further source",
    )  # fmt: skip
    p.add_argument(
        "--sources", type=int, default=2, metavar="K",
        help="with --folder/--colmap: each frame's K nearest frames by baseline whose view overlaps "
        "(optical axes under 90 degrees apart) are its sources (default 2)",
    )  # fmt: skip
    p.add_argument(
        "--merged-ply",
        action="store_true",
        help="with --folder/--colmap: all points in <out>/merged.ply",
    )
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
    add_canonical_size_option(size)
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


def _model(args, reference_camera):
    device = device_from_option(args.device)
    size = tuple(args.canonical_size) if args.canonical_size else None
    if args.match_resolution:
        probe = load_model_from(args.checkpoint, "cpu").config
        size = matched_canonical_size(reference_camera, probe.canonical, probe.height, probe.width)
    return load_model_from(args.checkpoint, device, canonical_size=size)


def _about(args, model) -> dict:
    cfg = model.config
    return {
        "canonical": cfg.canonical,
        "canonical_size": [cfg.height, cfg.width],
        "baseline_normalised": model_normalises(model),
        "checkpoint": str(args.checkpoint),
    }


def _sequence(args, out: Path) -> int:
    frames = folder_frames(args.folder) if args.folder else colmap_frames(args.colmap)
    if len(frames) < 2:
        raise ValueError(f"{args.folder or args.colmap} holds {len(frames)} frame(s); at least 2 are needed")
    nearest_sources(frames, args.sources)  # checks --sources before the model loads
    model = _model(args, frames[0].camera)
    done = predict_sequence(
        model, frames, out, sources=args.sources, depth=args.depth, png_scale=args.png_scale,
        merged_ply=args.merged_ply, extra=_about(args, model),
    )  # fmt: skip
    print(f"wrote {len(done)} frame(s) into {out}" + (f" and {out / 'merged.ply'}" if args.merged_ply else ""))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if args.ref is not None and not args.src:
        p.error("--ref needs at least one --src IMAGE CALIB POSE")
    if args.sources < 1:
        p.error(f"--sources must be >= 1, got {args.sources}")
    if args.ref is None and args.src:
        p.error("--src goes with --ref (--folder and --colmap pick their sources)")
    try:
        out = check_out_dir(args.out)
        if args.ref is None:
            return _sequence(args, out)
        views = [
            read_view(i, c, q, camera_id=args.camera_id, convention=args.pose_convention)
            for i, c, q in [args.ref, *args.src]
        ]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            warn_if_sources_behind(views, where=str(args.ref[0]))
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        model = _model(args, views[0][1])
        result = predict(model, views)
        extra = _about(args, model)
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
