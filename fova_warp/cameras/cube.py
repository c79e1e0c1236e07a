"""Cube-map camera in torch: a "pixel" is (face index, a, b) with (a, b) normalised face coordinates.

Faces +X, -X, +Y, -Y, +Z, -Z, each an upright 90 degree pinhole view (docs/conventions.md's table); a
direction equally close to several faces belongs to the lowest face index. The same math runs
in the kernels as `kernels/spherical.py`'s cube functions (the tests pin the agreement).
"""

from __future__ import annotations

from typing import Any

import torch

from fova_warp.cube_faces import FACE_AXES  # rows: image x, image y, optical axis of each face

from .base import check_keys, check_size, check_tensor, pixel_centres


def cube_face_of(d: torch.Tensor) -> torch.Tensor:
    """(..., 3) directions -> (...) int64 face of the largest |component|, ties to the lowest face."""
    a = d.abs()
    x_major = (a[..., 0] >= a[..., 1]) & (a[..., 0] >= a[..., 2])
    y_major = ~x_major & (a[..., 1] >= a[..., 2])
    axis = torch.where(x_major, 0, torch.where(y_major, 1, 2))
    negative = torch.gather(d, -1, axis.unsqueeze(-1)).squeeze(-1) < 0
    return 2 * axis + negative.long()


class Cube:
    """Cube(width): six width x width faces; pixels (..., 3) = (face as a float, a, b)."""

    name = "cube"

    def __init__(self, width: int) -> None:
        self.width = check_size("width", width)
        self.height = self.width

    @staticmethod
    def _axes(dtype: torch.dtype, device: Any) -> torch.Tensor:
        return torch.tensor(FACE_AXES, dtype=dtype, device=device)  # (6, 3 rows, 3)

    def project(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """points (..., 3) -> (pixels (..., 3) (face, a, b), distance (...), valid (...) bool; False at 0)."""
        check_tensor("points", points, 3)
        distance = points.norm(dim=-1)
        valid = distance > 0
        face = cube_face_of(points)
        axes = self._axes(points.dtype, points.device)[face]  # (..., 3, 3)
        local = (axes @ points.unsqueeze(-1)).squeeze(-1)  # (x, y, z) in the face frame
        a, b = local[..., 0] / local[..., 2], local[..., 1] / local[..., 2]
        pixels = torch.stack([face.to(points.dtype), a, b], dim=-1)
        return torch.where(valid.unsqueeze(-1), pixels, torch.nan), distance, valid

    def unproject(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """pixels (..., 3) (face, a, b) -> (unit directions (..., 3), valid (...) bool).

        valid is False where the face is not an integer in 0..5 or (a, b) is not finite; (a, b)
        may leave [-1, 1] (the face plane extends).
        """
        check_tensor("pixels", pixels, 3)
        f = pixels[..., 0]
        valid = (f == f.round()) & (f >= 0) & (f <= 5) & pixels[..., 1:].isfinite().all(dim=-1)
        face = torch.where(valid, f, 0).long()
        axes = self._axes(pixels.dtype, pixels.device)[face]
        local = torch.stack([pixels[..., 1], pixels[..., 2], torch.ones_like(f)], dim=-1)
        dirs = torch.nn.functional.normalize((local.unsqueeze(-2) @ axes).squeeze(-2), dim=-1)
        return torch.where(valid.unsqueeze(-1), dirs, torch.nan), valid

    def pixel_grid(self, dtype: torch.dtype = torch.float32, device: Any = "cpu") -> torch.Tensor:
        """(6, W, W, 3) texel centres (face, a along columns, b along rows)."""
        c = pixel_centres(self.width, dtype, device)
        b, a = torch.meshgrid(c, c, indexing="ij")
        face = torch.arange(6, dtype=dtype, device=device).view(6, 1, 1).expand(6, self.width, self.width)
        return torch.stack([face, a.expand_as(face), b.expand_as(face)], dim=-1)

    def resized(self, width: int, height: int | None = None) -> Cube:
        if height is not None and height != width:
            raise ValueError(f"a cube's faces are square: height must equal width, got {width} x {height}")
        return Cube(width)

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.name, "width": self.width}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Cube:
        keys = check_keys(cls.name, data, ("width",), ())
        return cls(**keys)

    def __repr__(self) -> str:
        return f"Cube(width={self.width})"
