"""Depth metrics (Eigen et al.): AbsRel, SqRel, RMSE, log-RMSE, delta < 1.25^k, per image then averaged."""

from __future__ import annotations

import torch

METRIC_KEYS = ("abs_rel", "sq_rel", "rmse", "log_rmse", "delta1", "delta2", "delta3")


def depth_metrics(
    pred: torch.Tensor,
    gt: torch.Tensor,
    clamp: tuple[float, float] | None = None,
    *,
    reduction: str = "mean",
) -> dict[str, torch.Tensor]:
    """Distance-map metrics over the pixels with valid ground truth.

    pred, gt: `(B, ...)` of one shape, any float dtype; each sample is one image. GT that is NaN,
      infinite, zero or negative is left out; predictions are used as given there.
    clamp: optional `(lo, hi)`: prediction and GT are clamped into it first (the release's
      evaluation uses (0.2, 10); clamping, not masking: a GT of 30 counts as 10).
    reduction: "mean" -> each metric a 0-d float64 tensor, the mean over images with at least
      one valid pixel (NaN if none); "none" -> `(B,)` per image (NaN for an image without any).
    Keys: `METRIC_KEYS`. Predictions <= 0 are floored at 1e-6 inside the log and ratios.
    """
    if not isinstance(pred, torch.Tensor) or not isinstance(gt, torch.Tensor):
        raise TypeError("pred and gt must be torch.Tensors")
    if pred.shape != gt.shape or pred.dim() < 1:
        raise ValueError(f"pred {tuple(pred.shape)} and gt {tuple(gt.shape)} must have one shape (B, ...)")
    if clamp is not None and not (len(clamp) == 2 and 0 < clamp[0] < clamp[1]):
        raise ValueError(f"clamp must be (lo, hi) with 0 < lo < hi, got {clamp!r}")
    if reduction not in ("mean", "none"):
        raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")
    p = pred.detach().flatten(1).double()
    g = gt.detach().flatten(1).double()
    mask = torch.isfinite(g) & (g > 0)
    if clamp is not None:
        p, g = p.clamp(*clamp), g.clamp(*clamp)
    g = torch.where(mask, g, 1.0)
    p = torch.where(mask, p, 1.0).clamp(min=1e-6)
    n = mask.sum(1)

    def mean(x: torch.Tensor) -> torch.Tensor:
        return torch.where(n > 0, (x * mask).sum(1) / n.clamp(min=1), torch.nan)

    diff = p - g
    ratio = torch.maximum(p / g, g / p)
    per_image = {
        "abs_rel": mean(diff.abs() / g),
        "sq_rel": mean(diff**2 / g),
        "rmse": mean(diff**2).sqrt(),
        "log_rmse": mean((torch.log(p) - torch.log(g)) ** 2).sqrt(),
    }
    for k in (1, 2, 3):
        per_image[f"delta{k}"] = mean((ratio < 1.25**k).double())
    if reduction == "none":
        return per_image
    return {k: v[n > 0].mean() if bool((n > 0).any()) else v.new_tensor(torch.nan) for k, v in per_image.items()}
