"""Training loss of FovaDepth: L1 on log distance, for the coarse and the refined prediction, and
optionally a cross-entropy on the probability volume (`hypothesis_cross_entropy`)."""

from __future__ import annotations

import torch

from fova_warp.nets import clamp_min_straight_through

EPS = 1e-3  # floor under distances inside the log (the release clamps at 0.1 baseline units)


def _check_pair(name: str, pred: torch.Tensor, gt: torch.Tensor) -> None:
    if not isinstance(pred, torch.Tensor) or not isinstance(gt, torch.Tensor):
        raise TypeError(f"{name} and gt must be torch.Tensors")
    if pred.dim() < 3 or pred.shape[:-2] != gt.shape[:-2]:
        raise ValueError(f"{name} {tuple(pred.shape)} and gt {tuple(gt.shape)} must agree but for the last two axes")
    h, w = pred.shape[-2:]
    if gt.shape[-2] % h or gt.shape[-1] % w or gt.shape[-2] // h != gt.shape[-1] // w:
        raise ValueError(f"gt {tuple(gt.shape)} must be an integer multiple of {name} {tuple(pred.shape)}")


def downsample_nearest(gt: torch.Tensor, factor: int) -> torch.Tensor:
    """`(..., H, W)` -> `(..., H/f, W/f)`: the texel nearest each block's centre (offset f // 2).

    The coarse prediction's rays go through the centres of f x f blocks; torch's nearest picks
    the block's top-left texel, 1.5 texels off at f = 4, where this picks one 0.5 texel off.
    """
    if factor == 1:
        return gt
    o = factor // 2
    return gt[..., o::factor, o::factor]


def log_l1(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean over samples of the per-sample mean |log pred - log gt| over valid ground truth.

    pred `(B, ...)`, gt of the same shape (any float dtype). GT that is NaN, infinite, zero or
    negative is masked (predictions there may be NaN, e.g. culled cube faces). Samples without
    valid GT are left out of the batch mean; with none at all the loss is 0 (still a graph).
    """
    mask = torch.isfinite(gt) & (gt > 0)
    # Select before the log (no NaN gradients from masked pixels); the floor passes gradients so
    # that a prediction driven below it is pulled back up rather than left without a gradient.
    p = clamp_min_straight_through(torch.where(mask, pred.float(), 1.0), EPS)
    g = torch.where(mask, gt.float(), 1.0).clamp(min=EPS)
    return _mean_per_sample((torch.log(p) - torch.log(g)).abs(), mask)


def _mean_per_sample(err: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over samples (axis 0) of each sample's mean `err` where `mask`; samples without a
    masked-in pixel are left out, and with none at all the mean is 0 (still a graph)."""
    err = err * mask
    count = mask.flatten(1).sum(1)
    per_sample = err.flatten(1).sum(1) / count.clamp(min=1)
    has = count > 0
    return (per_sample * has).sum() / has.sum().clamp(min=1)


def hypothesis_cross_entropy(logits: torch.Tensor, distances: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean over samples of the cross-entropy of softmax(logits) toward the two hypotheses that
    bracket the ground truth, split linearly in log distance (the target's geometric mean is
    the ground truth; beyond the range, all of it on the end hypothesis).

    logits `(B, ..., D, h, w)`, distances `(D,)` increasing, gt `(B, ..., 1, h, w)` at the logits'
    resolution. Pixels whose GT is not finite and positive, or whose logits are not finite (outside
    a training window), are masked as in `log_l1`. The log-L1 of the volume's expectation moves
    probability only along the distance axis; this term also sharpens the volume at the right
    hypothesis, a direct signal while the network is still learning to match.
    """
    if (
        logits.dim() < 4
        or gt.shape[:-3] != logits.shape[:-3]
        or gt.shape[-3] != 1
        or gt.shape[-2:] != logits.shape[-2:]
    ):
        raise ValueError(
            f"logits {tuple(logits.shape)} and gt {tuple(gt.shape)}: expected (B, ..., D, h, w) and (B, ..., 1, h, w)"
        )
    if distances.shape != logits.shape[-3:-2]:
        raise ValueError(f"distances {tuple(distances.shape)} must be ({logits.shape[-3]},), one per hypothesis")
    lg = logits.float()
    g = gt.float()
    mask = torch.isfinite(g) & (g > 0) & torch.isfinite(lg).all(dim=-3, keepdim=True)
    log_d = torch.log(distances.float())
    log_g = torch.log(torch.where(mask, g, 1.0)).clamp(log_d[0], log_d[-1])
    hi = torch.searchsorted(log_d, log_g.contiguous()).clamp(1, log_d.numel() - 1)
    lo_d, hi_d = log_d[hi - 1], log_d[hi]
    frac = ((log_g - lo_d) / (hi_d - lo_d)).clamp(0.0, 1.0)
    log_p = torch.log_softmax(torch.where(mask, lg, 0.0), dim=-3)
    return _mean_per_sample(-((1.0 - frac) * log_p.gather(-3, hi - 1) + frac * log_p.gather(-3, hi)), mask)


def distance_loss(
    outputs: dict[str, torch.Tensor | None], gt: torch.Tensor, *, hypothesis_ce: float = 0.0
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """FovaDepth's training loss: log-L1 of the coarse and of the refined distance, summed.

    outputs: `FovaDepth.forward`'s dict (`coarse` ERP `(B, 1, h, w)` / cube `(B, 6, 1, w, w)`,
      `refined` at full resolution or None; a multi-stage model's `stages` list, coarse to fine
      and ending with `coarse`, adds a `stage{k}` term for each earlier stage).
    gt: reference canonical distance at full resolution, ERP `(B, 1, H, W)` / cube
      `(B, 6, 1, W, W)`, NaN (or <= 0) where unknown; nearest-downsampled for the coarse term.
    hypothesis_ce: the weight of a `hypothesis_cross_entropy` term on the coarse probability volume (the
      `logits` and `distances` of a FovaDepth forward with `logits=True`); 0: the paper's loss alone.
    Returns `(loss, parts)`: the scalar float32 loss and the detached terms `{"coarse", "refined"}`
    (+ `stage{k}`, + `hypothesis_ce`, weighted).
    """
    if not isinstance(outputs, dict) or "coarse" not in outputs:
        raise TypeError("outputs must be FovaDepth's output dict (with 'coarse')")
    coarse, refined = outputs["coarse"], outputs.get("refined")
    _check_pair("coarse", coarse, gt)
    gt = gt.detach()
    parts = {"coarse": log_l1(coarse, downsample_nearest(gt, gt.shape[-1] // coarse.shape[-1]))}
    # Multi-stage models (fova_warp.models.cascade) supervise each earlier stage too; the last is `coarse`.
    for k, stage in enumerate(list(outputs.get("stages") or [])[:-1]):
        _check_pair(f"stages[{k}]", stage, gt)
        parts[f"stage{k}"] = log_l1(stage, downsample_nearest(gt, gt.shape[-1] // stage.shape[-1]))
    if refined is not None:
        _check_pair("refined", refined, gt)
        if refined.shape != gt.shape:
            raise ValueError(f"refined {tuple(refined.shape)} must have gt's shape {tuple(gt.shape)}")
        parts["refined"] = log_l1(refined, gt)
    if hypothesis_ce:
        if outputs.get("logits") is None:
            raise ValueError("hypothesis_ce needs the volume's logits: a FovaDepth forward with logits=True")
        logits = outputs["logits"]
        target = downsample_nearest(gt, gt.shape[-1] // logits.shape[-1])
        parts["hypothesis_ce"] = hypothesis_ce * hypothesis_cross_entropy(logits, outputs["distances"], target)
    loss = sum(parts.values())
    return loss, {k: v.detach() for k, v in parts.items()}
