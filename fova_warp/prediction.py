"""Distance for a user's reference image from calibrated source views: the library behind
`python -m fova_warp.predict` (reading the views, the prediction through the one inference path
`pipeline.predict_reference` that evaluation uses, the confidence map and the output files).

Any camera model of `fova_warp.cameras` works for any view; calibrations and poses are read by
`fova_warp.cameras.load_camera` / `fova_warp.cameras.poses.load_poses` (docs/your-own-cameras.md).
`OUTPUTS` lists the files `write_outputs` writes.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from fova_warp.cameras import Equirect, load_camera
from fova_warp.cameras.calibration import CalibrationError
from fova_warp.cameras.poses import check_sources_in_front, load_poses, match_key
from fova_warp.data.folder import decode_image_file
from fova_warp.data.sample import Sample, collate_samples
from fova_warp.figures import canonical_picture, colorize_distance, to_bgr
from fova_warp.models.config import STRIDE
from fova_warp.models.fova import FovaDepth
from fova_warp.ops.warping import warp_from_canonical
from fova_warp.pipeline import canonical_cameras, predict_reference
from fova_warp.runtime import pick_device

CONFIDENCE = (
    "the probability the model gives its most likely distance hypothesis (the maximum over the "
    "hypotheses of the softmax of the regularised cost volume) at 1/4 canonical resolution, warped "
    "to the reference camera like the coarse distance; in [1/D, 1] for D hypotheses"
)
OUTPUTS = {
    "{q}.npy": "float32 metres (distance along the ray, or z-depth with --depth z), NaN unknown",
    "{q}_mm.png": (
        "16-bit: value x png_scale = millimetres, 0 unknown; larger values clip at 65535 (counted in outputs.json)"
    ),
    "{q}_color.png": "colour picture (turbo on inverse distance) with a colour bar and its range in metres",
    "valid.png": "8-bit mask, 255 where the prediction is defined",
    "confidence.npy / confidence.png": "float32 in [0, 1] (NaN unknown) / 8-bit x255: "
    + CONFIDENCE
    + " (FovaDepth only; the cascade and 360MVSNet write none)",
    "points.ply": "binary PLY, world frame, metres, coloured by the reference image",
    "canonical_distance.npy / .png": "the model's canonical prediction in metres",
    "outputs.json": "what each file holds, the units, the PNG scale, clipped pixels, canonical size",
}


def read_image(path: str | Path) -> torch.Tensor:
    """An image file -> `(3, H, W)` float32 RGB in [0, 1]; a missing, truncated or corrupt file names itself."""
    bgr = decode_image_file(Path(path), flags=cv2.IMREAD_COLOR)
    return torch.from_numpy(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)).permute(2, 0, 1).float() / 255.0


def read_pose(path: str | Path) -> torch.Tensor:
    """A text file of 16 (4x4) or 12 (3x4) numbers -> `(4, 4)` float64 cam_to_world."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pose {path} does not exist")
    try:
        values = np.loadtxt(path, dtype=np.float64).reshape(-1)
    except ValueError as exc:
        raise ValueError(f"pose {path} is not a whitespace-separated matrix: {exc}") from exc
    if values.size not in (12, 16):
        raise ValueError(f"pose {path} holds {values.size} numbers; expected 16 (4x4) or 12 (3x4)")
    pose = np.eye(4)
    pose[: values.size // 4] = values.reshape(-1, 4)
    if not np.all(np.isfinite(pose)):
        raise ValueError(f"pose {path} has non-finite values")
    rot = pose[:3, :3]
    if np.abs(rot @ rot.T - np.eye(3)).max() > 1e-4 or np.linalg.det(rot) < 0:
        raise ValueError(f"pose {path}: the rotation part is not orthonormal with determinant +1")
    return torch.from_numpy(pose)


def read_view(
    image: str | Path,
    calib: str | Path,
    pose: str | Path,
    *,
    camera_id: int | None = None,
    convention: str | None = None,
) -> tuple[torch.Tensor, object, torch.Tensor]:
    """One view's files -> `(image (3, H, W), camera, cam_to_world (4, 4) float64)`.

    A COLMAP cameras.txt of several cameras takes `camera_id`, else the image's own camera through
    the images.txt beside it; a pose file of several poses (COLMAP images.txt, KITTI lines) gives
    the entry named by the image's path (a KITTI line by the image's number).
    """
    img = read_image(image)
    try:
        camera = load_camera(calib, camera_id=camera_id)
    except CalibrationError as err:
        if camera_id is not None or "COLMAP cameras" not in str(err):
            raise
        camera = load_camera(calib, image_name=str(image))
    poses = load_poses(pose, convention=convention)
    if len(poses) == 1:
        cam_to_world = next(iter(poses.values()))
    else:
        key: str | int = str(image)
        if all(isinstance(k, int) for k in poses):
            digits = "".join(c for c in Path(image).stem if c.isdigit())
            key = int(digits) if digits else key
        cam_to_world = poses[match_key(poses, key, pose)]
    return img, camera, torch.from_numpy(np.asarray(cam_to_world, dtype=np.float64))


def warn_if_sources_behind(views: Sequence[tuple[torch.Tensor, object, torch.Tensor]], where: str = "") -> bool:
    """`check_sources_in_front` for the views (skipped for a 360-degree reference); False if it warned."""
    if isinstance(views[0][1], Equirect):
        return True
    return check_sources_in_front(views[0][2].numpy(), np.stack([v[2].numpy() for v in views[1:]]), where=where)


def matched_canonical_size(camera, canonical: str, height: int, width: int) -> tuple[int, int]:
    """The canonical size whose angular resolution matches `camera`'s at its image centre: the
    angle between the centre pixel's ray and its right neighbour's sets pixels per radian; ERP keeps
    the model's aspect ratio, the cube gets (face, face); rounded to a multiple of STRIDE (>= STRIDE)."""
    grid = camera.pixel_grid(dtype=torch.float64)  # normalised pixel centres
    row, col = camera.height // 2, max(camera.width // 2, 1)
    dirs, ok = camera.unproject(grid[row, col - 1 : col + 1])
    if not bool(ok.all()):
        raise ValueError("--match-resolution: the reference camera has no ray at its image centre")
    d = torch.nn.functional.normalize(dirs, dim=-1)
    angle = float(torch.arccos(torch.clamp((d[0] * d[1]).sum(), -1.0, 1.0)))
    if not angle > 0:
        raise ValueError("--match-resolution: the reference camera's angular resolution is undefined")
    if canonical == "cube":
        face = max(STRIDE, round((math.pi / 2) / angle / STRIDE) * STRIDE)
        return face, face
    w = max(STRIDE, round(2 * math.pi / angle / STRIDE) * STRIDE)
    h = max(STRIDE, round(w * height / width / STRIDE) * STRIDE)
    return h, w


def _winning_probability(model: torch.nn.Module):
    """A forward hook on FovaDepth's cost regulariser keeping the softmax maximum over hypotheses
    (laid out like the coarse output); None for the cascade and 360MVSNet."""
    if type(model) is not FovaDepth:  # the cascade's stages and 360MVSNet's pyramid have no one volume
        return None, None
    regulariser = model.regulariser
    kept: dict[str, torch.Tensor] = {}

    def keep(module, args, logits):
        kept["p"] = torch.softmax(logits[:, 0].float(), dim=1).amax(dim=1, keepdim=True)  # (N, 1, h, w)

    return regulariser.register_forward_hook(keep), kept


def _dense_confidence(model, kept: dict, canon) -> torch.Tensor | None:
    p = kept.get("p")
    if p is None:
        return None
    if not model.is_cube:
        return p
    present = canon.valid[:, 0].flatten(-2).any(-1)  # (B, 6): the faces the model swept
    dense = torch.full((present.numel(), *p.shape[1:]), float("nan"), dtype=p.dtype, device=p.device)
    dense[present.reshape(-1).to(p.device)] = p
    dense = dense.reshape(*present.shape, *p.shape[1:])
    if model.config.release_compat:  # the release's faces are upside down (FovaDepth.forward)
        dense = dense.flip(-2)
    return dense


@torch.no_grad()
def predict(
    model: torch.nn.Module,
    views: Sequence[tuple[torch.Tensor, object, torch.Tensor]],
    *,
    normalise: bool | None = None,
) -> dict[str, torch.Tensor | None]:
    """Distance of the first view from all views, through `pipeline.predict_reference`.

    views: `(image (3, H, W) float32 [0, 1], camera, cam_to_world (4, 4))`, reference first.
    normalise: None (as the model was trained) or force baseline normalisation on/off.
    Returns `distance` `(H, W)` metres in the reference camera (the refined output warped back
    smoothly; the coarse one where the model has no refinement), `coarse` `(H, W)`, `confidence`
    `(H, W)` (CONFIDENCE; None for the cascade and 360MVSNet, which sweep several volumes), and `canonical` the
    canonical prediction (`(1, H', W')` ERP / `(6, 1, W', W')` cube) in metres.
    """
    if len(views) < 2:
        raise ValueError(f"views: need a reference and at least one source, got {len(views)}")
    device = next(model.parameters()).device
    for k, (img, cam, _) in enumerate(views):
        if img.shape[-2:] != (cam.height, cam.width):
            raise ValueError(
                f"view {k}: image is {tuple(img.shape[-2:])} (H, W) but its calibration is "
                f"{cam.height}x{cam.width}; resize the calibration with camera.resized(...)"
            )
    h, w = views[0][0].shape[-2:]
    if any(v[0].shape[-2:] != (h, w) for v in views):
        raise ValueError("views: all images must share one size in this version (resize them first)")
    sample = Sample(
        images=torch.stack([v[0] for v in views]),
        distances=None,
        cameras=[v[1] for v in views],
        cam_to_world=torch.stack([v[2] for v in views]),
        name="predict",
    )
    batch = collate_samples([sample])
    hook, kept = _winning_probability(model)
    try:
        pred = predict_reference(model, batch, device=device, normalise=normalise)
    finally:
        if hook is not None:
            hook.remove()
    canon, out = pred["canon"], pred["out"]
    confidence = None
    dense = _dense_confidence(model, kept, canon) if kept is not None else None
    if dense is not None:
        _, coarse_camera = canonical_cameras(model)
        c2w = canon.canon_to_world[:, 0].to(torch.float64)
        ref = batch.cam_to_world[:, 0].to(device=dense.device, dtype=torch.float64).clone()
        ref[:, :3, 3] = c2w[:, :3, 3]
        confidence = warp_from_canonical(dense, coarse_camera, batch.cameras[0], c2w, ref, "bilinear")[0, 0].cpu()
    final = out["refined"] if out["refined"] is not None else out["coarse"]
    scale = canon.baseline.to(final.dtype).view(-1, *([1] * (final.dim() - 1)))
    return {
        "distance": pred["refined"][0, 0].cpu(),
        "coarse": pred["coarse"][0, 0].cpu(),
        "confidence": confidence,
        "canonical": (final.float() * scale.float())[0].cpu(),
    }


def write_ply(path: Path, points: np.ndarray, colors: np.ndarray) -> None:
    """Binary little-endian PLY with float xyz and uchar rgb."""
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(points)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    rec = np.empty(len(points), dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    rec["p"] = points
    rec["c"] = colors
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(rec.tobytes())


def device_from_option(choice: str, option: str = "--device") -> torch.device:
    """A command line's device option -> torch.device; 'cuda' without a GPU names the option."""
    if choice == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"no CUDA device is available; use {option} cpu")
    return pick_device(choice)


def add_canonical_size_option(parser: argparse._ActionsContainer) -> None:
    """`--canonical-size H W` on `parser` (or an argument group): the canonical resolution a
    command runs a checkpoint at, each value a positive multiple of the model's stride."""

    def size(text: str) -> int:
        value = int(text)
        if value < STRIDE or value % STRIDE:
            raise argparse.ArgumentTypeError(f"H W must be positive multiples of {STRIDE}, got {value}")
        return value

    parser.add_argument(
        "--canonical-size", type=size, nargs=2, metavar=("H", "W"), default=None,
        help=f"canonical resolution to run at (multiples of {STRIDE}; for a cube H = W = the face); "
        "default the checkpoint's",
    )  # fmt: skip


def check_out_dir(out: str | Path) -> Path:
    """The output folder, checked before any work: an existing file there is an error."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is an existing file, not a folder")
    return out


def color_with_bar(values: np.ndarray, label: str) -> np.ndarray:
    """`(H, W)` metres -> BGR picture (turbo on inverse distance, 2nd-98th percentile) with a
    colour bar below it and its range written in metres."""
    ok = np.isfinite(values) & (values > 0)
    lo, hi = (float(np.percentile(values[ok], 2)), float(np.percentile(values[ok], 98))) if ok.any() else (1.0, 1.0)
    hi = max(hi, lo * (1 + 1e-6))
    img = colorize_distance(values, lo, hi)
    w = img.shape[1]
    bar_w = max(w, 240)
    ramp = np.geomspace(lo, hi, bar_w)[None].repeat(12, 0)
    bar = colorize_distance(ramp, lo, hi)
    strip = np.full((34, bar_w, 3), 255, np.uint8)
    strip[:12] = bar
    text = f"{label}: {lo:.2f} m (left) .. {hi:.2f} m (right)"
    cv2.putText(strip, text, (2, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    canvas = np.full((img.shape[0], bar_w, 3), 255, np.uint8)
    canvas[:, :w] = img
    return np.concatenate([canvas, strip], 0)


def world_points(result: dict, image: torch.Tensor, camera, pose: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """The reference's defined pixels as world points: `(N, 3)` float32 metres and `(N, 3)` uint8 RGB."""
    dist = result["distance"].numpy().astype(np.float64)
    dirs, ok = camera.unproject(camera.pixel_grid(dtype=torch.float64))
    dirs = torch.nn.functional.normalize(dirs, dim=-1).numpy()
    valid = ok.numpy() & np.isfinite(dist) & (dist > 0)
    pose = np.asarray(pose, dtype=np.float64)
    pts = (dirs[valid] * dist[valid][:, None]) @ pose[:3, :3].T + pose[:3, 3]
    colors = to_bgr(image)[..., ::-1][valid]
    return pts.astype(np.float32), np.ascontiguousarray(colors)


def write_outputs(
    out_dir: Path,
    result: dict,
    image: torch.Tensor,
    camera,
    pose: torch.Tensor,
    *,
    depth: str = "distance",
    png_scale: float = 1.0,
    extra: dict | None = None,
) -> dict:
    """The files of `OUTPUTS` into `out_dir`; returns what outputs.json holds.

    depth: "distance" (along the ray) or "z" (along the camera's optical axis).
    png_scale: millimetres per unit of the 16-bit PNG (1: millimetres, up to 65.535 m).
    """
    if depth not in ("distance", "z"):
        raise ValueError(f"depth must be 'distance' or 'z', got {depth!r}")
    if not (png_scale > 0 and math.isfinite(png_scale)):
        raise ValueError(f"png_scale must be a finite number > 0, got {png_scale}")
    out_dir.mkdir(parents=True, exist_ok=True)
    dist = result["distance"].numpy().astype(np.float64)
    pix = camera.pixel_grid(dtype=torch.float64)
    dirs, ok = camera.unproject(pix)
    dirs = torch.nn.functional.normalize(dirs, dim=-1).numpy()
    valid = ok.numpy() & np.isfinite(dist) & (dist > 0)
    q = "distance" if depth == "distance" else "z_depth"
    values = np.where(valid, dist if depth == "distance" else dist * dirs[..., 2], np.nan).astype(np.float32)
    np.save(out_dir / f"{q}.npy", values)
    units = np.where(valid, values * 1000.0 / png_scale, 0.0)
    clipped = int((units > 65535).sum())
    cv2.imwrite(str(out_dir / f"{q}_mm.png"), np.clip(np.round(units), 0, 65535).astype(np.uint16))
    label = "distance" if depth == "distance" else "z-depth"
    cv2.imwrite(str(out_dir / f"{q}_color.png"), color_with_bar(values, label))
    cv2.imwrite(str(out_dir / "valid.png"), (valid * 255).astype(np.uint8))
    if result.get("confidence") is not None:
        conf = np.where(valid, result["confidence"].numpy(), np.nan).astype(np.float32)
        np.save(out_dir / "confidence.npy", conf)
        cv2.imwrite(str(out_dir / "confidence.png"), np.round(np.nan_to_num(conf, nan=0.0) * 255).astype(np.uint8))
    canon = result["canonical"].numpy().astype(np.float32)
    np.save(out_dir / "canonical_distance.npy", canon)
    cv2.imwrite(str(out_dir / "canonical_distance.png"), colorize_distance(canonical_picture(canon)))
    write_ply(out_dir / "points.ply", *world_points(result, image, camera, pose))
    meta = {
        "depth": q,
        "units": "metres",
        "png": {"file": f"{q}_mm.png", "millimetres_per_unit": png_scale, "max_metres": 65.535 * png_scale},
        "clipped_pixels": clipped,
        "valid_pixels": int(valid.sum()),
        "confidence": CONFIDENCE if result.get("confidence") is not None else None,
        "files": {k.format(q=q): v for k, v in OUTPUTS.items()},
        **(extra or {}),
    }
    (out_dir / "outputs.json").write_text(json.dumps(meta, indent=2))
    return meta
