"""The sweep's distance hypotheses (paper Sec. 4.5) and the indoor models' baseline normalisation."""

from __future__ import annotations

import math

import torch

__all__ = ["reciprocal_tangent_distances", "inverse_distances", "normalise_baseline"]


def _check_range(d_min: float, d_max: float, num: int) -> None:
    if not (math.isfinite(d_min) and math.isfinite(d_max) and 0 < d_min < d_max):
        raise ValueError(f"d_min and d_max must be finite with 0 < d_min < d_max, got {d_min}, {d_max}")
    if isinstance(num, bool) or not isinstance(num, int) or num < 2:
        raise ValueError(f"num must be an integer >= 2, got {num!r}")


def reciprocal_tangent_distances(
    d_min: float, d_max: float, num: int, *, dtype: torch.dtype = torch.float32, device="cpu"
) -> torch.Tensor:
    """(num,) increasing hypotheses d = f(x) = 2 / (pi tan(pi x / 2)), x uniform between
    f^-1(d_max) and f^-1(d_min) (paper Sec. 4.5): dense near d_min, sparse towards d_max; the
    ends are exactly d_min and d_max."""
    _check_range(d_min, d_max, num)
    inv = lambda d: 2.0 / math.pi * math.atan(2.0 / (math.pi * d))  # noqa: E731
    x = torch.linspace(inv(d_min), inv(d_max), num, dtype=torch.float64)
    d = 2.0 / (math.pi * torch.tan(math.pi * x / 2.0))
    d[0], d[-1] = d_min, d_max
    return d.to(dtype=dtype, device=device)


def inverse_distances(
    d_min: float, d_max: float, num: int, *, dtype: torch.dtype = torch.float32, device="cpu"
) -> torch.Tensor:
    """(num,) increasing hypotheses uniform in inverse distance between 1/d_min and 1/d_max."""
    _check_range(d_min, d_max, num)
    d = 1.0 / torch.linspace(1.0 / d_min, 1.0 / d_max, num, dtype=torch.float64)
    d[0], d[-1] = d_min, d_max
    return d.to(dtype=dtype, device=device)


def normalise_baseline(cam_to_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Scale each sample's scene so that views 0 and 1 are one unit apart (indoor models).

    cam_to_world: (B, V, 4, 4) floating, V >= 2. Returns (cam_to_world with every translation
    divided by the sample's baseline, baseline (B,) = ||t_1 - t_0||); multiply predicted
    distances by the baseline to return to the original units.
    """
    if not isinstance(cam_to_world, torch.Tensor) or not cam_to_world.is_floating_point():
        raise TypeError("cam_to_world must be a floating torch.Tensor")
    if cam_to_world.ndim != 4 or cam_to_world.shape[1] < 2 or cam_to_world.shape[2:] != (4, 4):
        raise ValueError(f"cam_to_world must be (B, V, 4, 4) with V >= 2, got {tuple(cam_to_world.shape)}")
    baseline = torch.linalg.vector_norm(cam_to_world[:, 1, :3, 3] - cam_to_world[:, 0, :3, 3], dim=-1)
    if not bool((torch.isfinite(baseline) & (baseline > 0)).all()):
        raise ValueError("cam_to_world: views 0 and 1 must be at distinct, finite positions")
    scaled = cam_to_world.clone()
    scaled[:, :, :3, 3] = cam_to_world[:, :, :3, 3] / baseline[:, None, None]
    return scaled, baseline
