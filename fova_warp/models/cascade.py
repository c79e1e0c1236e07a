"""Multi-stage (cascade) sphere sweeping: one sweep over [d_min, d_max], then per-pixel hypotheses
around each stage's estimate, spanning +- lambda deviations of its probability volume (CasMVSNet's
cascade with UCS-Net's uncertainty-aware ranges, the scheme 360MVSNet uses).

Owns `CascadeFovaDepth` (FovaDepth's networks with one regulariser per stage); the stage machinery
it shares with `fova_warp.models.mvsnet360.MVSNet360` lives in `fova_warp.models.parts`. Every
stage runs `build_cost_volume`; later stages pass per-pixel distances to it.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from fova_warp.models.config import FEATURE_STRIDE, ModelConfig, check_cascade_config
from fova_warp.models.fova import FovaDepth
from fova_warp.models.parts import check_inputs, densify, pooled_valid, prepare_views, sweep_stages
from fova_warp.nets import (
    CostRegulariser,
    CubeFaces,
    ErpPadding,
    Padding,
    UpsampleBilinear2d,
    clamp_min_straight_through,
    upsample_nearest,
)

__all__ = ["CascadeFovaDepth"]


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
        check_inputs(images, valid, canon_to_world, canonical=self.config.canonical)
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
