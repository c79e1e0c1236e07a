"""The model configuration: `ModelConfig` (one frozen dataclass, every field checked on
construction, the cascade's stage fields included) and its named presets.

Loading from a mapping (YAML, checkpoints) goes through `fova_warp.schema.from_dict`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal

STRIDE = 32  # the refinement encoder's total stride; the sweep runs at 1/4, the regulariser to 1/32
FEATURE_STRIDE = 4  # the finest sweep runs on 1/4-resolution features
REGULARISER_DIVISOR = 8  # the 3D U-Net halves D, H and W three times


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
    estimate: Literal["mean", "geometric_mean"] = "mean"
    """The distance an eval-mode model reads from its probability volume: the expectation of
    distance (the paper's) or of log distance (the probability-weighted geometric mean of the
    hypotheses, which a broad or two-peaked distribution pulls less toward the sparse far planes).
    Training regresses the expectation either way (the paper's loss)."""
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
    (`fova_warp.models.cascade`) or the 360MVSNet-style baseline (`fova_warp.models.mvsnet360`, ERP only)."""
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
        if self.estimate not in ("mean", "geometric_mean"):
            raise ValueError(f"estimate must be 'mean' or 'geometric_mean', got {self.estimate!r}")
        if self.estimate != "mean" and (self.release_compat or self.architecture != "fova"):
            raise ValueError(
                "estimate 'geometric_mean' is FovaDepth's own (architecture 'fova', release_compat false), "
                f"got architecture {self.architecture!r}, release_compat {self.release_compat}: set estimate=mean"
            )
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
            check_cascade_config(self)

    @property
    def mixing(self) -> bool:
        """Whether the feature net has the 1x1 mixing conv."""
        return self.canonical == "cube" if self.feature_mixing is None else self.feature_mixing

    def to_dict(self) -> dict[str, Any]:
        """Plain YAML/`torch.load(weights_only=True)`-safe mapping."""
        return dataclasses.asdict(self)


PRESETS: dict[str, ModelConfig] = {
    # The paper's models (supplementary, Implementation Details).
    "paper-erp": ModelConfig(canonical="erp", height=384, width=1024),
    "paper-cube": ModelConfig(canonical="cube", height=256, width=256),
    # CPU-sized architectures (benchmarks, tests): small canonical images and 32 hypotheses. The
    # `small` run preset (configs/small.yaml) trains at 192x384, is read at 256x512, without refinement.
    "small": ModelConfig(canonical="erp", height=64, width=128, num_hypotheses=32),
    "small-cube": ModelConfig(canonical="cube", height=32, width=32, num_hypotheses=32),
}


def model_preset(name: str, **overrides: Any) -> ModelConfig:
    """A named `ModelConfig` (`PRESETS`), with fields replaced by `overrides`."""
    if name not in PRESETS:
        raise ValueError(f"unknown model preset {name!r}; presets: {sorted(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)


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
