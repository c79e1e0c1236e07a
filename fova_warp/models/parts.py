"""Pieces the models share: input checks, relative poses, input preparation, pooled validity,
and the multi-stage sweep machinery (the stage coordinate `StageSpace`, per-stage statistics and
hypotheses, range upsampling, the sweep-regularise loop `sweep_stages`) of the cascade models.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from fova_warp.models.config import STRIDE, ModelConfig
from fova_warp.nets import CubeFaces, Padding, UpsampleBilinear2d, ViewWeighting
from fova_warp.ops.sweep import build_cost_volume

# A later stage spans at least this fraction of the full range: keeps its hypotheses strictly
# increasing (and distinct in float32) even when the previous stage is certain.
MIN_HALF_WIDTH = 1e-4


def relative_pose(canon_to_world: torch.Tensor) -> torch.Tensor:
    """`(B, V, 4, 4)` rigid poses -> `(B, V-1, 4, 4)` float64 `src_from_ref = inv(T_src) @ T_ref`.

    The rigid inverse (R^T, -R^T t) in float64: exact, and no batched LU on the GPU.
    """
    pose = canon_to_world.double()
    rot_t = pose[:, 1:, :3, :3].transpose(-1, -2)
    inv = torch.zeros_like(pose[:, 1:])
    inv[..., :3, :3] = rot_t
    inv[..., :3, 3] = -(rot_t @ pose[:, 1:, :3, 3:]).squeeze(-1)
    inv[..., 3, 3] = 1.0
    return inv @ pose[:, :1]


def check_inputs(images: torch.Tensor, valid: torch.Tensor, canon_to_world: torch.Tensor, *, canonical: str) -> None:
    """The models' `forward` input checks: TypeError/ValueError naming the argument and the
    shape a `canonical` ("erp" or "cube") model expects (see `FovaDepth`)."""
    is_cube = canonical == "cube"
    for name, t in (("images", images), ("valid", valid), ("canon_to_world", canon_to_world)):
        if not isinstance(t, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if not images.is_floating_point():
        raise TypeError(f"images must be floating point, got {images.dtype}")
    if is_cube:
        ok = images.dim() == 6 and images.shape[2:4] == (6, 3) and images.shape[-1] == images.shape[-2]
        want = "(B, V, 6, 3, W, W)"
    else:
        ok = images.dim() == 5 and images.shape[2] == 3
        want = "(B, V, 3, H, W)"
    if not ok:
        raise ValueError(f"images must be {want} for a {canonical} model, got {tuple(images.shape)}")
    b, v = images.shape[:2]
    h, w = images.shape[-2:]
    if v < 2:
        raise ValueError(f"images must hold a reference and at least one source (V >= 2), got V={v}")
    if h % STRIDE or w % STRIDE:
        raise ValueError(f"images: height and width must be multiples of {STRIDE}, got {h}x{w}")
    vshape = (b, v, 6, w, w) if is_cube else (b, v, h, w)
    if tuple(valid.shape) != vshape:
        raise ValueError(f"valid must have shape {vshape}, got {tuple(valid.shape)}")
    if tuple(canon_to_world.shape) != (b, v, 4, 4) or not canon_to_world.is_floating_point():
        raise ValueError(
            f"canon_to_world must be floating (B, V, 4, 4) = ({b}, {v}, 4, 4), got "
            f"{tuple(canon_to_world.shape)} {canon_to_world.dtype}"
        )


# ------------------------------------------------------------------------ stage hypotheses


@dataclass(frozen=True)
class StageSpace:
    """The coordinate s = g(d), increasing in d, where later stages measure their ranges and space
    their hypotheses uniformly.

    kind "reciprocal_tangent": s = -(2/pi) atan(2 / (pi d)) (minus the paper's f^-1, so the first
    stage's hypotheses are uniform in s); "inverse": s = -1/d; "distance": s = d (UCS-Net).
    """

    kind: str
    d_min: float
    d_max: float

    @classmethod
    def from_config(cls, config: ModelConfig) -> StageSpace:
        kind = config.sampling if config.uncertainty_space == "sampling" else "distance"
        return cls(kind, config.d_min, config.d_max)

    def to_s(self, d: torch.Tensor) -> torch.Tensor:
        if self.kind == "reciprocal_tangent":
            return -(2.0 / math.pi) * torch.atan(2.0 / (math.pi * d))
        if self.kind == "inverse":
            return -1.0 / d
        return d

    def to_d(self, s: torch.Tensor) -> torch.Tensor:
        if self.kind == "reciprocal_tangent":
            return 2.0 / (math.pi * torch.tan(-0.5 * math.pi * s))
        if self.kind == "inverse":
            return -1.0 / s
        return s

    def bounds(self) -> tuple[float, float]:
        """(g(d_min), g(d_max)) in float64."""
        lo, hi = self.to_s(torch.tensor([self.d_min, self.d_max], dtype=torch.float64)).tolist()
        return lo, hi


def stage_statistics(
    prob: torch.Tensor, distances: torch.Tensor, space: StageSpace
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A stage's estimate and the centre and spread of its next range.

    prob: `(N, D, h, w)` softmax over the hypotheses (float32/64); distances: `(D,)` or
    `(N, D, h, w)` hypotheses. Returns, each `(N, 1, h, w)` of prob's dtype:
      estimate: the soft-argmin distance sum_i p_i d_i (differentiable, the stage's prediction);
      centre: g(estimate), detached;
      deviation: sqrt(sum_i p_i (g(d_i) - centre)^2), detached: the spread of the probability
        volume about the estimate in the space's coordinate (the variance when s = d).
    """
    d = distances.to(prob.dtype)
    if d.dim() == 1:
        d = d.reshape(1, -1, *([1] * (prob.dim() - 2)))
    estimate = (prob * d).sum(dim=1, keepdim=True)
    with torch.no_grad():
        centre = space.to_s(estimate)
        deviation = (prob * (space.to_s(d) - centre) ** 2).sum(dim=1, keepdim=True).sqrt()
    return estimate, centre.detach(), deviation.detach()


def stage_hypotheses(
    centre: torch.Tensor, deviation: torch.Tensor, num: int, space: StageSpace, scale: float
) -> torch.Tensor:
    """`(N, 1, h, w)` centre and deviation (in g) -> `(N, num, h, w)` increasing distances.

    The range is centre +- scale * deviation (at least MIN_HALF_WIDTH of the full range either
    side, at most the full range), shifted, never shrunk, to stay inside [g(d_min), g(d_max)];
    hypotheses are uniform in g over it, the first and last on its ends, all in [d_min, d_max].
    """
    lo_s, hi_s = space.bounds()
    span = hi_s - lo_s
    width = (2.0 * scale * deviation).clamp(min=2.0 * MIN_HALF_WIDTH * span, max=span)
    lo = torch.minimum((centre - 0.5 * width).clamp(min=lo_s), hi_s - width)
    steps = torch.linspace(0.0, 1.0, num, dtype=centre.dtype, device=centre.device).view(1, -1, 1, 1)
    return space.to_d(lo + width * steps).clamp(space.d_min, space.d_max)


def upsample_range(
    centre: torch.Tensor, deviation: torch.Tensor, factor: int, pad: Padding, up: UpsampleBilinear2d
) -> tuple[torch.Tensor, torch.Tensor]:
    """`(N, 1, h, w)` pair -> `(N, 1, factor h, factor w)`, bilinear across ERP seams and cube edges.

    A weight channel of ones goes along and divides the result: a culled cube neighbour pads
    with zeros, which would otherwise pull the border texels' centre towards g = 0.
    """
    x = torch.cat([centre, deviation, torch.ones_like(centre)], dim=1)
    for _ in range(int(math.log2(factor))):
        x = up(x, pad)
    return x[:, :1] / x[:, 2:], x[:, 1:2] / x[:, 2:]


# ------------------------------------------------------------------------ shared plumbing


def prepare_views(
    images: torch.Tensor, valid: torch.Tensor, canon_to_world: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """FovaDepth's input handling: -> (images with NaN and invalid pixels set to 0, valid as
    bool, src_from_ref `(B, V-1, 4, 4)` in float32, or float64 for float64 images)."""
    valid = valid.bool()
    images = torch.where(valid.unsqueeze(-3), torch.nan_to_num(images, nan=0.0), 0.0)
    src_from_ref = relative_pose(canon_to_world)
    return images, valid, src_from_ref.to(torch.float64 if images.dtype == torch.float64 else torch.float32)


def pooled_valid(valid: torch.Tensor, stride: int) -> torch.Tensor:
    """`(..., H, W)` bool -> `(..., H/s, W/s)`: a texel holds data when any pixel of its block does."""
    pooled = F.max_pool2d(valid.flatten(0, -3).to(torch.float32), stride) > 0
    return pooled.reshape(*valid.shape[:-2], *pooled.shape[-2:])


def sweep_stages(
    feats: Sequence[torch.Tensor],
    src_valid: Sequence[torch.Tensor],
    src_from_ref: torch.Tensor,
    regularisers: Sequence[nn.Module],
    first_hypotheses: torch.Tensor,
    config: ModelConfig,
    *,
    pad: Padding,
    faces: CubeFaces | None,
    groups: Sequence[int],
    upsample: UpsampleBilinear2d,
    view_weighting: ViewWeighting | None = None,
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Sweep, regularise and regress every stage, coarse to fine.

    feats[k]: stage k's features, ERP `(B, V, C_k, h_k, w_k)` / cube `(B, V, 6, C_k, w_k, w_k)`;
    src_valid[k]: `(B, V-1, h_k, w_k)` / `(B, V-1, 6, w_k, w_k)` bool; faces: the reference's
    sparse cube faces (None for an ERP). Stage 0 sweeps `first_hypotheses (D,)`; stage k > 0
    sweeps `stage_hypotheses` of stage k-1's statistics, upsampled to its grid.
    Returns (estimates, hypotheses): per stage `(N, 1, h_k, w_k)` distances (N = B, or the
    reference's present cube faces) and the hypotheses swept, `(D,)` then `(N, D_k, h_k, w_k)`.
    """
    space = StageSpace.from_config(config)
    counts = (config.num_hypotheses, *config.cascade_hypotheses)
    strides = config.cascade_strides
    group_dim = 3 if faces is not None else 2  # the group axis of a per-view volume
    estimates: list[torch.Tensor] = []
    hypotheses: list[torch.Tensor] = [first_hypotheses]
    centre = deviation = first_hypotheses  # replaced by stage 0's statistics before any use
    for k, regulariser in enumerate(regularisers):
        if k == 0:
            dist = first_hypotheses
        else:
            # In the statistics' float32 (or float64) even under float16 autocast: narrow ranges
            # need the precision to stay strictly increasing.
            with torch.autocast(centre.device.type, enabled=False):
                centre, deviation = upsample_range(centre, deviation, strides[k - 1] // strides[k], pad, upsample)
                hyp = stage_hypotheses(centre, deviation, counts[k], space, config.uncertainty_scale)
            hypotheses.append(hyp)
            # The sweep wants dense cube layouts; a culled reference face gets any valid distances.
            dist = hyp if faces is None else faces.scatter(hyp, config.d_min)
        v = feats[k].shape[1] - 1
        per_view = view_weighting is not None and v > 1
        volume, seen = build_cost_volume(
            feats[k][:, 0],
            feats[k][:, 1:],
            src_from_ref,
            dist,
            fusion=config.fusion,
            groups=groups[k],
            src_valid=src_valid[k],
            per_view=per_view,
            ref_faces=None if faces is None else faces.present,
        )
        if per_view:
            volume = view_weighting(volume, seen, group_dim=group_dim)
        if faces is not None:
            volume = faces.gather(volume)
        logits = regulariser(volume, pad)[:, 0]  # (N, D, h, w)
        prob = torch.softmax(logits.to(torch.promote_types(logits.dtype, torch.float32)), dim=1)
        estimate, centre, deviation = stage_statistics(prob, hypotheses[-1], space)
        estimates.append(estimate)
    return estimates, hypotheses


def densify(x: torch.Tensor, faces: CubeFaces | None) -> torch.Tensor:
    """Sparse cube faces -> `(B, 6, ...)` with NaN on culled faces; ERP tensors pass through."""
    return x if faces is None else faces.scatter(x, float("nan"))
