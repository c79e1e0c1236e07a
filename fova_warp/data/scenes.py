"""Procedural worlds in metres, deterministic from a seed: indoor rooms and an outdoor street.

World frame: x right, y down, z forward (OpenCV-like, so an identity camera pose is an upright
camera looking along +z); the ground is the plane y = 0 and heights are -y. A `Scene` is plain
numpy (triangles with per-corner texture coordinates in metres and shading normals, analytic
spheres, materials with procedural textures, lights, ambient and sky) plus a `FreeSpace` that
says where a camera may stand. `fova_warp.data.render` turns it into Warp arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fova_warp.data.textures import make_texture

UP = np.array([0.0, -1.0, 0.0])  # world "up" (y points down)


@dataclass(frozen=True)
class Material:
    texture: np.ndarray  # (T, T, 3) float32 linear albedo
    scale: float  # metres per texture repeat
    emission: float = 0.0  # emitted radiance as a multiple of the albedo


@dataclass(frozen=True)
class Light:
    kind: str  # "directional" (vector: direction towards the light) or "point" (vector: position)
    vector: tuple[float, float, float]
    color: tuple[float, float, float]


@dataclass
class FreeSpace:
    """Where cameras may stand: inside `bounds` and outside every obstacle box (all in metres).

    bounds: (xmin, xmax, ymin, ymax, zmin, zmax) world box of allowed camera centres.
    obstacles: (K, 6) world AABBs (same layout) of furniture, cars, poles...
    """

    bounds: tuple[float, float, float, float, float, float]
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))

    def contains(self, p: np.ndarray, margin: float = 0.0) -> bool:
        x0, x1, y0, y1, z0, z1 = self.bounds
        if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1 and z0 <= p[2] <= z1):
            return False
        if len(self.obstacles) == 0:
            return True
        o = self.obstacles
        inside = (
            (o[:, 0] - margin <= p[0])
            & (p[0] <= o[:, 1] + margin)
            & (o[:, 2] - margin <= p[1])
            & (p[1] <= o[:, 3] + margin)
            & (o[:, 4] - margin <= p[2])
            & (p[2] <= o[:, 5] + margin)
        )
        return not bool(inside.any())


@dataclass
class Scene:
    """A world ready to render. Shapes: F faces, S spheres, M materials."""

    vertices: np.ndarray  # (3F, 3) float32: faces are unshared corner triples
    corner_uv: np.ndarray  # (3F, 2) float32, metres
    corner_normal: np.ndarray  # (3F, 3) float32, unit (or 0: use the face normal)
    face_material: np.ndarray  # (F,) int32
    spheres: np.ndarray  # (S, 4) float32: centre, radius
    sphere_material: np.ndarray  # (S,) int32
    materials: list[Material]
    lights: list[Light]
    ambient_up: tuple[float, float, float]
    ambient_down: tuple[float, float, float]
    sky_zenith: tuple[float, float, float]
    sky_horizon: tuple[float, float, float]
    exposure: float  # linear radiance multiplier before tone mapping
    free_space: FreeSpace
    kind: str  # "indoor" | "outdoor"

    @property
    def num_triangles(self) -> int:
        return int(self.face_material.shape[0])


class SceneBuilder:
    """Accumulates textured triangles and spheres; every primitive helper emits both sides' UVs."""

    def __init__(self) -> None:
        self._v: list[np.ndarray] = []
        self._uv: list[np.ndarray] = []
        self._n: list[np.ndarray] = []
        self._m: list[np.ndarray] = []
        self.spheres: list[tuple[float, float, float, float]] = []
        self.sphere_material: list[int] = []
        self.materials: list[Material] = []
        self.obstacles: list[tuple[float, ...]] = []

    # ------------------------------------------------------------------ materials
    def material(
        self,
        kind: str,
        rng: np.random.Generator,
        size: int,
        emission: float = 0.0,
        scale: float | None = None,
        tint: np.ndarray | None = None,
    ) -> int:
        tex, s = make_texture(kind, rng, size)
        if tint is not None:
            tex = np.clip(tex * np.asarray(tint, np.float32), 0.0, 1.0)
        self.materials.append(Material(tex, s if scale is None else scale, emission))
        return len(self.materials) - 1

    # ------------------------------------------------------------------ primitives
    def triangles(self, v: np.ndarray, uv: np.ndarray, m: int, n: np.ndarray | None = None) -> None:
        """v: (F, 3, 3) corners; uv: (F, 3, 2) metres; n: (F, 3, 3) shading normals or None (flat)."""
        v = np.asarray(v, np.float64).reshape(-1, 3, 3)
        if n is None:
            fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
            fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
            n = np.repeat(fn[:, None], 3, 1)
        self._v.append(v.reshape(-1, 3))
        self._uv.append(np.asarray(uv, np.float64).reshape(-1, 2))
        self._n.append(np.asarray(n, np.float64).reshape(-1, 3))
        self._m.append(np.full(v.shape[0], m, np.int32))

    def quad(self, o: np.ndarray, a: np.ndarray, b: np.ndarray, m: int, uv0: tuple[float, float] = (0.0, 0.0)) -> None:
        """Parallelogram o, o+a, o+a+b, o+b; texture coordinates are metres along a and b."""
        o, a, b = (np.asarray(x, np.float64) for x in (o, a, b))
        la, lb = np.linalg.norm(a), np.linalg.norm(b)
        p = np.stack([o, o + a, o + a + b, o + b])
        t = np.array([[0, 0], [la, 0], [la, lb], [0, lb]], np.float64) + np.asarray(uv0)
        self.triangles(p[[0, 1, 2, 0, 2, 3]].reshape(2, 3, 3), t[[0, 1, 2, 0, 2, 3]].reshape(2, 3, 2), m)

    def box(
        self,
        center,
        size,
        m: int,
        yaw: float = 0.0,
        obstacle: bool = True,
        inward: bool = False,
        faces: str = "xXyYzZ",
        tile: float | None = None,
    ) -> None:
        """Box of `size` (sx, sy, sz) around `center`, rotated by `yaw` about the vertical axis.

        faces picks sides: x/X = -x/+x, y/Y = -y (top)/+y (bottom), z/Z = -z/+z. tile splits
        each side into a grid of cells at most `tile` metres wide (finer meshes, same surface).
        """
        c = np.asarray(center, np.float64)
        h = np.asarray(size, np.float64) / 2
        R = yaw_matrix(yaw)
        ex, ey, ez = R[:, 0] * h[0], R[:, 1] * h[1], R[:, 2] * h[2]
        sides = {
            "x": (c - ex - ey - ez, 2 * ez, 2 * ey),
            "X": (c + ex - ey - ez, 2 * ey, 2 * ez),
            "y": (c - ex - ey - ez, 2 * ex, 2 * ez),
            "Y": (c - ex + ey - ez, 2 * ez, 2 * ex),
            "z": (c - ex - ey - ez, 2 * ey, 2 * ex),
            "Z": (c - ex - ey + ez, 2 * ex, 2 * ey),
        }
        for key in faces:
            o, a, b = sides[key]
            if inward:
                o, a, b = o, b, a
            uv0 = (float(c @ a) * 0.1, float(c @ b) * 0.1)
            na = 1 if tile is None else max(1, math.ceil(np.linalg.norm(a) / tile))
            nb = 1 if tile is None else max(1, math.ceil(np.linalg.norm(b) / tile))
            la, lb = np.linalg.norm(a), np.linalg.norm(b)
            for i in range(na):
                for j in range(nb):
                    self.quad(
                        o + a * i / na + b * j / nb, a / na, b / nb, m, uv0=(uv0[0] + la * i / na, uv0[1] + lb * j / nb)
                    )
        if obstacle:
            ext = np.abs(R) @ h
            self.obstacles.append(tuple(np.stack([c - ext, c + ext], 1).reshape(-1)))

    def cylinder(
        self, base, radius: float, height: float, m: int, segments: int = 24, caps: bool = True, obstacle: bool = True
    ) -> None:
        """Vertical cylinder standing on `base` (its bottom centre), smooth shading normals."""
        b = np.asarray(base, np.float64)
        ang = np.linspace(0.0, 2 * np.pi, segments + 1)
        ring = np.stack([np.sin(ang), np.zeros_like(ang), np.cos(ang)], 1)
        lo = b + radius * ring
        hi = lo + UP * height
        i = np.arange(segments)
        v = np.stack([lo[i], hi[i], hi[i + 1], lo[i], hi[i + 1], lo[i + 1]], 1).reshape(-1, 3, 3)
        n = np.stack([ring[i], ring[i], ring[i + 1], ring[i], ring[i + 1], ring[i + 1]], 1).reshape(-1, 3, 3)
        s = ang * radius
        uv = np.stack(
            [
                np.stack([s[i], np.zeros(segments)], 1),
                np.stack([s[i], np.full(segments, height)], 1),
                np.stack([s[i + 1], np.full(segments, height)], 1),
                np.stack([s[i], np.zeros(segments)], 1),
                np.stack([s[i + 1], np.full(segments, height)], 1),
                np.stack([s[i + 1], np.zeros(segments)], 1),
            ],
            1,
        ).reshape(-1, 3, 2)
        self.triangles(v, uv, m, n)
        if caps:
            top = b + UP * height
            for centre, rim in ((top, hi), (b, lo)):
                cv = np.stack([np.repeat(centre[None], segments, 0), rim[i], rim[i + 1]], 1)
                cuv = cv[..., [0, 2]] - centre[[0, 2]]
                self.triangles(cv, cuv, m)
        if obstacle:
            self.obstacles.append((b[0] - radius, b[0] + radius, b[1] - height, b[1], b[2] - radius, b[2] + radius))

    def sphere(self, center, radius: float, m: int, obstacle: bool = True) -> None:
        self.spheres.append((float(center[0]), float(center[1]), float(center[2]), float(radius)))
        self.sphere_material.append(m)
        if obstacle:
            c = np.asarray(center, np.float64)
            self.obstacles.append(tuple(np.stack([c - radius, c + radius], 1).reshape(-1)))

    def wall(
        self,
        origin,
        along,
        up,
        length: float,
        height: float,
        m: int,
        holes: list[tuple[float, float, float, float]] = (),
    ) -> None:
        """Rectangle origin + s*along + t*up (s in [0, length], t in [0, height]) minus holes.

        holes: (s0, s1, t0, t1) rectangles cut out (doorways, windows); the rest is tiled with
        the grid of all hole edges so that texture coordinates stay continuous across pieces.
        """
        o, a, u = (np.asarray(x, np.float64) for x in (origin, along, up))
        a = a / np.linalg.norm(a)
        u = u / np.linalg.norm(u)
        ss = sorted({0.0, length, *[h[0] for h in holes], *[h[1] for h in holes]})
        ts = sorted({0.0, height, *[h[2] for h in holes], *[h[3] for h in holes]})
        for s0, s1 in zip(ss[:-1], ss[1:], strict=True):
            for t0, t1 in zip(ts[:-1], ts[1:], strict=True):
                sm, tm = (s0 + s1) / 2, (t0 + t1) / 2
                if any(h[0] <= sm <= h[1] and h[2] <= tm <= h[3] for h in holes):
                    continue
                if s1 - s0 < 1e-6 or t1 - t0 < 1e-6:
                    continue
                self.quad(o + a * s0 + u * t0, a * (s1 - s0), u * (t1 - t0), m, uv0=(s0, t0))

    # ------------------------------------------------------------------ result
    def build(self, **kw) -> Scene:
        v = np.concatenate(self._v, 0) if self._v else np.zeros((0, 3))
        return Scene(
            vertices=v.astype(np.float32),
            corner_uv=np.concatenate(self._uv, 0).astype(np.float32),
            corner_normal=np.concatenate(self._n, 0).astype(np.float32),
            face_material=np.concatenate(self._m, 0).astype(np.int32),
            spheres=np.asarray(self.spheres, np.float32).reshape(-1, 4),
            sphere_material=np.asarray(self.sphere_material, np.int32),
            materials=list(self.materials),
            **kw,
        )


def yaw_matrix(yaw: float) -> np.ndarray:
    """Rotation about the world vertical (y) axis; yaw > 0 turns +z towards +x."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _placer(x: float, z: float, R: np.ndarray):
    """Local offset (dx, dy, dz) of an object at floor point (x, 0, z) with rotation R -> world point."""
    origin = np.array([x, 0.0, z])
    return lambda dx, dy, dz: origin + R @ np.array([dx, dy, dz])


def _color_temperature(rng: np.random.Generator, warm: tuple[float, float] = (-0.3, 0.3)) -> np.ndarray:
    """A light colour between cool blue-white and warm orange-white, unit luminance-ish."""
    w = rng.uniform(*warm)
    c = np.array([1.0 + 0.45 * w, 1.0 + 0.05 * w, 1.0 - 0.55 * w])
    return c / (0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2])


# ====================================================================================== indoor


def _furniture(
    b: SceneBuilder,
    rng: np.random.Generator,
    room: tuple[float, float, float, float],
    height: float,
    mats: dict[str, list[int]],
    count: int,
    detail: float,
) -> None:
    """Place `count` furniture-like items in the room footprint (x0, x1, z0, z1) without overlap."""
    x0, x1, z0, z1 = room
    placed: list[tuple[float, float, float]] = []  # (x, z, radius)
    for _ in range(count * 8):
        if len(placed) >= count:
            break
        kind = rng.choice(
            ["table", "cabinet", "shelf", "sofa", "column", "ball", "lamp", "chair", "crate"],
            p=[0.15, 0.13, 0.12, 0.1, 0.1, 0.08, 0.1, 0.12, 0.1],
        )
        r = {
            "table": 0.9,
            "cabinet": 0.7,
            "shelf": 0.8,
            "sofa": 1.1,
            "column": 0.4,
            "ball": 0.5,
            "lamp": 0.3,
            "chair": 0.45,
            "crate": 0.5,
        }[kind] * rng.uniform(0.7, 1.3)
        against_wall = kind in ("cabinet", "shelf", "sofa") and rng.uniform() < 0.7
        if against_wall:
            side = int(rng.integers(4))
            t = rng.uniform(0.15, 0.85)
            x = [x0 + r * 0.55, x1 - r * 0.55, x0 + t * (x1 - x0), x0 + t * (x1 - x0)][side]
            z = [z0 + t * (z1 - z0), z0 + t * (z1 - z0), z0 + r * 0.55, z1 - r * 0.55][side]
            yaw = [np.pi / 2, -np.pi / 2, 0.0, np.pi][side]
        else:
            x, z = rng.uniform(x0 + r, x1 - r), rng.uniform(z0 + r, z1 - r)
            yaw = rng.uniform(-np.pi, np.pi) if rng.uniform() < 0.5 else rng.integers(4) * np.pi / 2
        if x1 - x0 < 2 * r or z1 - z0 < 2 * r:
            continue
        if any((x - px) ** 2 + (z - pz) ** 2 < (r + pr) ** 2 for px, pz, pr in placed):
            continue
        placed.append((x, z, r))
        R = yaw_matrix(yaw)
        at = _placer(x, z, R)
        wood = int(rng.choice(mats["wood"]))
        soft = int(rng.choice(mats["soft"]))
        hard = int(rng.choice(mats["hard"]))
        if kind == "table":
            w, d, hgt = rng.uniform(0.8, 1.8), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.8)
            b.box(at(0, -hgt + 0.02, 0), (w, 0.04, d), wood, yaw)
            for sx in (-1, 1):
                for sz in (-1, 1):
                    b.box(
                        at(sx * (w / 2 - 0.05), -(hgt - 0.02) / 2, sz * (d / 2 - 0.05)),
                        (0.05, hgt - 0.04, 0.05),
                        wood,
                        yaw,
                    )
            if rng.uniform() < 0.6:  # something on the table
                b.sphere(at(rng.uniform(-w / 3, w / 3), -hgt - 0.1, 0), 0.08 + 0.04 * rng.uniform(), hard)
        elif kind == "chair":
            s, hgt = rng.uniform(0.4, 0.5), rng.uniform(0.42, 0.48)
            b.box(at(0, -hgt, 0), (s, 0.04, s), wood, yaw)
            b.box(at(0, -hgt - 0.25, -s / 2 + 0.02), (s, 0.5, 0.03), wood, yaw)
            for sx in (-1, 1):
                for sz in (-1, 1):
                    b.box(at(sx * (s / 2 - 0.03), -hgt / 2, sz * (s / 2 - 0.03)), (0.035, hgt, 0.035), wood, yaw)
        elif kind == "cabinet":
            w, d, hgt = rng.uniform(0.6, 1.6), rng.uniform(0.4, 0.6), rng.uniform(0.6, 2.0)
            b.box(at(0, -hgt / 2, 0), (w, hgt, d), wood if rng.uniform() < 0.6 else hard, yaw)
            if rng.uniform() < 0.5:
                b.box(at(0, -hgt - 0.15, 0), (0.25, 0.3, 0.25), hard, yaw)
        elif kind == "shelf":
            w, d, hgt = rng.uniform(0.8, 1.6), rng.uniform(0.3, 0.45), rng.uniform(1.2, 2.2)
            n_boards = int(rng.integers(3, 6))
            for side in (-1, 1):
                b.box(at(side * w / 2, -hgt / 2, 0), (0.03, hgt, d), wood, yaw)
            b.box(at(0, -hgt / 2, -d / 2), (w, hgt, 0.02), wood, yaw)
            for k in range(n_boards):
                y = -(k + 0.05) * hgt / n_boards
                b.box(at(0, y, 0), (w, 0.025, d), wood, yaw)
                # books: many small boxes (realistic clutter; most of an indoor scene's triangles)
                pos = -w / 2 + 0.03
                while pos < w / 2 - 0.06 and rng.uniform() < 0.97:
                    bw = rng.uniform(0.02, 0.06) * (1.0 if detail >= 1 else 2.0)
                    bh = rng.uniform(0.5, 0.85) * hgt / n_boards
                    if pos + bw > w / 2 - 0.03:
                        break
                    mb = int(rng.choice(mats["books"]))
                    b.box(
                        at(pos + bw / 2, y - 0.0125 - bh / 2, rng.uniform(-0.02, 0.02)),
                        (bw * 0.95, bh, d * rng.uniform(0.6, 0.9)),
                        mb,
                        yaw,
                        obstacle=False,
                    )
                    pos += bw + (rng.uniform(0.1, 0.4) if rng.uniform() < 0.05 else 0.0)
        elif kind == "sofa":
            w, d = rng.uniform(1.4, 2.2), rng.uniform(0.8, 1.0)
            b.box(at(0, -0.22, 0), (w, 0.44, d), soft, yaw)
            b.box(at(0, -0.6, -d / 2 + 0.1), (w, 0.45, 0.2), soft, yaw)
            for side in (-1, 1):
                b.box(at(side * (w / 2 - 0.1), -0.55, 0), (0.2, 0.25, d), soft, yaw)
        elif kind == "column":
            rad = rng.uniform(0.1, 0.35)
            b.cylinder(at(0, 0, 0), rad, height, hard, segments=max(12, int(32 * detail)), caps=False)
        elif kind == "ball":
            rad = rng.uniform(0.15, 0.45)
            b.sphere(at(0, -rad, 0), rad, int(rng.choice(mats["hard"] + mats["soft"])))
        elif kind == "lamp":
            hgt = rng.uniform(1.2, 1.8)
            b.cylinder(at(0, 0, 0), 0.15, 0.03, hard, segments=16)
            b.cylinder(at(0, -0.03, 0), 0.015, hgt, hard, segments=8)
            b.sphere(at(0, -hgt - 0.12, 0), 0.15, mats["glow"][0])
        else:  # crate / bin
            if rng.uniform() < 0.5:
                s = rng.uniform(0.3, 0.7)
                b.box(at(0, -s / 2, 0), (s, s, s), wood, yaw)
            else:
                b.cylinder(
                    at(0, 0, 0), rng.uniform(0.15, 0.3), rng.uniform(0.3, 0.8), hard, segments=max(12, int(24 * detail))
                )


def indoor_scene(seed: int | np.random.Generator, texture_size: int = 128, detail: float = 1.0) -> Scene:
    """A main room (3-12 m a side, 2.4-4 m high) with doorways into neighbouring rooms, furniture,
    pictures, windows (bright panels) and ceiling lights. Cameras stay in the main room.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    b = SceneBuilder()
    ts = texture_size
    floor_m = b.material(str(rng.choice(["planks", "tiles", "carpet", "stone", "marble", "wood"])), rng, ts)
    wall_m = [
        b.material(str(rng.choice(["plaster", "plaster", "stripes", "bricks", "noise", "tiles"])), rng, ts)
        for _ in range(2)
    ]
    ceil_m = b.material("plaster", rng, ts)
    mats = {
        "wood": [b.material(str(rng.choice(["wood", "planks"])), rng, ts) for _ in range(2)],
        "soft": [b.material(str(rng.choice(["fabric", "carpet", "noise"])), rng, ts) for _ in range(2)],
        "hard": [
            b.material(str(rng.choice(["marble", "granite", "noise", "stone", "tiles"])), rng, ts) for _ in range(2)
        ],
        "books": [b.material(str(rng.choice(["stripes", "noise", "fabric"])), rng, 32, scale=0.3) for _ in range(3)],
        "glow": [b.material("plaster", rng, 16, emission=float(rng.uniform(2.0, 5.0)))],
    }
    frame_m = b.material("wood", rng, 32)
    window_m = b.material("noise", rng, 64, emission=float(rng.uniform(3.0, 8.0)), tint=np.array([0.9, 0.95, 1.0]))

    wx, wz = rng.uniform(3.0, 12.0), rng.uniform(3.0, 12.0)
    hgt = rng.uniform(2.4, 4.0)
    x0, x1, z0, z1 = -wx / 2, wx / 2, -wz / 2, wz / 2
    thick = 0.15
    # four walls: (origin, along, length); holes get appended as (s0, s1, t0, t1)
    walls = {
        "z0": [np.array([x0, 0, z0]), np.array([1.0, 0, 0]), wx, []],
        "x1": [np.array([x1, 0, z0]), np.array([0, 0, 1.0]), wz, []],
        "z1": [np.array([x1, 0, z1]), np.array([-1.0, 0, 0]), wx, []],
        "x0": [np.array([x0, 0, z1]), np.array([0, 0, -1.0]), wz, []],
    }
    inward = {
        "z0": np.array([0, 0, 1.0]),
        "x1": np.array([-1.0, 0, 0]),
        "z1": np.array([0, 0, -1.0]),
        "x0": np.array([1.0, 0, 0]),
    }
    wall_mat = {k: wall_m[i % 2] for i, k in enumerate(walls)}
    decor: dict[str, list[tuple[float, float]]] = {k: [] for k in walls}  # wall spans already used
    door_walls = rng.choice(list(walls), size=int(rng.integers(1, 3)), replace=False)
    for key in door_walls:
        o, a, length, holes = walls[key]
        dw, dh = rng.uniform(0.8, 1.6), min(rng.uniform(2.0, 2.3), hgt - 0.1)
        s0 = rng.uniform(0.3, max(0.31, length - dw - 0.3))
        holes.append((s0, s0 + dw, 0.0, dh))
        # door jambs through the wall thickness
        out = -inward[key]
        p0 = o + a * s0
        p1 = o + a * (s0 + dw)
        b.quad(p0, out * thick, UP * dh, wall_mat[key])
        b.quad(p1, UP * dh, out * thick, wall_mat[key])
        b.quad(p0 + UP * dh, a * dw, out * thick, wall_mat[key])
        b.quad(p0, a * dw, out * thick, floor_m)  # threshold between the two floors
        # the neighbouring room behind the doorway: an inward box without its near side, and
        # that side as a wall with the same doorway cut out
        nd = rng.uniform(2.5, 5.0)
        nw = rng.uniform(max(dw + 1.0, 2.5), 6.0)
        mid = o + a * (s0 + dw / 2) + out * (thick + nd / 2)
        span = np.abs(a) * nw + np.abs(out) * nd
        nbox_mat = b.material(str(rng.choice(["plaster", "bricks", "noise"])), rng, ts)
        near_face = {"z0": "Z", "x1": "x", "z1": "z", "x0": "X"}[key]
        b.box(
            mid + UP * hgt / 2,
            span + np.array([0, hgt, 0]),
            nbox_mat,
            inward=True,
            obstacle=False,
            faces="".join(f for f in "xXyYzZ" if f != near_face),
        )
        origin = o + out * thick + a * (s0 + dw / 2 - nw / 2)
        hs = nw / 2 - dw / 2
        b.wall(origin, a, UP, nw, hgt, nbox_mat, holes=[(hs, hs + dw, 0.0, dh)])
        if rng.uniform() < 0.5:
            b.sphere(mid + out * (nd / 2 - 0.6) + UP * 0.4, 0.4, int(rng.choice(mats["hard"])), obstacle=False)
    # windows: bright emissive panels in frames on walls without doors
    for key in walls:
        if key in door_walls or rng.uniform() < 0.4:
            continue
        o, a, length, holes = walls[key]
        if length < 1.5:
            continue
        ww, wh = rng.uniform(0.8, min(2.5, length - 0.6)), rng.uniform(0.8, min(1.6, hgt - 1.2))
        s0, t0 = rng.uniform(0.3, length - ww - 0.3), rng.uniform(0.8, hgt - wh - 0.2)
        n_in = inward[key]
        decor[key].append((s0 - 0.1, s0 + ww + 0.1))
        b.quad(o + a * s0 + UP * t0 + n_in * 0.005, a * ww, UP * wh, window_m)
        centre = o + a * (s0 + ww / 2) + UP * (t0 + wh / 2) + n_in * 0.03
        ext = np.abs(a) * (ww + 0.12) + np.abs(n_in) * 0.06
        for dt in (-wh / 2 - 0.03, wh / 2 + 0.03):
            b.box(centre + UP * dt, ext + np.array([0, 0.06, 0]), frame_m, obstacle=False)
        for ds in (-ww / 2 - 0.03, ww / 2 + 0.03):
            b.box(
                centre + a * ds, np.abs(a) * 0.06 + np.abs(n_in) * 0.06 + np.array([0, wh, 0]), frame_m, obstacle=False
            )
    for key, (o, a, length, holes) in walls.items():
        b.wall(o, a, UP, length, hgt, wall_mat[key], holes=holes)
        # pictures on the wall, where there is no hole
        for _ in range(int(rng.integers(0, 3))):
            pw, ph = rng.uniform(0.3, 1.2), rng.uniform(0.3, 0.9)
            s0, t0 = rng.uniform(0.2, max(0.21, length - pw - 0.2)), rng.uniform(1.0, max(1.01, hgt - ph - 0.2))
            if any(not (s0 + pw < h[0] or s0 > h[1]) for h in [*holes, *decor[key]]):
                continue
            decor[key].append((s0 - 0.1, s0 + pw + 0.1))
            pm = b.material("painting", rng, 64, scale=max(pw, ph))
            n_in = inward[key]
            centre = o + a * (s0 + pw / 2) + UP * (t0 + ph / 2) + n_in * 0.02
            b.box(
                centre,
                np.abs(a) * (pw + 0.08) + np.abs(n_in) * 0.04 + np.array([0, ph + 0.08, 0]),
                frame_m,
                obstacle=False,
            )
            b.quad(o + a * s0 + UP * t0 + n_in * 0.041, a * pw, UP * ph, pm)
    b.quad(np.array([x0, 0, z0]), np.array([0, 0, wz]), np.array([wx, 0, 0]), floor_m)  # floor, normal -y
    b.quad(np.array([x0, -hgt, z0]), np.array([wx, 0, 0]), np.array([0, 0, wz]), ceil_m)  # ceiling
    if rng.uniform() < 0.5:  # a rug
        rw, rd = rng.uniform(1.0, min(3.0, wx - 0.5)), rng.uniform(1.0, min(3.0, wz - 0.5))
        b.box(
            (rng.uniform(x0 + rw / 2, x1 - rw / 2), -0.005, rng.uniform(z0 + rd / 2, z1 - rd / 2)),
            (rw, 0.01, rd),
            b.material("carpet", rng, ts),
            obstacle=False,
            faces="y",
        )
    count = int(np.clip(rng.poisson(wx * wz / 6.0) + 2, 2, 16))
    _furniture(b, rng, (x0 + 0.05, x1 - 0.05, z0 + 0.05, z1 - 0.05), hgt, mats, count, detail)

    lights: list[Light] = []
    n_lights = int(rng.integers(1, 4))
    power = rng.uniform(4.0, 10.0) * (wx * wz / 30.0 + 0.5)
    for _ in range(n_lights):
        lx, lz = rng.uniform(x0 + 0.5, x1 - 0.5), rng.uniform(z0 + 0.5, z1 - 0.5)
        b.box((lx, -hgt + 0.02, lz), (0.4, 0.04, 0.4), mats["glow"][0], obstacle=False)
        col = _color_temperature(rng) * power / n_lights
        lights.append(Light("point", (float(lx), float(-hgt + 0.3), float(lz)), tuple(float(c) for c in col)))
    amb = _color_temperature(rng) * rng.uniform(0.15, 0.35)
    free = FreeSpace(
        bounds=(x0 + 0.3, x1 - 0.3, -hgt + 0.3, -0.3, z0 + 0.3, z1 - 0.3),
        obstacles=np.asarray(b.obstacles, np.float64).reshape(-1, 6),
    )
    return b.build(
        lights=lights,
        ambient_up=tuple(float(c) for c in amb),
        ambient_down=tuple(float(c) * 0.6 for c in amb),
        sky_zenith=(0.0, 0.0, 0.0),
        sky_horizon=(0.0, 0.0, 0.0),
        exposure=float(rng.uniform(0.7, 1.3)),
        free_space=free,
        kind="indoor",
    )


# ===================================================================================== outdoor


def street_scene(seed: int | np.random.Generator, texture_size: int = 128, detail: float = 1.0) -> Scene:
    """A street along +z: road, sidewalks with curbs, facades with windows and doors, poles,
    trees, parked and driving box cars, and far buildings and hills 100-400 m away; sky above.
    Cameras stay on the road at 1-2.5 m height.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    b = SceneBuilder()
    ts = texture_size
    road_m = b.material("asphalt", rng, ts)
    walk_m = b.material(str(rng.choice(["tiles", "cobble", "stone"])), rng, ts)
    curb_m = b.material("granite", rng, ts // 2)
    grass_m = b.material(str(rng.choice(["foliage", "noise", "asphalt"])), rng, ts)
    facade_ms = [
        b.material(str(rng.choice(["bricks", "plaster", "stone", "tiles", "noise"])), rng, ts) for _ in range(4)
    ]
    glass_m = b.material("noise", rng, 32, tint=np.array([0.35, 0.4, 0.5]))
    door_m = b.material("planks", rng, 64)
    pole_m = b.material("granite", rng, 32, tint=np.array([0.5, 0.5, 0.5]))
    tree_m = b.material("foliage", rng, ts)
    bark_m = b.material("wood", rng, 64)
    car_ms = [b.material("noise", rng, 32) for _ in range(4)]
    tyre_m = b.material("asphalt", rng, 32, tint=np.array([0.3, 0.3, 0.3]))
    far_m = [b.material(str(rng.choice(["plaster", "stone", "noise"])), rng, ts // 2) for _ in range(2)]
    hill_m = b.material("foliage", rng, ts // 2, scale=20.0)
    frame_m = b.material("plaster", rng, 32) if detail >= 2 else -1

    road_w = rng.uniform(6.0, 12.0)
    walk_w = rng.uniform(2.0, 4.0)
    z_lo, z_hi = -80.0, 160.0
    L = z_hi - z_lo
    hr = road_w / 2
    b.quad(np.array([-hr, 0, z_lo]), np.array([0, 0, L]), np.array([road_w, 0, 0]), road_m)
    # lane markings
    mark_m = b.material("plaster", rng, 16, tint=np.array([1.0, 1.0, 0.9]))
    for z in np.arange(z_lo, z_hi, 6.0):
        b.quad(np.array([-0.06, -0.002, z]), np.array([0, 0, 3.0]), np.array([0.12, 0, 0]), mark_m)
    for side in (-1, 1):
        xw0 = side * hr
        # curb: 15 cm step
        b.quad(
            np.array([xw0, 0, z_lo]) if side > 0 else np.array([xw0, -0.15, z_lo]),
            np.array([0, -0.15, 0]) if side > 0 else np.array([0, 0.15, 0]),
            np.array([0, 0, L]),
            curb_m,
        )
        x_in, x_out = (xw0, xw0 + walk_w) if side > 0 else (xw0 - walk_w, xw0)
        b.quad(np.array([x_in, -0.15, z_lo]), np.array([0, 0, L]), np.array([x_out - x_in, 0, 0]), walk_m)
        # buildings along the street
        z = z_lo
        facade_x = xw0 + side * walk_w
        while z < z_hi:
            w = rng.uniform(6.0, 20.0)
            h = rng.uniform(5.0, 30.0)
            d = rng.uniform(8.0, 20.0)
            gap = rng.uniform(0.0, 4.0) if rng.uniform() < 0.3 else 0.0
            fm = int(rng.choice(facade_ms))
            cx = facade_x + side * d / 2
            b.box(
                (cx, -h / 2, z + w / 2), (d, h, w), fm, obstacle=False, faces="xXyzZ", tile=1.0 if detail >= 3 else None
            )
            # windows: dark glass panels standing slightly proud of the facade, with a door
            floors = int(h // 3.0)
            cols = int(w // 2.5)
            face_x = facade_x + side * -0.05
            for fl in range(1, floors):
                for c in range(cols):
                    if rng.uniform() < 0.1:
                        continue
                    wz_ = z + (c + 0.5) * w / cols
                    b.box(
                        (face_x, -(fl * 3.0 + 1.4), wz_),
                        (0.1, 1.4, 1.1),
                        glass_m,
                        obstacle=False,
                        faces="xX" + "yYzZ" * (detail >= 1),
                    )
                    if detail >= 2:  # frames and sills: the geometric clutter of real facades
                        fx_ = face_x - side * 0.08
                        for dy, size in ((-0.72, (0.25, 0.06, 1.3)), (0.72, (0.12, 0.06, 1.2))):
                            b.box((fx_, -(fl * 3.0 + 1.4) - dy, wz_), size, frame_m, obstacle=False)
                        for dz in (-0.6, 0.6):
                            b.box((fx_, -(fl * 3.0 + 1.4), wz_ + dz), (0.12, 1.5, 0.08), frame_m, obstacle=False)
            b.box((face_x, -1.1, z + w * rng.uniform(0.2, 0.8)), (0.1, 2.2, 1.2), door_m, obstacle=False)
            z += w + gap
        # poles, trees and parked cars on this side
        zp = z_lo + rng.uniform(0, 10)
        while zp < z_hi:
            px = xw0 + side * 0.5
            if rng.uniform() < 0.5:
                ph = rng.uniform(4.0, 8.0)
                b.cylinder((px, -0.15, zp), 0.08, ph, pole_m, segments=max(8, int(16 * detail)))
                b.box((px - side * 0.6, -0.15 - ph, zp), (1.2, 0.1, 0.25), pole_m, obstacle=False)
            else:
                th = rng.uniform(2.0, 4.0)
                b.cylinder((xw0 + side * walk_w * 0.5, -0.15, zp), 0.15, th, bark_m, segments=max(8, int(12 * detail)))
                r = rng.uniform(1.2, 2.5)
                b.sphere((xw0 + side * walk_w * 0.5, -0.15 - th - r * 0.7, zp), r, tree_m)
            zp += rng.uniform(8.0, 25.0)
        zc = z_lo + rng.uniform(0, 8)
        while zc < z_hi:
            if rng.uniform() < 0.6:
                _car(
                    b,
                    rng,
                    (xw0 - side * 1.1, zc),
                    float(rng.choice([0.0, np.pi])) + rng.normal(0, 0.03),
                    int(rng.choice(car_ms)),
                    tyre_m,
                    detail,
                )
            zc += rng.uniform(5.0, 9.0)
    for _ in range(int(rng.integers(0, 4))):  # cars in the lanes, away from the camera path
        zc = rng.uniform(z_lo, z_hi)
        if abs(zc) < 20:
            continue
        _car(
            b,
            rng,
            (rng.choice([-1, 1]) * hr * 0.45, zc),
            float(rng.normal(0, 0.05)),
            int(rng.choice(car_ms)),
            tyre_m,
            detail,
        )
    # ground beyond the buildings and far geometry
    G = 600.0
    b.quad(np.array([-G, 0.01, -G]), np.array([0, 0, 2 * G]), np.array([2 * G, 0, 0]), grass_m)
    for _ in range(int(rng.integers(6, 14))):
        ang = rng.uniform(-np.pi, np.pi)
        dist = rng.uniform(120.0, 400.0)
        h = rng.uniform(20.0, 120.0)
        w = rng.uniform(15.0, 60.0)
        b.box(
            (dist * np.sin(ang), -h / 2, dist * np.cos(ang) + 40.0),
            (w, h, w),
            int(rng.choice(far_m)),
            yaw=rng.uniform(0, np.pi),
            obstacle=False,
            faces="xXyzZ",
        )
    for _ in range(int(rng.integers(1, 4))):
        ang = rng.uniform(-np.pi, np.pi)
        r = rng.uniform(100.0, 250.0)
        dist = rng.uniform(350.0, 550.0)
        b.sphere((dist * np.sin(ang), r * 0.6, dist * np.cos(ang)), r, hill_m, obstacle=False)

    sun_el = rng.uniform(np.radians(15), np.radians(70))
    sun_az = rng.uniform(-np.pi, np.pi)
    sun = np.array([np.cos(sun_el) * np.sin(sun_az), -np.sin(sun_el), np.cos(sun_el) * np.cos(sun_az)])
    sun_col = _color_temperature(rng, (0.0, 0.5)) * rng.uniform(2.0, 4.0)
    sky_col = np.array([0.35, 0.55, 1.0]) * rng.uniform(0.5, 1.2)
    horizon = np.array([0.75, 0.8, 0.9]) * rng.uniform(0.7, 1.3)
    free = FreeSpace(
        bounds=(-hr + 0.8, hr - 0.8, -2.5, -1.0, -30.0, 60.0),
        obstacles=np.asarray(b.obstacles, np.float64).reshape(-1, 6),
    )
    return b.build(
        lights=[Light("directional", tuple(float(c) for c in sun), tuple(float(c) for c in sun_col))],
        ambient_up=tuple(float(c) for c in sky_col * 0.5),
        ambient_down=tuple(float(c) for c in horizon * 0.2),
        sky_zenith=tuple(float(c) for c in sky_col),
        sky_horizon=tuple(float(c) for c in horizon),
        exposure=float(rng.uniform(0.6, 1.0)),
        free_space=free,
        kind="outdoor",
    )


def _car(
    b: SceneBuilder,
    rng: np.random.Generator,
    xz: tuple[float, float],
    yaw: float,
    body_m: int,
    tyre_m: int,
    detail: float,
) -> None:
    """A car as boxes (body, cabin, windows) on four cylinder-like wheels."""
    x, z = xz
    R = yaw_matrix(yaw)
    at = _placer(x, z, R)
    ln, wd = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
    b.box(at(0, -0.65, 0), (wd, 0.7, ln), body_m, yaw)
    b.box(at(0, -1.25, -0.2), (wd * 0.9, 0.55, ln * 0.55), body_m, yaw, obstacle=False)
    for sx in (-1, 1):
        for sz in (-1, 1):
            c = at(sx * (wd / 2 - 0.05), -0.32, sz * (ln / 2 - 0.7))
            b.box(c, (0.2, 0.64, 0.64), tyre_m, yaw, obstacle=False)
