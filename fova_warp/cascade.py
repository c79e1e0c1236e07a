"""Multi-stage (cascade) sphere sweeping: one sweep over [d_min, d_max], then per-pixel hypotheses
around each stage's estimate, spanning +- lambda deviations of its probability volume (CasMVSNet's
cascade with UCS-Net's uncertainty-aware ranges, the scheme 360MVSNet uses).

Owns `CascadeFovaDepth` (FovaDepth's networks with one regulariser per stage) and the stage machinery
it shares with `fova_warp.baselines.MVSNet360`: the config checks, the coordinate the ranges live in
(`StageSpace`), per-stage statistics and hypotheses, and the sweep-regularise loop `sweep_stages`.
Every stage runs `build_cost_volume`; later stages pass per-pixel distances to it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from fova_warp.model import FovaDepth, ModelConfig, relative_pose
from fova_warp.nets import (
    CostRegulariser,
    CubeFaces,
    ErpPadding,
    Padding,
    UpsampleBilinear2d,
    ViewWeighting,
    clamp_min_straight_through,
    upsample_nearest,
)
from fova_warp.ops.sweep import build_cost_volume

__all__ = [
    "CascadeFovaDepth",
    "StageSpace",
    "check_cascade_config",
    "stage_statistics",
    "stage_hypotheses",
    "sweep_stages",
    "prepare_views",
    "pooled_valid",
]

FEATURE_STRIDE = 4  # the finest sweep runs on 1/4-resolution features, as FovaDepth's
REGULARISER_DIVISOR = 8  # the 3D U-Net halves D, H and W three times
# A later stage spans at least this fraction of the full range: keeps its hypotheses strictly
# increasing (and distinct in float32) even when the previous stage is certain.
MIN_HALF_WIDTH = 1e-4


# ------------------------------------------------------------------------------------ config


def check_cascade_config(config: ModelConfig) -> None:
    """ValueError naming the field unless `config`'s cascade fields describe runnable stages.

    Stages: `cascade_strides` (one per stage, powers of two, non-increasing, the last 4) and
    `num_hypotheses` followed by `cascade_hypotheses` (multiples of 8). Every stage's grid must
    be a multiple of 8 texels (the regulariser's three halvings). "360mvsnet" also needs an ERP,
    no refinement, and strides (16, 8, 4) (its feature levels f3, f2, f1).
    """
    strides, hyps = tuple(config.cascade_strides), tuple(config.cascade_hypotheses)
    if config.architecture == "360mvsnet":
        if config.canonical != "erp":
            raise ValueError(f"architecture '360mvsnet' runs on an ERP only, got canonical={config.canonical!r}")
        if config.refine:
            raise ValueError("architecture '360mvsnet' has no refinement network: set refine to false")
        if strides != (16, 8, 4):
            raise ValueError(f"architecture '360mvsnet' sweeps its feature levels at strides (16, 8, 4), got {strides}")
    if len(strides) < 2 or len(strides) != len(hyps) + 1:
        raise ValueError(
            f"cascade_strides needs one entry per stage (at least 2) and cascade_hypotheses one per stage after "
            f"the first, got cascade_strides={strides}, cascade_hypotheses={hyps}"
        )
    for s in strides:
        if isinstance(s, bool) or not isinstance(s, int) or s < FEATURE_STRIDE or s & (s - 1):
            raise ValueError(f"cascade_strides must be powers of two >= {FEATURE_STRIDE}, got {strides}")
    if any(a < b for a, b in zip(strides, strides[1:], strict=False)) or strides[-1] != FEATURE_STRIDE:
        raise ValueError(f"cascade_strides must not increase and must end at {FEATURE_STRIDE}, got {strides}")
    for n in hyps:
        if isinstance(n, bool) or not isinstance(n, int) or n < 8 or n % 8:
            raise ValueError(f"cascade_hypotheses must be multiples of 8 (the regulariser halves D), got {hyps}")
    for s in strides:
        h, w = config.height // s, config.width // s
        if config.height % (REGULARISER_DIVISOR * s) or config.width % (REGULARISER_DIVISOR * s):
            raise ValueError(
                f"cascade_strides: the stage at stride {s} sweeps a {h}x{w} grid, not a multiple of "
                f"{REGULARISER_DIVISOR}; use a canonical size divisible by {REGULARISER_DIVISOR * s} or drop that stage"
            )
    if not (math.isfinite(config.uncertainty_scale) and config.uncertainty_scale > 0):
        raise ValueError(f"uncertainty_scale must be finite and > 0, got {config.uncertainty_scale}")
    if config.uncertainty_space not in ("sampling", "distance"):
        raise ValueError(f"uncertainty_space must be 'sampling' or 'distance', got {config.uncertainty_space!r}")
    if config.mvsnet_features not in ("resnet", "fcn"):
        raise ValueError(f"mvsnet_features must be 'resnet' or 'fcn', got {config.mvsnet_features!r}")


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


# ----------------------------------------------------------------------------------- model


class CascadeFovaDepth(FovaDepth):
    """FovaDepth with a multi-stage sweep (`architecture: cascade`).

    `forward(images, valid, canon_to_world)` as FovaDepth's (same shapes, checks and culling).
    Stage k sweeps at image stride `cascade_strides[k]` the FeatureNet's 1/4-resolution features
    average-pooled to that grid (kernel = stride: exact on ERP and on each cube face); stage 0
    sweeps the `num_hypotheses` global hypotheses, each later stage `cascade_hypotheses[k-1]`
    per-pixel hypotheses around the previous estimate (`stage_hypotheses`). Each stage has its
    own MVSNet regulariser (stage 0 is FovaDepth's `regulariser`); the learned view weighting is
    shared. The last stage (stride 4) is `coarse`, refined as FovaDepth's.
    Returns FovaDepth's dict plus:
      stages: per stage the estimate, ERP `(B, 1, H/s, W/s)` / cube `(B, 6, 1, W/s, W/s)`
        (NaN on culled faces), coarse to fine; the last is `coarse`;
      stage_distances: per stage the hypotheses, `(D,)` then ERP `(B, D_k, H/s, W/s)` / cube
        `(B, 6, D_k, W/s, W/s)`; `distances` is the last of them.
    `fova_warp.losses.distance_loss` adds a log-L1 term for every stage.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config)
        check_cascade_config(config)
        self.stage_regularisers = nn.ModuleList(
            CostRegulariser(config.groups, config.regulariser_channels) for _ in config.cascade_hypotheses
        )
        self.upsample = UpsampleBilinear2d()

    def forward(self, images: torch.Tensor, valid: torch.Tensor, canon_to_world: torch.Tensor) -> dict[str, Any]:
        self._check_inputs(images, valid, canon_to_world)
        b, v = images.shape[:2]
        images, valid, src_from_ref = prepare_views(images, valid, canon_to_world)
        faces: CubeFaces | None = None
        if self.is_cube:
            present = valid.flatten(-2).any(-1)  # (B, V, 6)
            all_faces = CubeFaces(present.reshape(b * v, 6), self.pad_maps, self.config.cube_padding)
            feats = all_faces.scatter(self.features(all_faces.gather(images.flatten(0, 1)), all_faces))
            faces = CubeFaces(present[:, 0], self.pad_maps, self.config.cube_padding)
            pad: Padding = faces
            rgb = faces.gather(images[:, 0])
        else:
            pad = ErpPadding()
            feats = self.features(images.flatten(0, 1), pad)
            rgb = images[:, 0]
        stage_feats, stage_valid = [], []
        for stride in self.config.cascade_strides:
            f = stride // FEATURE_STRIDE
            pooled = feats if f == 1 else F.avg_pool2d(feats.flatten(0, -4), f)
            stage_feats.append(pooled.reshape(b, v, *feats.shape[1:-2], *pooled.shape[-2:]))
            stage_valid.append(pooled_valid(valid[:, 1:], stride))
        estimates, hypotheses = sweep_stages(
            stage_feats,
            stage_valid,
            src_from_ref,
            [self.regulariser, *self.stage_regularisers],
            self.hypotheses,
            self.config,
            pad=pad,
            faces=faces,
            groups=[self.config.groups] * len(stage_feats),
            upsample=self.upsample,
            view_weighting=self.view_weighting,
        )
        coarse = estimates[-1]
        refined = None if self.refinement is None else self._refine(coarse, rgb, pad)
        stages = [densify(e, faces) for e in estimates]
        stage_distances = [hypotheses[0], *(densify(h, faces) for h in hypotheses[1:])]
        return {
            "coarse": stages[-1],
            "refined": None if refined is None else densify(refined, faces),
            "distances": stage_distances[-1],
            "stages": stages,
            "stage_distances": stage_distances,
        }

    def _refine(self, coarse: torch.Tensor, rgb: torch.Tensor, pad: Padding) -> torch.Tensor:
        """FovaDepth's refinement of a `(N, 1, h, w)` coarse map -> `(N, 1, 4h, 4w)`."""
        inv0 = upsample_nearest(1.0 / coarse.detach().clamp(min=self.config.d_min), FEATURE_STRIDE)
        residual = self.refinement(torch.cat([inv0.to(rgb.dtype), rgb], dim=1), pad)
        inv = self.config.refine_scale * residual.to(inv0.dtype) + inv0
        return 1.0 / clamp_min_straight_through(inv, 1.0 / self.config.d_max)
