"""Unit-sphere camera in torch: a "pixel" is the unit direction itself."""

from __future__ import annotations

from typing import Any

import torch

from .base import check_keys, check_tensor


class Sphere:
    """Sphere(): project(points) = (points / |points|, |points|, |points| > 0)."""

    name = "sphere"

    def project(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """points (..., 3) -> (unit directions (..., 3), distance (...), valid (...) bool)."""
        check_tensor("points", points, 3)
        distance = points.norm(dim=-1)
        valid = distance > 0
        return torch.where(valid.unsqueeze(-1), points / distance.unsqueeze(-1), torch.nan), distance, valid

    def unproject(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """pixels (..., 3) directions (any length) -> (unit directions (..., 3), valid (...) bool)."""
        check_tensor("pixels", pixels, 3)
        norm = pixels.norm(dim=-1)
        valid = (norm > 0) & norm.isfinite()
        return torch.where(valid.unsqueeze(-1), pixels / norm.unsqueeze(-1), torch.nan), valid

    def resized(self, width: int | None = None, height: int | None = None) -> Sphere:
        return Sphere()

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.name}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Sphere:
        check_keys(cls.name, data, (), ())
        return cls()

    def __repr__(self) -> str:
        return "Sphere()"
