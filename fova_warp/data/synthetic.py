"""Synthetic multi-view datasets rendered on demand from the procedural worlds.

A preset (fova_warp.data.presets) fixes the world (indoor rooms or a street), the camera
(pinhole, ERP, fisheye), the rig (how the views of one group are placed) and the sizes.
`SyntheticDataset` renders group i deterministically from (preset, seed, i) on demand;
`fova_warp.data.prerender.build_preset` writes a dataset to the folder format. Rigs follow
the paper's data: ScanNet/DDAD-like pinhole pairs for training (FoV 50-90 deg, baselines
0.1-1 m), Matterport360-like ERP pairs within 2 m, and KITTI-360-like side-looking fisheye
sequences with ~1 m forward motion (third view 1 m back).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from fova_warp.cameras import Equirect, Mei, Pinhole
from fova_warp.data.presets import PresetConfig, get_preset
from fova_warp.data.render import WarpWorld, camera_rays, render_rays, render_view
from fova_warp.data.rooms import indoor_scene
from fova_warp.data.sample import Sample
from fova_warp.data.scenes import UP, Scene
from fova_warp.data.street import street_scene

# ------------------------------------------------------------------------------ pose helpers


def look_rotation(forward: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """cam_to_world rotation (3, 3) of a camera looking along `forward`, upright, then rolled."""
    z = np.asarray(forward, np.float64)
    z = z / np.linalg.norm(z)
    down = -UP
    x = np.cross(down, z)
    if np.linalg.norm(x) < 1e-6:  # looking straight up or down: any horizontal x
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], 1)
    c, s = math.cos(roll), math.sin(roll)
    return R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def direction(yaw: float, pitch: float) -> np.ndarray:
    """Unit vector with heading `yaw` (0 = +z, > 0 towards +x) and elevation `pitch` (> 0 up)."""
    return np.array([math.cos(pitch) * math.sin(yaw), -math.sin(pitch), math.cos(pitch) * math.cos(yaw)])


def pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def _jitter(R: np.ndarray, rng: np.random.Generator, deg: float) -> np.ndarray:
    """R followed by a small random rotation (angle ~ N(0, deg) per axis) in camera axes."""
    a = np.radians(rng.normal(0.0, deg, 3))
    th = np.linalg.norm(a)
    if th < 1e-12:
        return R
    k = a / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return R @ (np.eye(3) + math.sin(th) * Kx + (1 - math.cos(th)) * Kx @ Kx)


# ------------------------------------------------------------------------------ cameras


def make_camera(cfg: PresetConfig, rng: np.random.Generator):
    """The camera of one group (all its views share it, as in a real sequence)."""
    w, h = cfg.width, cfg.height
    if cfg.camera == "erp":
        return Equirect(w, h)
    if cfg.camera == "pinhole":
        fov = math.radians(rng.uniform(*cfg.fov))
        f = (w / 2.0) / math.tan(fov / 2.0)
        f_y = f * rng.uniform(0.98, 1.02)
        cx = (w - 1) / 2.0 + rng.normal(0.0, 0.01 * w)
        cy = (h - 1) / 2.0 + rng.normal(0.0, 0.01 * h)
        return Pinhole(f, f_y, cx, cy, w, h)
    # fisheye: KITTI-360 image_02's unified model, scaled to the preset size and jittered a little
    s = w / 1400.0
    j = rng.uniform(0.95, 1.05)
    return Mei(
        1336.32 * s * j,
        1335.79 * s * j,
        (716.94 + 0.5) * s - 0.5 + rng.normal(0, 0.005 * w),
        (705.76 + 0.5) * (h / 1400.0) - 0.5 + rng.normal(0, 0.005 * h),
        w,
        h,
        xi=2.2134 * rng.uniform(0.95, 1.05),
        k1=0.0168,
        k2=1.6549,
        max_angle=math.radians(95.0),
    )


# ------------------------------------------------------------------------------ the dataset


def preset_seed(name: str, seed: int) -> list[int]:
    """Seed words: the same seed gives different worlds for different presets (train != test)."""
    return [int(seed), zlib.crc32(name.encode())]


class SyntheticDataset(torch.utils.data.Dataset):
    """Groups rendered on demand; item i depends only on (preset, seed, i).

    preset: a name in PRESETS or a PresetConfig; num: override the number of groups; views,
    width, height: override the preset's. device: the Warp device that renders ("cuda:0" for
    large presets; samples come back on the CPU). Item i is a `Sample` (distances included)
    named `g{i:05d}`. Worlds are cached one at a time, so iterate in order for speed.
    """

    def __init__(
        self,
        preset: str | PresetConfig = "indoor-pinhole-train",
        num: int | None = None,
        seed: int = 0,
        views: int | None = None,
        width: int | None = None,
        height: int | None = None,
        name: str | None = None,
        device: str = "cpu",
    ) -> None:
        self.name = name if name is not None else (preset if isinstance(preset, str) else "custom")
        self.config = get_preset(preset, num_samples=num, num_views=views, width=width, height=height)
        self.seed = int(seed)
        self.device = device
        self._world: tuple[int, WarpWorld] | None = None

    def __len__(self) -> int:
        return self.config.num_samples

    def scene_index(self, index: int) -> int:
        return index // self.config.groups_per_scene

    def world(self, scene_index: int) -> WarpWorld:
        if self._world is None or self._world[0] != scene_index:
            rng = np.random.default_rng([*preset_seed(self.name, self.seed), scene_index, 0])
            build = indoor_scene if self.config.world == "indoor" else street_scene
            scene = build(rng, texture_size=self.config.texture_size)
            world = WarpWorld(scene, self.device)
            _auto_exposure(world, rng)
            self._world = (scene_index, world)
        return self._world[1]

    def __getitem__(self, index: int) -> Sample:
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} groups")
        world = self.world(self.scene_index(index))
        rng = np.random.default_rng([*preset_seed(self.name, self.seed), self.scene_index(index), 1, index])
        camera = make_camera(self.config, rng)
        poses = place_views(self.config, world, camera, rng)
        views = [render_view(world, camera, torch.from_numpy(T), supersample=self.config.supersample) for T in poses]
        return Sample(
            images=torch.stack([v.image for v in views]).cpu(),
            distances=torch.stack([v.distance for v in views]).cpu(),
            cameras=[camera] * len(views),
            cam_to_world=torch.from_numpy(np.stack(poses)),
            name=f"g{index:05d}",
        )

    def describe(self) -> dict[str, Any]:
        """What identifies this dataset's content (written into dataset.yaml)."""
        cfg = asdict(self.config)
        cfg = {k: list(v) if isinstance(v, tuple) else v for k, v in cfg.items()}
        return {"preset": self.name, "seed": self.seed, "config": cfg}


def _auto_exposure(world: WarpWorld, rng: np.random.Generator) -> None:
    """Per-world exposure from a coarse 360 probe at the free space's centre (same for all views)."""
    fs = world.scene.free_space.bounds
    centre = torch.tensor([(fs[0] + fs[1]) / 2, (fs[2] + fs[3]) / 2, (fs[4] + fs[5]) / 2], dtype=torch.float32)
    h, w = 16, 32
    v = (torch.arange(h, dtype=torch.float64) + 0.5) / h * math.pi
    u = (torch.arange(w, dtype=torch.float64) + 0.5) / w * 2 * math.pi - math.pi
    th, lon = torch.meshgrid(v, u, indexing="ij")
    d = torch.stack([th.sin() * lon.sin(), -th.cos(), th.sin() * lon.cos()], -1).float()
    hits = render_rays(world, centre, d)
    lum = hits.color @ torch.tensor([0.2126, 0.7152, 0.0722], device=hits.color.device)
    mean = float(lum.mean().clamp_min(1e-4))
    world.scene.exposure = float(world.scene.exposure * 0.25 / mean)


# ------------------------------------------------------------------------------ rigs


@dataclass
class _Probe:
    """Low-resolution geometry queries used to accept or reject camera placements."""

    world: WarpWorld
    camera: Any
    small: Any = field(init=False)

    def __post_init__(self) -> None:
        c = self.camera
        s = max(1, round(max(c.width, c.height) / 24))
        self.small = c.resized(max(2, c.width // s), max(2, c.height // s))

    def distances(self, T: np.ndarray) -> torch.Tensor:
        o, d, ok = camera_rays(self.small, torch.from_numpy(T), self.world.torch_device)
        return render_rays(self.world, o, d, shade=False).distance[ok]

    def clear(self, T: np.ndarray, near: float) -> bool:
        """No geometry closer than `near` in most of the view, and something is visible."""
        dist = self.distances(T)
        if dist.numel() == 0:
            return False
        close = torch.nan_to_num(dist, nan=1e9) < near
        return bool(close.float().mean() < 0.02) and bool(torch.isfinite(dist).any())

    def segment_free(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Nothing between camera centres a and b (so both stand in the same free region)."""
        v = b - a
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            return True
        hit = render_rays(
            self.world,
            torch.tensor(a, dtype=torch.float32),
            torch.tensor(v / n, dtype=torch.float32)[None],
            shade=False,
        )
        return not bool(torch.nan_to_num(hit.distance, nan=1e9)[0] < n + 0.1)

    def overlap(self, T_ref: np.ndarray, T_src: np.ndarray) -> float:
        """Fraction of the reference's (probe) pixels whose surface point the source sees."""
        o, d, ok = camera_rays(self.small, torch.from_numpy(T_ref), self.world.torch_device)
        hits = render_rays(self.world, o, d, shade=False)
        good = ok & hits.valid
        if not bool(good.any()):
            return 0.0
        pts = (o + d * hits.distance[..., None].nan_to_num(0.0))[good].double()
        Ts = torch.from_numpy(T_src).to(pts.device)
        local = (pts - Ts[:3, 3]) @ Ts[:3, :3]
        pix, _, valid = self.small.project(local)
        inside = valid & (pix.abs() <= 1.0).all(-1)
        return float(inside.double().mean())


def _free_position(fs, rng: np.random.Generator, height: float, margin: float) -> np.ndarray | None:
    x0, x1, _, _, z0, z1 = fs.bounds
    for _ in range(50):
        p = np.array([rng.uniform(x0, x1), -height, rng.uniform(z0, z1)])
        if fs.contains(p, margin):
            return p
    return None


def place_views(cfg: PresetConfig, world: WarpWorld, camera, rng: np.random.Generator) -> list[np.ndarray]:
    """cam_to_world (4, 4) float64 poses of one group's views, reference first.

    Redraws (up to a few hundred times) until every view stands in free space, sees no geometry
    closer than 0.3 m over more than 2 % of its image, and the views see each other's region.
    """
    scene: Scene = world.scene
    probe = _Probe(world, camera)
    near = 0.3 if scene.kind == "indoor" else 0.8
    margin = 0.25 if scene.kind == "indoor" else 0.6
    for _attempt in range(400):
        poses = _draw(cfg, scene, rng, probe, margin)
        if poses is None:
            continue
        centres = [T[:3, 3] for T in poses]
        if not all(scene.free_space.contains(c, margin) for c in centres):
            continue
        if not all(probe.segment_free(centres[0], c) for c in centres[1:]):
            continue
        if not all(probe.clear(T, near) for T in poses):
            continue
        if cfg.rig == "pair" and not all(probe.overlap(poses[0], T) >= cfg.min_overlap for T in poses[1:]):
            continue
        return poses
    raise RuntimeError("could not place the views of a group in this world after 400 attempts")


def _draw(
    cfg: PresetConfig, scene: Scene, rng: np.random.Generator, probe: _Probe, margin: float
) -> list[np.ndarray] | None:
    """One random draw of a group's poses for `cfg.rig` (reference first), or None if it found no place."""
    height = rng.uniform(*cfg.height_range)
    if cfg.rig == "sequence":
        return _draw_sequence(cfg, scene, rng, margin, height)
    p0 = _free_position(scene.free_space, rng, height, margin)
    if p0 is None:
        return None
    return _draw_pair(cfg, p0, rng, probe) if cfg.rig == "pair" else _draw_erp_pairs(cfg, p0, rng)


def _draw_pair(cfg: PresetConfig, p0: np.ndarray, rng: np.random.Generator, probe: _Probe) -> list[np.ndarray] | None:
    """Reference at p0; sources at random baselines around it, all looking at the spot it looks at."""
    yaw = rng.uniform(-math.pi, math.pi)
    pitch = math.radians(float(np.clip(rng.normal(-5.0, 12.0), -40.0, 30.0)))
    R0 = look_rotation(direction(yaw, pitch), math.radians(rng.normal(0.0, 3.0)))
    T0 = pose(R0, p0)
    dist = probe.distances(T0)
    if dist.numel() == 0 or not bool(torch.isfinite(dist).any()):
        return None
    focus = p0 + R0[:, 2] * float(dist.nan_to_num(nan=float(dist.nanmedian())).median())
    poses = [T0]
    for _ in range(cfg.num_views - 1):
        b = rng.uniform(*cfg.baseline)
        v = rng.normal(0.0, 1.0, 3) * np.array([1.0, 0.35, 1.0])
        p = p0 + b * v / np.linalg.norm(v)
        R = look_rotation(focus - p, math.radians(rng.normal(0.0, 3.0)))
        poses.append(pose(_jitter(R, rng, 4.0), p))
    return poses


def _draw_erp_pairs(cfg: PresetConfig, p0: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """Upright views at random headings: the reference at p0, the sources within `max_separation`."""
    poses = [pose(look_rotation(direction(rng.uniform(-math.pi, math.pi), 0.0)), p0)]
    for _ in range(cfg.num_views - 1):
        sep = cfg.max_separation * math.sqrt(rng.uniform(0.02, 1.0))  # area-uniform within the disc
        a = rng.uniform(-math.pi, math.pi)
        p = p0 + np.array([sep * math.sin(a), rng.normal(0.0, 0.05), sep * math.cos(a)])
        poses.append(pose(look_rotation(direction(rng.uniform(-math.pi, math.pi), 0.0)), p))
    return poses


def _draw_sequence(
    cfg: PresetConfig, scene: Scene, rng: np.random.Generator, margin: float, height: float
) -> list[np.ndarray] | None:
    """A platform moving `step` per frame along a heading; view order ref, +1, -1."""
    fs = scene.free_space
    if scene.kind == "outdoor":
        x0, x1, _, _, z0, z1 = fs.bounds
        p0 = np.array([rng.uniform(x0, x1), -height, rng.uniform(z0, z1)])
        heading = rng.normal(0.0, math.radians(3.0))
    else:
        p0 = _free_position(fs, rng, height, margin)
        if p0 is None:
            return None
        heading = rng.uniform(-math.pi, math.pi)
    if cfg.look == "side":
        look_yaw = heading + (math.pi / 2 if rng.uniform() < 0.5 else -math.pi / 2) + rng.normal(0.0, 0.1)
    else:
        look_yaw = heading + rng.normal(0.0, 0.15)
    pitch = rng.normal(0.0, math.radians(3.0))
    fwd = direction(heading, 0.0)
    offsets = [0.0, 1.0, -1.0][: cfg.num_views]
    poses = []
    for k in offsets:
        step = cfg.step * (1.0 + rng.normal(0.0, 0.08)) if k else 0.0
        p = p0 + fwd * step * (1 if k >= 0 else -1)
        R = look_rotation(direction(look_yaw + rng.normal(0.0, 0.01), pitch), rng.normal(0.0, math.radians(1.0)))
        poses.append(pose(R, p))
    return poses
