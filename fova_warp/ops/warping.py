"""Torch ops over kernels/warping.py: images warped between camera models, ERA, canonical views.

`warp_image` is paper Eq. 1 for any pair of image cameras, cube maps included; `warp_to_canonical`
and `warp_from_canonical` build the rotation between a camera and the canonical representation
from poses; `era_rotations` draws the extrinsic rotation augmentation. Rotations about the camera
centre leave ranges unchanged, so distance maps are copied (nearest), never rescaled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
import warp as wp

from fova_warp._warp import cpu_parts, launch_parallel, launch_tensors, part_bounds, torch_stream, wp_device
from fova_warp.cameras import Camera, Cube, Equirect
from fova_warp.checks import check_tensor
from fova_warp.kernels import cameras as _kcam
from fova_warp.kernels import warping as _k
from fova_warp.ops.sampling import mode_flag

__all__ = ["CanonicalView", "era_rotations", "warp_image", "warp_to_canonical", "warp_from_canonical"]

_MAT33 = {torch.float32: wp.mat33f, torch.float64: wp.mat33d}
_ROTATION_TOL = 1e-4  # float32 poses composed a few times stay well inside this
_FLOATS = (torch.float32, torch.float64)
CPU_MIN_PIXELS = 4096  # destination pixels per CPU band below which one more band costs more than it saves


# ------------------------------------------------------------------------------ input checks


def check_rotations(name: str, rot: Any, batch: int) -> torch.Tensor:
    """(batch, 3, 3) finite proper rotations (R R^T = I, det 1 within 1e-4), else ValueError."""
    check_tensor(name, rot, (batch, 3, 3), dtypes=_FLOATS)
    r = rot.detach().double()
    if not torch.isfinite(r).all():
        raise ValueError(f"{name} must be finite")
    err = (r @ r.transpose(-1, -2) - torch.eye(3, dtype=r.dtype, device=r.device)).abs().amax()
    if err > _ROTATION_TOL or (torch.linalg.det(r) - 1).abs().amax() > _ROTATION_TOL:
        raise ValueError(f"{name} must hold rotation matrices (orthonormal, det 1); max |R R^T - I| = {err:.3g}")
    return rot


def check_poses(name: str, pose: Any, batch: int) -> torch.Tensor:
    """(batch, 4, 4) finite rigid transforms with last row (0, 0, 0, 1), else ValueError."""
    check_tensor(name, pose, (batch, 4, 4), dtypes=_FLOATS)
    if not torch.isfinite(pose).all():
        raise ValueError(f"{name} must be finite")
    last = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=pose.dtype, device=pose.device)
    if (pose[:, 3] - last).abs().amax() > _ROTATION_TOL:
        raise ValueError(f"{name} must be rigid 4x4 transforms with last row (0, 0, 0, 1)")
    check_rotations(f"{name}[:, :3, :3]", pose[:, :3, :3], batch)
    return pose


@dataclass(frozen=True)
class _CameraBatch:
    model: int  # kernel model id; MODEL_CUBE for a cube map
    width: int
    height: int
    cameras: tuple

    @property
    def is_cube(self) -> bool:
        return self.model == int(_k.MODEL_CUBE)

    def params(self, batch: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """(batch, NUM_PARAMS) rows of the kernels' per-sample intrinsics."""
        if self.is_cube:
            return torch.zeros((batch, _kcam.NUM_PARAMS), dtype=dtype, device=device)
        rows = torch.stack([c.params(dtype, device) for c in self.cameras])
        return rows.expand(batch, -1).contiguous() if len(self.cameras) == 1 else rows


def _camera_batch(name: str, camera: Any) -> _CameraBatch:
    """One camera or a list of cameras of one class and size -> their kernel description."""
    cams = tuple(camera) if isinstance(camera, (list, tuple)) else (camera,)
    if not cams:
        raise ValueError(f"{name} must be a camera or a non-empty list of cameras")
    cls = type(cams[0])
    if any(type(c) is not cls for c in cams):
        raise TypeError(f"{name} must all be of one class, got {sorted({type(c).__name__ for c in cams})}")
    if isinstance(cams[0], Cube):
        model = int(_k.MODEL_CUBE)
    elif isinstance(cams[0], Camera):
        model = int(cams[0].model_id)
    else:
        raise TypeError(f"{name} must be an image camera (fova_warp.cameras) or a Cube, got {cls.__name__}")
    sizes = {(c.width, c.height) for c in cams}
    if len(sizes) != 1:
        raise ValueError(f"{name} must all have one size, got {sorted(sizes)}")
    (w, h) = sizes.pop()
    return _CameraBatch(model, w, h, cams)


# ---------------------------------------------------------------------------------- the op


@torch.library.custom_op("fova_warp::warp_image", mutates_args=())
def _warp_image(
    src: torch.Tensor,
    src_prm: torch.Tensor,
    dst_prm: torch.Tensor,
    dst_to_src: torch.Tensor,
    src_model: int,
    dst_model: int,
    dst_height: int,
    dst_width: int,
    nearest: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    planes = dst_to_src.shape[0] * (6 if dst_model == int(_k.MODEL_CUBE) else 1)
    out = torch.empty((planes, src.shape[1], dst_height, dst_width), dtype=src.dtype, device=src.device)
    valid = torch.empty((planes, dst_height, dst_width), dtype=torch.bool, device=src.device)
    if valid.numel() == 0:
        return out, valid
    inputs = [src, src_model, src_prm, dst_model, dst_prm, (dst_to_src, _MAT33[src.dtype]), nearest]
    outputs = [out, valid]
    # on the CPU, bands of destination rows in parallel on torch's threads (each writes its own)
    bands = cpu_parts(src.device, valid.numel(), CPU_MIN_PIXELS, dst_height)
    rows = part_bounds(dst_height, bands)
    launches = [((planes, rows[k + 1] - rows[k], dst_width), [*inputs, rows[k]], outputs) for k in range(bands)]
    with torch_stream(src):
        launch_parallel(_k.warp_image_fwd, launches, wp_device(src))
    return out, valid


@_warp_image.register_fake
def _(src, src_prm, dst_prm, dst_to_src, src_model, dst_model, dst_height, dst_width, nearest):
    planes = dst_to_src.shape[0] * (6 if dst_model == int(_k.MODEL_CUBE) else 1)
    return (
        src.new_empty((planes, src.shape[1], dst_height, dst_width)),
        src.new_empty((planes, dst_height, dst_width), dtype=torch.bool),
    )


@torch.library.custom_op("fova_warp::warp_image_backward", mutates_args=())
def _warp_image_backward(
    grad_out: torch.Tensor,
    src_prm: torch.Tensor,
    dst_prm: torch.Tensor,
    dst_to_src: torch.Tensor,
    src_model: int,
    dst_model: int,
    src_planes: int,
    src_height: int,
    src_width: int,
    nearest: int,
) -> torch.Tensor:
    shape = (src_planes, grad_out.shape[1], src_height, src_width)
    grad = torch.zeros(shape, dtype=grad_out.dtype, device=grad_out.device)
    if grad_out.numel() == 0:
        return grad
    with torch_stream(grad_out):
        launch_tensors(
            _k.warp_image_bwd,
            (grad_out.shape[0], grad_out.shape[2], grad_out.shape[3]),
            [grad_out, src_model, src_prm, dst_model, dst_prm, (dst_to_src, _MAT33[grad_out.dtype]), nearest, grad],
            wp_device(grad_out),
        )
    return grad


@_warp_image_backward.register_fake
def _(grad_out, src_prm, dst_prm, dst_to_src, src_model, dst_model, src_planes, src_height, src_width, nearest):
    return grad_out.new_empty((src_planes, grad_out.shape[1], src_height, src_width))


def _warp_setup(ctx, inputs, output):
    src, src_prm, dst_prm, dst_to_src, src_model, dst_model, _, _, nearest = inputs
    ctx.save_for_backward(src_prm, dst_prm, dst_to_src)
    ctx.args = (src_model, dst_model, src.shape[0], src.shape[2], src.shape[3], nearest)


def _warp_backward(ctx, grad_out, _grad_valid):
    src_prm, dst_prm, dst_to_src = ctx.saved_tensors
    src_model, dst_model, planes, h, w, nearest = ctx.args
    grad = _warp_image_backward(
        grad_out.contiguous(), src_prm, dst_prm, dst_to_src, src_model, dst_model, planes, h, w, nearest
    )
    return grad, None, None, None, None, None, None, None, None


_warp_image.register_autograd(_warp_backward, setup_context=_warp_setup)


def warp_image(
    image: torch.Tensor,
    src_camera: Any,
    dst_camera: Any,
    dst_to_src: torch.Tensor | None = None,
    mode: str = "bilinear",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp an image seen by `src_camera` into `dst_camera` (paper Eq. 1), rotating rays by `dst_to_src`.

    image: (B, C, H, W) float16/32/64 of the source camera's size, or (B, 6, C, W, W) when the
        source is a Cube (float16 is computed in float32).
    src_camera, dst_camera: an image camera of fova_warp.cameras or a Cube (not a Sphere), or a
        list of B cameras of one class and size (per-sample intrinsics).
    dst_to_src: (B, 3, 3) rotation taking destination-camera rays into the source camera
        (R_src^T R_dst with cam_to_world rotations); None is the identity.
    mode: "bilinear" for colour, "nearest" for distance maps (ranges are copied unchanged:
        rotation about the centre keeps them).
    Returns (warped, valid): warped (B, C, H', W') of image's dtype, or (B, 6, C, W', W') for a
    Cube destination, NaN where the ray leaves the source's field of view or image; valid
    (B, H', W') / (B, 6, W', W') bool. Differentiable w.r.t. image.
    """
    src = _camera_batch("src_camera", src_camera)
    dst = _camera_batch("dst_camera", dst_camera)
    if src.is_cube:
        check_tensor("image", image, (None, 6, None, src.width, src.width))
    else:
        check_tensor("image", image, (None, None, src.height, src.width))
    if src.model == int(_kcam.MODEL_ERP) and src.width % 2:
        raise ValueError(f"src_camera: an Equirect source needs an even width (taps over a pole), got {src.width}")
    batch = image.shape[0]
    for name, cams in (("src_camera", src), ("dst_camera", dst)):
        if len(cams.cameras) not in (1, batch):
            n = len(cams.cameras)
            raise ValueError(f"{name} must be one camera or a list of {batch} (the batch size), got {n}")
    nearest = mode_flag(mode)
    if dst_to_src is None:
        rot = torch.eye(3, dtype=image.dtype, device=image.device).expand(batch, 3, 3)
    else:
        rot = check_rotations("dst_to_src", dst_to_src, batch)
        if rot.device != image.device:
            raise ValueError(f"dst_to_src must be on {image.device} like image, got {rot.device}")
    if image.dtype == torch.float16:
        warped, valid = warp_image(image.float(), src_camera, dst_camera, dst_to_src, mode)
        return warped.half(), valid
    dtype, device = image.dtype, image.device
    planes = image.reshape(-1, *image.shape[-3:]) if src.is_cube else image
    warped, valid = _warp_image(
        planes,
        src.params(batch, dtype, device),
        dst.params(batch, dtype, device),
        rot.detach().to(dtype).contiguous(),
        src.model,
        dst.model,
        dst.height,
        dst.width,
        nearest,
    )
    if dst.is_cube:
        return warped.reshape(batch, 6, *warped.shape[1:]), valid.reshape(batch, 6, *valid.shape[1:])
    return warped, valid


# ------------------------------------------------------------------------------------- ERA


def era_rotations(
    n: int,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
    device: Any = "cpu",
    *,
    identity: bool = False,
) -> torch.Tensor:
    """(n, 3, 3) rotations drawn Haar-uniformly on SO(3), one per view (extrinsic rotation augmentation).

    Unit quaternions from normalised 4-D Gaussians are uniform on S^3, whose image in SO(3) is
    the Haar measure. `generator` (a torch.Generator on any device) makes the draw repeatable.
    identity=True returns identity matrices instead, for evaluation; note that warp_to_canonical's
    canon_to_world_rotation=None (canonical frame aligned with each camera, the paper's evaluation
    set-up) is what evaluation normally wants.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise ValueError(f"n must be a non-negative int, got {n!r}")
    if dtype not in _FLOATS:
        raise TypeError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
    if identity:
        return torch.eye(3, dtype=dtype, device=device).repeat(n, 1, 1)
    gen_device = generator.device if generator is not None else "cpu"
    q = torch.randn((n, 4), generator=generator, dtype=torch.float64, device=gen_device)
    q = q / q.norm(dim=1, keepdim=True).clamp_min(1e-300)
    w, x, y, z = q.unbind(1)
    rot = torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=1,
    ).reshape(n, 3, 3)
    return rot.to(dtype=dtype, device=device)


# ---------------------------------------------------------------------------- canonical views


@dataclass(frozen=True)
class CanonicalView:
    """A camera's image warped into the canonical representation.

    image: (B, C, H, W) ERP or (B, 6, C, W, W) cube, NaN outside the camera's field of view.
    distance: (B, 1, H, W) / (B, 6, 1, W, W) ranges (nearest-warped, unchanged), or None.
    valid: (B, H, W) / (B, 6, W, W) bool.
    canon_to_world: (B, 4, 4) float64 pose of the canonical frame: the requested rotation with
        the camera's translation (the camera centre is the canonical centre).
    """

    image: torch.Tensor
    distance: torch.Tensor | None
    valid: torch.Tensor
    canon_to_world: torch.Tensor


def _check_canonical(name: str, canonical: Any) -> None:
    if not isinstance(canonical, (Equirect, Cube)):
        raise TypeError(f"{name} must be an Equirect or a Cube camera, got {type(canonical).__name__}")


def warp_to_canonical(
    image: torch.Tensor,
    distance: torch.Tensor | None,
    camera: Any | Sequence[Any],
    cam_to_world: torch.Tensor,
    canonical: Any,
    canon_to_world_rotation: torch.Tensor | None = None,
) -> CanonicalView:
    """Warp a camera's image (bilinear) and distance map (nearest) into the canonical ERP or cube.

    image: (B, C, H, W) float (usually C = 3, in [0, 1]) of the camera's size.
    distance: (B, 1, H, W) ranges along the ray (NaN = unknown), or None.
    camera: the image camera, or a list of B of one class (per-sample intrinsics).
    cam_to_world: (B, 4, 4) float32/64 poses.
    canonical: an Equirect or a Cube camera.
    canon_to_world_rotation: (B, 3, 3) canonical -> world rotations (e.g. era_rotations(B)), or
        None for a canonical frame aligned with each camera (evaluation).
    Returns a CanonicalView; its canon_to_world is float64.
    """
    check_tensor("image", image, (None, None, None, None))
    batch = image.shape[0]
    if distance is not None:
        check_tensor("distance", distance, (batch, 1, image.shape[2], image.shape[3]), device=image.device)
    _check_canonical("canonical", canonical)
    pose = check_poses("cam_to_world", cam_to_world, batch).detach().double()
    rot_cam = pose[:, :3, :3]
    if canon_to_world_rotation is None:
        rot_canon = rot_cam
    else:
        rot_canon = check_rotations("canon_to_world_rotation", canon_to_world_rotation, batch).detach()
        rot_canon = rot_canon.to(dtype=torch.float64, device=pose.device)
    canon_to_world = torch.eye(4, dtype=torch.float64, device=pose.device).repeat(batch, 1, 1)
    canon_to_world[:, :3, :3] = rot_canon
    canon_to_world[:, :3, 3] = pose[:, :3, 3]
    dst_to_src = (rot_cam.transpose(1, 2) @ rot_canon).to(image.device)
    warped, valid = warp_image(image, camera, canonical, dst_to_src, "bilinear")
    warped_distance = None
    if distance is not None:
        warped_distance, _ = warp_image(distance, camera, canonical, dst_to_src, "nearest")
    return CanonicalView(warped, warped_distance, valid, canon_to_world)


def warp_from_canonical(
    canon_map: torch.Tensor,
    canonical: Any,
    camera: Any | Sequence[Any],
    canon_to_world: torch.Tensor,
    cam_to_world: torch.Tensor,
    mode: str = "nearest",
) -> torch.Tensor:
    """Warp a canonical map (e.g. a predicted distance) back into the original camera, fisheye included.

    canon_map: (B, C, H, W) ERP or (B, 6, C, W, W) cube of `canonical`'s size.
    canonical: the Equirect or Cube it lives in; camera: the target image camera(s).
    canon_to_world, cam_to_world: (B, 4, 4) poses sharing their translation (the canonical frame
        is centred on the camera), else ValueError.
    mode: "nearest" (default, for distances: ranges are unchanged by the rotation) or "bilinear".
    Returns (B, C, H', W') in the camera's image, NaN at pixels the camera cannot unproject
    (outside a fisheye's image circle) and wherever the map itself is NaN. ERP and cube cover
    the whole sphere, so there is no other invalid case and no separate mask.
    """
    _check_canonical("canonical", canonical)
    lead = (None, 6, None, None, None) if isinstance(canonical, Cube) else (None,) * 4
    check_tensor("canon_map", canon_map, lead)
    batch = canon_map.shape[0]
    canon = check_poses("canon_to_world", canon_to_world, batch).detach().double()
    pose = check_poses("cam_to_world", cam_to_world, batch).detach().double().to(canon.device)
    gap = (canon[:, :3, 3] - pose[:, :3, 3]).norm(dim=1)
    scale = 1.0 + pose[:, :3, 3].norm(dim=1)
    if (gap > 1e-6 * scale).any():
        raise ValueError(
            "canon_to_world and cam_to_world must share their translation (the canonical frame is "
            f"centred on the camera); max gap {gap.max().item():.3g}"
        )
    dst_to_src = (canon[:, :3, :3].transpose(1, 2) @ pose[:, :3, :3]).to(canon_map.device)
    warped, _ = warp_image(canon_map, canonical, camera, dst_to_src, mode)
    return warped
