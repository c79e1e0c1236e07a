"""FovaDepth: features -> sphere-sweep cost volume -> 3D regularisation -> soft-argmin -> refinement.

The single-sweep network of the paper. `FovaDepth.checkpoint_state()` gives a checkpoint's model
entries; `fova_warp.models.load_model` rebuilds any registered network from them.
"""

from __future__ import annotations

import logging
from typing import Any

import torch
from torch import nn

from fova_warp.models.config import FEATURE_STRIDE, ModelConfig
from fova_warp.models.crop import FootprintCrop
from fova_warp.models.parts import check_inputs, pooled_valid, prepare_views
from fova_warp.nets import (
    FACE_AXES,
    RELEASE_FACE_AXES,
    CostRegulariser,
    CubeFaces,
    CubePadMaps,
    ErpPadding,
    FeatureNet,
    RefinementNet,
    ViewWeighting,
    WeightsReport,
    clamp_min_straight_through,
    fold_batch_norms,
    load_resnet34_weights,
    soft_argmin,
    upsample_nearest,
)
from fova_warp.ops.sweep import build_cost_volume, inverse_distances, reciprocal_tangent_distances
from fova_warp.release_compat import release_cube_cost_volume, release_erp_cost_volume, release_hypotheses

LOG = logging.getLogger(__name__)


class FovaDepth(nn.Module):
    """Multi-view distance estimation in a canonical ERP or cube representation.

    `forward(images, valid, canon_to_world)`:
      images: ERP `(B, V, 3, H, W)` / cube `(B, V, 6, 3, W, W)` float, view 0 the reference, NaN
        allowed (set to 0, as are pixels outside `valid`).
      valid: ERP `(B, V, H, W)` / cube `(B, V, 6, W, W)` bool, the pixels holding data. Cube
        faces without a valid pixel are culled (not computed); the reference's culled faces
        are NaN in the outputs.
      canon_to_world: `(B, V, 4, 4)` pose of each view's canonical frame (after ERA).
    Returns a dict:
      coarse: ERP `(B, 1, H/4, W/4)` / cube `(B, 6, 1, W/4, W/4)`, float32, soft-argmin distance.
      refined: ERP `(B, 1, H, W)` / cube `(B, 6, 1, W, W)` float32, or None without refinement.
      distances: `(D,)` the hypotheses.
      logits (with `logits=True`): the regulariser's output, ERP `(B, D, H/4, W/4)` / cube
        `(B, 6, D, W/4, W/4)`, NaN where `coarse` is (for the loss's `hypothesis_cross_entropy`).
    Distances are in the units of `canon_to_world`'s translations (baseline units when the
    pipeline normalises them). The refinement sees the coarse prediction detached, as released.

    `crop=True` (training, ERP only) runs the feature net, the regulariser and the refinement on
    windows around each view's valid pixels (`fova_warp.models.crop`); the outputs keep their
    shapes and are NaN outside the reference's window, which holds all of its valid pixels.
    """

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if not isinstance(config, ModelConfig):
            raise TypeError(f"config must be a ModelConfig, got {type(config).__name__}")
        self.config = config
        self.is_cube = config.canonical == "cube"
        self.pad_maps: CubePadMaps | None = None
        if self.is_cube:
            w = config.width
            pairs = [(w, 3)] + [(w >> k, 1) for k in range(6) if (w >> k) << k == w]
            self.pad_maps = CubePadMaps(pairs, RELEASE_FACE_AXES if config.release_compat else FACE_AXES)
        release = config.release_compat
        seam = not (release and not self.is_cube)  # the release's ERP pools, upsamples and 3D convs ignore the seam
        self.features = FeatureNet(feature_mixing=config.mixing, seam_pool=seam)
        self.view_weighting = ViewWeighting(config.groups) if config.view_weighting == "auto" else None
        self.regulariser = CostRegulariser(config.groups, config.regulariser_channels, seam_padding=seam)
        self.refinement = RefinementNet(in_channels=4, release=release, seam=seam) if config.refine else None
        make = reciprocal_tangent_distances if config.sampling == "reciprocal_tangent" else inverse_distances
        if release:
            make = release_hypotheses
        self.register_buffer("hypotheses", make(config.d_min, config.d_max, config.num_hypotheses), persistent=False)
        self.weights_reports: dict[str, WeightsReport] = {}
        if config.resnet_weights is not None:
            encoders = {"features": self.features.backbone}
            if self.refinement is not None:
                encoders["refinement"] = self.refinement.encoder
            for name, encoder in encoders.items():
                self.weights_reports[name] = report = load_resnet34_weights(encoder, config.resnet_weights)
                LOG.info("ResNet34 weights %s -> %s encoder: %s", config.resnet_weights, name, report)

    # ----------------------------------------------------------------------------- forward

    def forward(
        self,
        images: torch.Tensor,
        valid: torch.Tensor,
        canon_to_world: torch.Tensor,
        *,
        crop: bool = False,
        logits: bool = False,
    ) -> dict[str, torch.Tensor | None]:
        check_inputs(images, valid, canon_to_world, canonical=self.config.canonical)
        if crop and (self.is_cube or self.config.release_compat):
            raise ValueError("crop: the footprint crop is for ERP models (a cube culls its empty faces instead)")
        flip = self.config.release_compat and self.is_cube  # the release's faces are upside down
        if flip:
            images, valid = images.flip(-2), valid.flip(-2)
        b, v = images.shape[:2]
        images, valid, src_from_ref = prepare_views(images, valid, canon_to_world)
        feat_valid = pooled_valid(valid, FEATURE_STRIDE)
        windows = FootprintCrop.around(valid.flatten(0, 1)) if crop else None
        if windows is not None and windows.is_full:
            windows = None

        if self.is_cube:
            present = valid.flatten(-2).any(-1)  # (B, V, 6)
            all_faces = CubeFaces(present.reshape(b * v, 6), self.pad_maps, self.config.cube_padding)
            sparse = self.features(all_faces.gather(images.flatten(0, 1)), all_faces)
            feats = all_faces.scatter(sparse).reshape(b, v, 6, *sparse.shape[1:])
            ref_faces = CubeFaces(present[:, 0], self.pad_maps, self.config.cube_padding)
            pad: Any = ref_faces
            to_sparse, to_dense = ref_faces.gather, ref_faces.scatter
            to_dense_full = to_dense  # a face scatter works at any resolution
            rgb = ref_faces.gather(images[:, 0])
            swept_faces = present[:, 0]  # the culled reference faces are not swept either
        elif windows is not None:
            # Zero padding at a window's border is what the full frame has there: no data.
            pad = ErpPadding() if windows.wraps else None
            feats = windows.scaled(FEATURE_STRIDE).place(self.features(windows.take(images.flatten(0, 1)), pad), 0.0)
            feats = feats.reshape(b, v, *feats.shape[1:])
            ref_window = windows.of_rows(slice(0, None, v))
            to_sparse = ref_window.scaled(FEATURE_STRIDE).take
            to_dense, to_dense_full = ref_window.scaled(FEATURE_STRIDE).place, ref_window.place
            rgb = ref_window.take(images[:, 0])
            swept_faces = None
        else:
            pad = ErpPadding()
            feats = self.features(images.flatten(0, 1), pad)
            feats = feats.reshape(b, v, *feats.shape[1:])
            to_sparse = to_dense = to_dense_full = None
            rgb = images[:, 0]
            swept_faces = None

        # With one source the weighting is the identity, so it runs only for two or more sources;
        # its parameters then get no gradient (DDP is built with find_unused_parameters).
        per_view = self.view_weighting is not None and v > 2
        sweep = build_cost_volume
        if self.config.release_compat:
            sweep = release_cube_cost_volume if self.is_cube else release_erp_cost_volume
        volume, seen = sweep(
            feats[:, 0],
            feats[:, 1:],
            src_from_ref,
            self.hypotheses,
            fusion=self.config.fusion,
            groups=self.config.groups,
            src_valid=feat_valid[:, 1:],
            per_view=per_view,
            ref_faces=swept_faces,
        )
        if per_view:
            volume = self.view_weighting(volume, seen, group_dim=3 if self.is_cube else 2)
        if to_sparse is not None:
            volume = to_sparse(volume)
        volume_logits = self.regulariser(volume, pad)  # (N, 1, D, h, w)
        # training regresses the expectation (the paper's loss); eval reads `config.estimate`
        geometric = not self.training and self.config.estimate == "geometric_mean"
        coarse = soft_argmin(volume_logits[:, 0], self.hypotheses, log=geometric)  # (N, 1, h, w)

        refined = None
        if self.refinement is not None:
            inv0 = upsample_nearest(1.0 / coarse.detach().clamp(min=self.config.d_min), FEATURE_STRIDE)
            residual = self.refinement(torch.cat([inv0.to(rgb.dtype), rgb], dim=1), pad)
            inv = self.config.refine_scale * residual.to(inv0.dtype) + inv0
            refined = 1.0 / clamp_min_straight_through(inv, 1.0 / self.config.d_max)
        volume_logits = volume_logits[:, 0] if logits else None  # (N, D, h, w) / cube (B, 6, D, w, w)
        if to_dense is not None:
            coarse = to_dense(coarse, float("nan"))
            refined = None if refined is None else to_dense_full(refined, float("nan"))
            volume_logits = None if volume_logits is None else to_dense(volume_logits, float("nan"))
        if flip:
            coarse, refined = coarse.flip(-2), None if refined is None else refined.flip(-2)
            volume_logits = None if volume_logits is None else volume_logits.flip(-2)
        out = {"coarse": coarse, "refined": refined, "distances": self.hypotheses}
        if volume_logits is not None:
            out["logits"] = volume_logits
        return out

    # --------------------------------------------------------------------------- inference

    def fold_batch_norm(self) -> FovaDepth:
        """Inference only: fold every BatchNorm into the conv before it (eval mode, in place).

        Same outputs up to rounding with one kernel fewer per conv (latency at batch 1 is
        launch-bound). The model can no longer be trained, and its state_dict no longer loads
        into an unfolded model: fold after `load_model`.
        """
        self.eval()
        fold_batch_norms(self)
        self.bn_folded = True
        return self

    def train(self, mode: bool = True) -> FovaDepth:
        if mode and getattr(self, "bn_folded", False):
            raise RuntimeError("this FovaDepth has its BatchNorms folded (fold_batch_norm): inference only")
        return super().train(mode)

    # -------------------------------------------------------------------------- checkpoint

    def checkpoint_state(self) -> dict[str, Any]:
        """`{"model_config": dict, "model": state_dict}`, the model's part of a checkpoint."""
        return {"model_config": self.config.to_dict(), "model": self.state_dict()}
