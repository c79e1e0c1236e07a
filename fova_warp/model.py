"""FovaDepth: features -> sphere-sweep cost volume -> 3D regularisation -> soft-argmin -> refinement.

Owns the model configuration (`ModelConfig`, named presets), the model, and its checkpoint
format. Checkpoints are dicts read with `torch.load(weights_only=True)` (see
`fova_warp.checkpoint`): `{"format": ..., "model_config": ModelConfig as a plain dict,
"model": state_dict, ...}`; `FovaDepth.checkpoint_state()` gives the two model entries and
`load_model(path)` rebuilds the model from them.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import nn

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
STRIDE = 32  # the refinement encoder's total stride; the sweep runs at 1/4, the regulariser to 1/32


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


@dataclass(frozen=True)
class ModelConfig:
    canonical: Literal["erp", "cube"] = "erp"
    """Canonical representation: equirectangular ("erp") or cube map ("cube")."""
    height: int = 384
    """ERP height in pixels; for the cube, the face width (must equal `width`)."""
    width: int = 1024
    """ERP width in pixels, or the cube's face width. Both sizes must be multiples of 32."""
    num_hypotheses: int = 48
    """D, the number of distance hypotheses (a multiple of 8: the regulariser halves D three times)."""
    d_min: float = 0.1
    """Nearest hypothesis (baseline units when the pipeline normalises the baseline)."""
    d_max: float = 1000.0
    """Farthest hypothesis."""
    sampling: Literal["reciprocal_tangent", "inverse"] = "reciprocal_tangent"
    """Hypothesis spacing: the paper's reciprocal tangent, or uniform in inverse distance."""
    fusion: Literal["gwc", "variance"] = "gwc"
    """Cost-volume fusion of reference and source features."""
    groups: int = 8
    """G, the cost volume's channels (groups of the 128 feature channels)."""
    regulariser_channels: int = 8
    """Base channel count of the 3D U-Net (MVSNet: 8)."""
    feature_mixing: bool | None = None
    """1x1 conv after the feature concatenation; None: on for the cube only (as released)."""
    cube_padding: bool = True
    """Cube only: pad faces from their neighbours (False: zeros per face, the paper's ablation)."""
    refine: bool = True
    """Run the monocular refinement network (False: `refined` is None)."""
    refine_scale: float = 0.01
    """Scale of the predicted inverse-distance residual."""
    view_weighting: Literal["auto", "mean"] = "auto"
    """"auto": learned softmax weighting of the sources (with one source it is the identity, run
    in training only); "mean": plain average over the sources that see a point."""
    resnet_weights: str | None = None
    """Local torchvision ResNet34 file (e.g. resnet34-b627a593.pth) for the feature and refinement
    encoders; None keeps the random initialisation."""
    architecture: Literal["fova", "cascade", "360mvsnet"] = "fova"
    """Network (`build_model`): FovaDepth's single sweep, its multi-stage cascade
    (`fova_warp.cascade`) or the 360MVSNet-style baseline (`fova_warp.baselines`, ERP only)."""
    cascade_strides: tuple[int, ...] = (16, 8, 4)
    """cascade/360mvsnet: image stride of each stage's sweep, coarse to fine, ending at 4."""
    cascade_hypotheses: tuple[int, ...] = (32, 8)
    """cascade/360mvsnet: hypotheses of each stage after the first (which sweeps `num_hypotheses`)."""
    uncertainty_scale: float = 1.5
    """cascade/360mvsnet: a later stage spans the previous estimate +- this many deviations (UCS-Net)."""
    uncertainty_space: Literal["sampling", "distance"] = "sampling"
    """cascade/360mvsnet: later ranges uniform in the first stage's spacing ("sampling") or in distance."""
    mvsnet_features: Literal["resnet", "fcn"] = "resnet"
    """360mvsnet: ResNet34 f1-f3 reduced to 8/16/32 channels, or CasMVSNet's FCN."""
    release_compat: bool = False
    """Compute the function of the authors' release (its checkpoints load through
    `fova_warp.release`): its hypotheses, refinement units, ERP padding and sweep, and cube face
    orientation (docs/release-checkpoints.md lists every difference)."""

    def __post_init__(self) -> None:
        for name in ("height", "width", "num_hypotheses", "groups", "regulariser_channels"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.canonical not in ("erp", "cube"):
            raise ValueError(f"canonical must be 'erp' or 'cube', got {self.canonical!r}")
        if self.canonical == "cube" and self.height != self.width:
            raise ValueError(f"a cube has square faces: height must equal width, got {self.height}x{self.width}")
        if self.height % STRIDE or self.width % STRIDE:
            raise ValueError(f"height and width must be multiples of {STRIDE}, got {self.height}x{self.width}")
        if self.num_hypotheses % 8:
            raise ValueError(f"num_hypotheses must be a multiple of 8, got {self.num_hypotheses}")
        if not 0 < self.d_min < self.d_max:
            raise ValueError(f"need 0 < d_min < d_max, got {self.d_min}, {self.d_max}")
        if self.sampling not in ("reciprocal_tangent", "inverse"):
            raise ValueError(f"sampling must be 'reciprocal_tangent' or 'inverse', got {self.sampling!r}")
        if self.fusion not in ("gwc", "variance"):
            raise ValueError(f"fusion must be 'gwc' or 'variance', got {self.fusion!r}")
        if 128 % self.groups:
            raise ValueError(f"groups must divide the 128 feature channels, got {self.groups}")
        if self.view_weighting not in ("auto", "mean"):
            raise ValueError(f"view_weighting must be 'auto' or 'mean', got {self.view_weighting!r}")
        if self.architecture not in ("fova", "cascade", "360mvsnet"):
            raise ValueError(f"architecture must be 'fova', 'cascade' or '360mvsnet', got {self.architecture!r}")
        if self.release_compat and self.architecture != "fova":
            raise ValueError(f"release_compat applies to architecture 'fova' only, got {self.architecture!r}")
        # YAML and checkpoints hand lists; keep the frozen config hashable and comparable.
        object.__setattr__(self, "cascade_strides", tuple(self.cascade_strides))
        object.__setattr__(self, "cascade_hypotheses", tuple(self.cascade_hypotheses))
        if self.architecture != "fova":
            from fova_warp.cascade import check_cascade_config

            check_cascade_config(self)

    @property
    def mixing(self) -> bool:
        """Whether the feature net has the 1x1 mixing conv."""
        return self.canonical == "cube" if self.feature_mixing is None else self.feature_mixing

    def to_dict(self) -> dict[str, Any]:
        """Plain YAML/`torch.load(weights_only=True)`-safe mapping."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """Inverse of `to_dict`; unknown keys raise ValueError listing the valid ones."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"model_config: unknown key(s) {unknown}; valid keys: {names}")
        return cls(**data)


PRESETS: dict[str, ModelConfig] = {
    # The paper's models (supplementary, Implementation Details).
    "paper-erp": ModelConfig(canonical="erp", height=384, width=1024),
    "paper-cube": ModelConfig(canonical="cube", height=256, width=256),
    # CPU-sized architectures (benchmarks, tests): small canonical images and 32 hypotheses. The
    # `small` run preset (configs/small.yaml) trains at 192x384 without refinement.
    "small": ModelConfig(canonical="erp", height=64, width=128, num_hypotheses=32),
    "small-cube": ModelConfig(canonical="cube", height=32, width=32, num_hypotheses=32),
}


def model_preset(name: str, **overrides: Any) -> ModelConfig:
    """A named `ModelConfig` (`PRESETS`), with fields replaced by `overrides`."""
    if name not in PRESETS:
        raise ValueError(f"unknown model preset {name!r}; presets: {sorted(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)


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
    Distances are in the units of `canon_to_world`'s translations (baseline units when the
    pipeline normalises them). The refinement sees the coarse prediction detached, as released.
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

    # ------------------------------------------------------------------------------ checks

    def _check_inputs(self, images: torch.Tensor, valid: torch.Tensor, canon_to_world: torch.Tensor) -> None:
        for name, t in (("images", images), ("valid", valid), ("canon_to_world", canon_to_world)):
            if not isinstance(t, torch.Tensor):
                raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
        if not images.is_floating_point():
            raise TypeError(f"images must be floating point, got {images.dtype}")
        if self.is_cube:
            ok = images.dim() == 6 and images.shape[2:4] == (6, 3) and images.shape[-1] == images.shape[-2]
            want = "(B, V, 6, 3, W, W)"
        else:
            ok = images.dim() == 5 and images.shape[2] == 3
            want = "(B, V, 3, H, W)"
        if not ok:
            raise ValueError(f"images must be {want} for a {self.config.canonical} model, got {tuple(images.shape)}")
        b, v = images.shape[:2]
        h, w = images.shape[-2:]
        if v < 2:
            raise ValueError(f"images must hold a reference and at least one source (V >= 2), got V={v}")
        if h % STRIDE or w % STRIDE:
            raise ValueError(f"images: height and width must be multiples of {STRIDE}, got {h}x{w}")
        vshape = (b, v, 6, w, w) if self.is_cube else (b, v, h, w)
        if tuple(valid.shape) != vshape:
            raise ValueError(f"valid must have shape {vshape}, got {tuple(valid.shape)}")
        if tuple(canon_to_world.shape) != (b, v, 4, 4) or not canon_to_world.is_floating_point():
            raise ValueError(
                f"canon_to_world must be floating (B, V, 4, 4) = ({b}, {v}, 4, 4), got "
                f"{tuple(canon_to_world.shape)} {canon_to_world.dtype}"
            )

    # ----------------------------------------------------------------------------- forward

    def forward(
        self, images: torch.Tensor, valid: torch.Tensor, canon_to_world: torch.Tensor
    ) -> dict[str, torch.Tensor | None]:
        self._check_inputs(images, valid, canon_to_world)
        flip = self.config.release_compat and self.is_cube  # the release's faces are upside down
        if flip:
            images, valid = images.flip(-2), valid.flip(-2)
        b, v = images.shape[:2]
        valid = valid.bool()
        images = torch.where(valid.unsqueeze(-3), torch.nan_to_num(images, nan=0.0), 0.0)
        dtype = torch.float64 if images.dtype == torch.float64 else torch.float32
        src_from_ref = relative_pose(canon_to_world).to(dtype)
        # A feature texel (a 4x4 block) holds data when any pixel of its block does.
        feat_valid = F.max_pool2d(valid.flatten(0, -3).to(images.dtype), 4) > 0
        feat_valid = feat_valid.reshape(*valid.shape[:-2], *feat_valid.shape[-2:])

        if self.is_cube:
            present = valid.flatten(-2).any(-1)  # (B, V, 6)
            all_faces = CubeFaces(present.reshape(b * v, 6), self.pad_maps, self.config.cube_padding)
            sparse = self.features(all_faces.gather(images.flatten(0, 1)), all_faces)
            feats = all_faces.scatter(sparse).reshape(b, v, 6, *sparse.shape[1:])
            ref_faces = CubeFaces(present[:, 0], self.pad_maps, self.config.cube_padding)
            pad: Any = ref_faces
            to_sparse, to_dense = ref_faces.gather, ref_faces.scatter
            rgb = ref_faces.gather(images[:, 0])
            swept_faces = present[:, 0]  # the culled reference faces are not swept either
        else:
            pad = ErpPadding()
            feats = self.features(images.flatten(0, 1), pad)
            feats = feats.reshape(b, v, *feats.shape[1:])
            to_sparse = to_dense = None
            rgb = images[:, 0]
            swept_faces = None

        # With one source the weighting is the identity; it still runs in training so that every
        # parameter takes part in the graph (DDP requires it; the gradient is exactly 0).
        per_view = self.view_weighting is not None and (v > 2 or self.training)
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
        logits = self.regulariser(volume, pad)  # (N, 1, D, h, w)
        coarse = soft_argmin(logits[:, 0], self.hypotheses)  # (N, 1, h, w)

        refined = None
        if self.refinement is not None:
            inv0 = upsample_nearest(1.0 / coarse.detach().clamp(min=self.config.d_min), 4)
            residual = self.refinement(torch.cat([inv0.to(rgb.dtype), rgb], dim=1), pad)
            inv = self.config.refine_scale * residual.to(inv0.dtype) + inv0
            refined = 1.0 / clamp_min_straight_through(inv, 1.0 / self.config.d_max)
        if to_dense is not None:
            coarse = to_dense(coarse, float("nan"))
            refined = None if refined is None else to_dense(refined, float("nan"))
        if flip:
            coarse, refined = coarse.flip(-2), None if refined is None else refined.flip(-2)
        return {"coarse": coarse, "refined": refined, "distances": self.hypotheses}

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


def build_model(config: ModelConfig) -> nn.Module:
    """The network `config.architecture` names: FovaDepth, CascadeFovaDepth or MVSNet360.

    All three share `forward(images, valid, canon_to_world)` and its output dict.
    """
    if not isinstance(config, ModelConfig):
        raise TypeError(f"config must be a ModelConfig, got {type(config).__name__}")
    if config.architecture == "cascade":
        from fova_warp.cascade import CascadeFovaDepth

        return CascadeFovaDepth(config)
    if config.architecture == "360mvsnet":
        from fova_warp.baselines import MVSNet360

        return MVSNet360(config)
    return FovaDepth(config)


def load_model(checkpoint: str | Path | dict[str, Any], map_location: str | torch.device = "cpu") -> nn.Module:
    """The model (`build_model`) rebuilt from a checkpoint file (or its loaded dict), in eval mode.

    The file is read with `torch.load(weights_only=True)`; it must hold `model_config` (a
    `ModelConfig.to_dict()`) and `model` (the state_dict). `resnet_weights` is not re-read: the
    state_dict already holds every weight.
    """
    if isinstance(checkpoint, dict):
        state = checkpoint
    else:
        from fova_warp.checkpoint import load_checkpoint

        state = load_checkpoint(checkpoint, map_location=map_location)
    for key in ("model_config", "model"):
        if key not in state:
            raise ValueError(f"checkpoint has no {key!r} entry (keys: {sorted(state)})")
    config = dataclasses.replace(ModelConfig.from_dict(dict(state["model_config"])), resnet_weights=None)
    model = build_model(config)
    model.load_state_dict(state["model"])
    return model.to(map_location).eval()
