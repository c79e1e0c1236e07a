"""Top-bottom rectification of two views into ERPs, as MODE needs them (supplementary, "ERP
Rectification for MODE").

Both views are warped (paper Eq. 1, `warp_image`) into ERPs sharing one rotation R-hat whose
y axis (the ERP's polar axis) is the baseline: the cameras then stand on top of each other, the
epipoles sit at the poles and every epipolar curve is a meridian (one column, constant u).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from fova_warp.cameras import Cube, Equirect
from fova_warp.ops.sampling import check_tensor
from fova_warp.ops.warping import check_poses, warp_image

__all__ = ["rectify_erp_pair", "rectification_rotation"]

_DEGENERATE = 1e-6  # |component of the optical axis orthogonal to the baseline| below which we fall back


def rectification_rotation(cam_to_world: torch.Tensor) -> torch.Tensor:
    """R-hat = [r0, r1, r2] `(B, 3, 3)` float64 for a pair of poses `(B, 2, 4, 4)`.

    r1 = (t1 - t0) / |t1 - t0| (the camera y axis along the baseline), r2 the reference's optical
    axis made orthogonal to r1 (the supplementary allows any orthogonal vector; this one keeps
    the rectified ERP's centre column looking where the reference camera looks; when the
    baseline is along that axis, the reference's x axis is used), r0 = r1 x r2.
    """
    check_tensor("cam_to_world", cam_to_world, (None, 2, 4, 4), dtypes=(torch.float32, torch.float64))
    pose = cam_to_world.detach().double()
    baseline = pose[:, 1, :3, 3] - pose[:, 0, :3, 3]
    length = baseline.norm(dim=-1, keepdim=True)
    if not bool((torch.isfinite(length) & (length > 0)).all()):
        raise ValueError("cam_to_world: the two views must be at distinct, finite positions (a baseline > 0)")
    r1 = baseline / length

    def orthogonal_part(axis: int) -> tuple[torch.Tensor, torch.Tensor]:
        a = pose[:, 0, :3, axis]
        c = a - (a * r1).sum(-1, keepdim=True) * r1
        return c, c.norm(dim=-1, keepdim=True)

    (z, z_norm), (x, x_norm) = orthogonal_part(2), orthogonal_part(0)
    r2 = torch.where(z_norm > _DEGENERATE, z / z_norm.clamp(min=1e-300), x / x_norm.clamp(min=1e-300))
    r0 = torch.linalg.cross(r1, r2)
    return torch.stack([r0, r1, r2], dim=-1)


def rectify_erp_pair(
    images: torch.Tensor | Sequence[torch.Tensor],
    cameras: Sequence[Any],
    cam_to_world: torch.Tensor,
    erp: Equirect | None = None,
    mode: str = "bilinear",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Warp a reference and a source view into top-bottom rectified ERPs.

    images: `(B, 2, C, H, W)` float, or two `(B, C, H_i, W_i)` tensors (views of different sizes),
        each in its own camera.
    cameras: two entries (reference, source), each an image camera of `fova_warp.cameras`
        (fisheye, pinhole, ERP, ...; not a Cube) or a list of B of one class (as `Batch.cameras`).
    cam_to_world: `(B, 2, 4, 4)` float32/64 poses of the two cameras.
    erp: the rectified ERP (default: the reference's size when it is an Equirect, else
        `Equirect(2 H, H)` with H the reference image's height).
    mode: "bilinear" for images, "nearest" for distance maps (ranges are unchanged by rotation).
    Returns:
      rectified: `(B, 2, C, H', W')` of images' dtype, NaN where a camera saw nothing;
      rectified cam_to_world: `(B, 2, 4, 4)` float64, both rotations R-hat, translations kept;
      R_hat: `(B, 3, 3)` float64 (`rectification_rotation`).
    In the rectified frames the source sits on the reference's +y axis (one ERP column below
    it), so the matches of a reference pixel lie on its own meridian of the source ERP.
    """
    if isinstance(images, torch.Tensor):
        check_tensor("images", images, (None, 2, None, None, None))
        views = [images[:, 0], images[:, 1]]
    elif isinstance(images, Sequence) and len(images) == 2:
        views = [check_tensor(f"images[{i}]", t, (None, None, None, None)) for i, t in enumerate(images)]
    else:
        raise TypeError("images must be a (B, 2, C, H, W) tensor or a sequence of two (B, C, H, W) tensors")
    batch = views[0].shape[0]
    if views[1].shape[:2] != views[0].shape[:2]:
        raise ValueError(
            f"images: both views need the same batch size and channels, got {tuple(views[0].shape)}, "
            f"{tuple(views[1].shape)}"
        )
    if isinstance(cameras, (str, bytes)) or not isinstance(cameras, Sequence) or len(cameras) != 2:
        raise ValueError("cameras must hold two entries (reference, source), each a camera or a list of B")
    for i, cam in enumerate(cameras):
        if any(isinstance(c, Cube) for c in (cam if isinstance(cam, (list, tuple)) else [cam])):
            raise TypeError(f"cameras[{i}] must be an image camera, not a Cube")
    check_tensor("cam_to_world", cam_to_world, (batch, 2, 4, 4), dtypes=(torch.float32, torch.float64))
    for i in range(2):
        check_poses(f"cam_to_world[:, {i}]", cam_to_world[:, i], batch)
    if erp is None:
        ref = cameras[0][0] if isinstance(cameras[0], (list, tuple)) else cameras[0]
        h = views[0].shape[-2]
        erp = Equirect(ref.width, ref.height) if isinstance(ref, Equirect) else Equirect(2 * h, h)
    elif not isinstance(erp, Equirect):
        raise TypeError(f"erp must be an Equirect camera or None, got {type(erp).__name__}")

    r_hat = rectification_rotation(cam_to_world)
    pose = cam_to_world.detach().double().to(r_hat.device)
    rectified = []
    for i, view in enumerate(views):
        # Eq. 1 with R' = R-hat: a rectified ray d goes to R_i^T R-hat d in camera i.
        dst_to_src = pose[:, i, :3, :3].transpose(1, 2) @ r_hat
        warped, _ = warp_image(view, cameras[i], erp, dst_to_src.to(view.device), mode)
        rectified.append(warped)
    rect_pose = pose.clone()
    rect_pose[:, :, :3, :3] = r_hat[:, None]
    return torch.stack(rectified, dim=1), rect_pose, r_hat
