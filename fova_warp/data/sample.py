"""The one sample structure every dataset returns, and its batch.

A `Sample` holds V views of one multi-view group, view 0 the reference: images, optional
distance maps (range along the ray in metres, NaN where unknown; never z-depth), one camera per
view and the views' `cam_to_world` poses. `collate_samples` stacks samples into a `Batch` (use
it as a DataLoader's `collate_fn`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from fova_warp.cameras import Camera


@dataclass
class Sample:
    """One multi-view group.

    images: (V, 3, H, W) float32 in [0, 1].
    distances: (V, 1, H, W) float32 metres along the ray, NaN = unknown; or None.
    cameras: list of V cameras (fova_warp.cameras), each of size W x H.
    cam_to_world: (V, 4, 4) float64.
    name: identifies the group (dataset-specific, unique within a dataset).
    """

    images: torch.Tensor
    distances: torch.Tensor | None
    cameras: list[Any]
    cam_to_world: torch.Tensor
    name: str

    def __post_init__(self) -> None:
        im = self.images
        if not isinstance(im, torch.Tensor) or im.ndim != 4 or im.shape[1] != 3:
            raise ValueError(f"images: expected a (V, 3, H, W) tensor, got {_shape(im)}")
        if im.dtype != torch.float32:
            raise TypeError(f"images: expected float32, got {im.dtype}")
        v, _, h, w = im.shape
        if self.distances is not None:
            d = self.distances
            if not isinstance(d, torch.Tensor) or tuple(d.shape) != (v, 1, h, w):
                raise ValueError(f"distances: expected ({v}, 1, {h}, {w}) or None, got {_shape(d)}")
            if d.dtype != torch.float32:
                raise TypeError(f"distances: expected float32, got {d.dtype}")
        if not isinstance(self.cameras, list) or len(self.cameras) != v:
            raise ValueError(
                f"cameras: expected a list of {v} cameras, got {type(self.cameras).__name__} "
                f"of length {len(self.cameras) if hasattr(self.cameras, '__len__') else '?'}"
            )
        for i, cam in enumerate(self.cameras):
            size = (getattr(cam, "width", None), getattr(cam, "height", None))
            if type(cam).__name__ == "Cube":
                raise ValueError(f"cameras[{i}]: a Sample holds image cameras, not Cube")
            if size != (w, h):
                raise ValueError(f"cameras[{i}]: expected a {w}x{h} camera to match images, got {size[0]}x{size[1]}")
        T = self.cam_to_world
        if not isinstance(T, torch.Tensor) or tuple(T.shape) != (v, 4, 4):
            raise ValueError(f"cam_to_world: expected ({v}, 4, 4), got {_shape(T)}")
        if T.dtype != torch.float64:
            raise TypeError(f"cam_to_world: expected float64, got {T.dtype}")
        if not isinstance(self.name, str):
            raise TypeError(f"name: expected str, got {type(self.name).__name__}")

    @property
    def num_views(self) -> int:
        return int(self.images.shape[0])


@dataclass
class Batch:
    """B samples of V views each.

    images: (B, V, 3, H, W) float32; distances: (B, V, 1, H, W) float32 or None;
    cameras: cameras[view][batch]; cam_to_world: (B, V, 4, 4) float64; names: B strings.
    """

    images: torch.Tensor
    distances: torch.Tensor | None
    cameras: list[list[Any]]
    cam_to_world: torch.Tensor
    names: list[str]

    def to(self, device: Any) -> Batch:
        """Tensors moved to `device` (cameras are device-free)."""
        return Batch(
            images=self.images.to(device),
            distances=None if self.distances is None else self.distances.to(device),
            cameras=self.cameras,
            cam_to_world=self.cam_to_world.to(device),
            names=list(self.names),
        )


def collate_samples(samples: list[Sample]) -> Batch:
    """Stack samples with equal view count and image size into a Batch.

    If only some samples carry distances, the others get all-NaN maps (unknown); if none do,
    distances is None.
    """
    if not isinstance(samples, (list, tuple)) or not samples:
        raise ValueError("samples: expected a non-empty list of Sample")
    for i, s in enumerate(samples):
        if not isinstance(s, Sample):
            raise TypeError(f"samples[{i}]: expected Sample, got {type(s).__name__}")
    shape = tuple(samples[0].images.shape)
    for i, s in enumerate(samples):
        if tuple(s.images.shape) != shape:
            raise ValueError(
                f"samples[{i}] ({s.name!r}): images {tuple(s.images.shape)} differ from samples[0]'s {shape}; "
                "a batch needs equal view counts and image sizes"
            )
    v, _, h, w = shape
    if all(s.distances is None for s in samples):
        distances = None
    else:
        distances = torch.stack(
            [s.distances if s.distances is not None else torch.full((v, 1, h, w), float("nan")) for s in samples]
        )
    return Batch(
        images=torch.stack([s.images for s in samples]),
        distances=distances,
        cameras=[[s.cameras[k] for s in samples] for k in range(v)],
        cam_to_world=torch.stack([s.cam_to_world for s in samples]),
        names=[s.name for s in samples],
    )


def depth_to_distance(depth: torch.Tensor, camera: Camera) -> torch.Tensor:
    """z-depth (..., H, W) along the optical axis -> distance along each pixel's ray, same shape.

    Zero, negative or non-finite depths and pixels the camera cannot see become NaN. Works for
    any image camera whose rays have z > 0 where depth is defined (pinhole, radial-tangential).
    """
    if depth.shape[-2:] != (camera.height, camera.width):
        raise ValueError(
            f"depth: expected (..., {camera.height}, {camera.width}) to match the camera, got {tuple(depth.shape)}"
        )
    dirs, ok = camera.unproject(camera.pixel_grid(dtype=torch.float64, device=depth.device))
    z = dirs[..., 2]
    ok = ok & (z > 1e-9)
    scale = torch.where(ok, 1.0 / torch.where(ok, z, torch.ones_like(z)), torch.full_like(z, float("nan")))
    d = depth.to(torch.float64) * scale
    good = torch.isfinite(depth) & (depth > 0)
    return torch.where(good, d, torch.full_like(d, float("nan"))).to(torch.float32)


def _shape(x: Any) -> str:
    return str(tuple(x.shape)) if isinstance(x, torch.Tensor) else type(x).__name__
