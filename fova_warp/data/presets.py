"""The synthetic presets: one frozen recipe per dataset (world, camera, rig, sizes) and their names.

`SyntheticDataset` (fova_warp.data.synthetic) renders a preset's groups on demand;
`build_preset` (fova_warp.data.prerender) writes one to the folder format.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

WORLDS = ("indoor", "outdoor")
CAMERAS = ("pinhole", "erp", "fisheye")
RIGS = ("pair", "erp-pairs", "sequence")


@dataclass(frozen=True)
class PresetConfig:
    """One synthetic dataset's recipe (sizes in pixels, lengths in metres, angles in degrees)."""

    world: str
    """"indoor" (rooms) or "outdoor" (a street)."""
    camera: str
    """"pinhole", "erp" or "fisheye" (KITTI-360-like unified/Mei model, ~190 deg)."""
    rig: str
    """"pair": reference + sources at random baselines looking at the same spot; "erp-pairs":
    upright views within `max_separation`; "sequence": views `step` apart along a heading."""
    num_samples: int
    """Groups in the dataset (overridable with --num)."""
    num_views: int = 2
    """Views per group (reference first); 2 or 3."""
    width: int = 128
    height: int = 96
    groups_per_scene: int = 8
    """Groups rendered from one world before the next world is built."""
    supersample: int = 2
    """Colour is the mean of s x s sub-pixel rays (antialiasing); distance is the centre ray's."""
    texture_size: int = 128
    fov: tuple[float, float] = (50.0, 90.0)
    """Pinhole horizontal field of view range."""
    baseline: tuple[float, float] = (0.1, 1.0)
    """"pair" rig: distance of each source from the reference."""
    max_separation: float = 2.0
    """"erp-pairs" rig: sources within this distance of the reference."""
    step: float = 1.0
    """"sequence" rig: nominal distance between consecutive views."""
    look: str = "side"
    """"sequence" rig: "side" (KITTI-360 fisheyes look sideways) or "forward" (DDAD front camera)."""
    height_range: tuple[float, float] = (1.0, 1.8)
    """Camera height above the floor/road."""
    min_overlap: float = 0.3
    """"pair" rig: fraction of reference pixels a source must see (else the pose is redrawn)."""

    def __post_init__(self) -> None:
        for key, allowed in (("world", WORLDS), ("camera", CAMERAS), ("rig", RIGS)):
            if getattr(self, key) not in allowed:
                raise ValueError(f"{key}: expected one of {allowed}, got {getattr(self, key)!r}")
        if self.num_views not in (2, 3):
            raise ValueError(f"num_views: expected 2 or 3, got {self.num_views}")
        for key in ("num_samples", "width", "height", "groups_per_scene", "supersample", "texture_size"):
            v = getattr(self, key)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{key}: expected a positive int, got {v!r}")
        if self.texture_size & (self.texture_size - 1):
            raise ValueError(f"texture_size: expected a power of two, got {self.texture_size}")
        if self.camera == "erp" and self.width != 2 * self.height:
            raise ValueError(f"width, height: an ERP preset needs width = 2 * height, got {self.width}x{self.height}")
        if self.look not in ("side", "forward"):
            raise ValueError(f"look: expected 'side' or 'forward', got {self.look!r}")


def _test_set(world: str, camera: str, rig: str, size: tuple[int, int], height_range: tuple[float, float]):
    """A test preset: 30 groups, three per world."""
    width, height = size
    return PresetConfig(
        world, camera, rig, num_samples=30, width=width, height=height, groups_per_scene=3, height_range=height_range
    )


PRESETS: dict[str, PresetConfig] = {
    # the default training set and both test sets, small enough to build on a laptop's CPU
    "indoor-pinhole-train": PresetConfig(
        "indoor", "pinhole", "pair", num_samples=320, width=128, height=96, groups_per_scene=10
    ),
    "erp-test": _test_set("indoor", "erp", "erp-pairs", (256, 128), height_range=(1.2, 1.7)),
    "fisheye-test": _test_set("indoor", "fisheye", "sequence", (192, 192), height_range=(1.0, 1.6)),
    # the outdoor counterparts (DDAD -> KITTI-360)
    "outdoor-pinhole-train": PresetConfig(
        "outdoor",
        "pinhole",
        "sequence",
        num_samples=320,
        width=160,
        height=96,
        groups_per_scene=10,
        look="forward",
        height_range=(1.4, 2.0),
    ),
    "outdoor-erp-test": _test_set("outdoor", "erp", "erp-pairs", (256, 128), height_range=(1.5, 2.2)),
    "outdoor-fisheye-test": _test_set("outdoor", "fisheye", "sequence", (192, 192), height_range=(1.4, 2.0)),
}


def get_preset(name: str | PresetConfig, **overrides: Any) -> PresetConfig:
    """A preset by name (or a config as is), with fields replaced by non-None `overrides`."""
    if isinstance(name, PresetConfig):
        cfg = name
    elif name in PRESETS:
        cfg = PRESETS[name]
    else:
        raise ValueError(f"preset: unknown name {name!r}; valid presets: {sorted(PRESETS)}")
    valid = {f for f in PresetConfig.__dataclass_fields__}
    unknown = sorted(set(overrides) - valid)
    if unknown:
        raise ValueError(f"unknown preset field(s) {unknown}; valid fields: {sorted(valid)}")
    kw = {k: v for k, v in overrides.items() if v is not None}
    return replace(cfg, **kw) if kw else cfg
