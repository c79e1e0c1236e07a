"""Distance for a user's reference image from calibrated source views: the library behind
`python -m fova_warp.predict` (reading images and poses, the prediction, the output files).

Any camera model of `fova_warp.cameras` works for any view (a fisheye reference with pinhole
sources, say); calibrations may be our YAML or KITTI-360/COLMAP/plain-intrinsics files. Poses are
4x4 (or 3x4) `cam_to_world` text files in the OpenCV camera convention. Writes, for the reference
camera: `distance.npy` (float32 metres, NaN unknown), `distance_mm.png` (16-bit millimetres, 0
unknown), `distance_color.png`, `points.ply` (coloured, world frame), and the canonical prediction
`canonical_distance.npy` / `canonical_distance.png`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from fova_warp.data.sample import Sample, collate_samples
from fova_warp.figures import canonical_picture, colorize_distance, to_bgr
from fova_warp.pipeline import canonical_camera, full_size_prediction, to_canonical, to_reference_camera


def read_image(path: str | Path) -> torch.Tensor:
    """An image file -> `(3, H, W)` float32 RGB in [0, 1]; a missing or corrupt file names itself."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image {path} does not exist")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"image {path} could not be decoded (corrupt or not an image)")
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


@torch.no_grad()
def predict(
    model: torch.nn.Module,
    views: Sequence[tuple[torch.Tensor, object, torch.Tensor]],
    *,
    canonical: str,
    height: int,
    width: int,
    normalise: bool = True,
) -> dict[str, torch.Tensor]:
    """Distance of the first view from all views.

    views: `(image (3, H, W) float32 [0, 1], camera, cam_to_world (4, 4))`, reference first.
    Returns `distance` `(H, W)` metres in the reference camera and `canonical` the canonical
    prediction (`(1, H', W')` ERP / `(6, 1, W', W')` cube) in metres.
    """
    if len(views) < 2:
        raise ValueError(f"views: need a reference and at least one source, got {len(views)}")
    device = next(model.parameters()).device
    images = []
    for k, (img, cam, _) in enumerate(views):
        if img.shape[-2:] != (cam.height, cam.width):
            raise ValueError(
                f"view {k}: image is {tuple(img.shape[-2:])} (H, W) but its calibration is "
                f"{cam.height}x{cam.width}; resize the calibration with camera.resized(...)"
            )
        images.append(img)
    h, w = images[0].shape[-2:]
    if any(im.shape[-2:] != (h, w) for im in images):
        # views of different sizes travel as separate samples would; pad sources into the reference size
        raise ValueError("views: all images must share one size in this version (resize them first)")
    sample = Sample(
        images=torch.stack(images),
        distances=None,
        cameras=[v[1] for v in views],
        cam_to_world=torch.stack([v[2] for v in views]),
        name="predict",
    )
    batch = collate_samples([sample])
    camera = canonical_camera(canonical, height, width)
    canon = to_canonical(batch, camera, era=False, normalise=normalise, device=device)
    out = model(canon.images, canon.valid, canon.canon_to_world)
    refined = full_size_prediction(out).float()
    distance = to_reference_camera(refined, camera, batch, canon)[0, 0].cpu()
    canonical_map = (refined * canon.baseline.to(refined.dtype).view(-1, *([1] * (refined.dim() - 1))))[0].cpu()
    return {"distance": distance, "canonical": canonical_map}


def write_outputs(out_dir: Path, result: dict[str, torch.Tensor], image: torch.Tensor, camera, pose) -> None:
    """The files listed in the module docstring."""
    out_dir.mkdir(parents=True, exist_ok=True)
    dist_map = result["distance"].numpy().astype(np.float32)
    np.save(out_dir / "distance.npy", dist_map)
    mm = np.where(np.isfinite(dist_map), np.clip(dist_map * 1000.0, 0, 65535), 0).astype(np.uint16)
    cv2.imwrite(str(out_dir / "distance_mm.png"), mm)
    cv2.imwrite(str(out_dir / "distance_color.png"), colorize_distance(dist_map))
    canon = result["canonical"].numpy().astype(np.float32)
    np.save(out_dir / "canonical_distance.npy", canon)
    cv2.imwrite(str(out_dir / "canonical_distance.png"), colorize_distance(canonical_picture(canon)))
    pix = camera.pixel_grid(dtype=torch.float64)
    dirs, ok = camera.unproject(pix)
    valid = ok.numpy() & np.isfinite(dist_map)
    pts_cam = dirs.numpy() * dist_map[..., None]
    pose = pose.numpy()
    pts = pts_cam @ pose[:3, :3].T + pose[:3, 3]
    colors = (to_bgr(image)[..., ::-1]).reshape(-1, 3)
    write_ply(out_dir / "points.ply", pts[valid].astype(np.float32), colors[valid.reshape(-1)])
