"""What a procedural world is and how one is assembled: `Scene`, `FreeSpace`, `SceneBuilder`.

The worlds themselves (metres, deterministic from a seed) are `fova_warp.data.rooms.indoor_scene`
and `fova_warp.data.street.street_scene`. World frame: x right, y down, z forward (OpenCV-like,
so an identity camera pose is an upright camera looking along +z); the ground is the plane
y = 0 and heights are -y. A `Scene` is plain numpy (triangles with per-corner texture
coordinates in metres and shading normals, analytic spheres, materials with procedural
textures, lights, ambient and sky) plus a `FreeSpace` that says where a camera may stand.
`fova_warp.data.render` turns it into Warp arrays.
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


def placer(x: float, z: float, R: np.ndarray):
    """Local offset (dx, dy, dz) of an object at floor point (x, 0, z) with rotation R -> world point."""
    origin = np.array([x, 0.0, z])
    return lambda dx, dy, dz: origin + R @ np.array([dx, dy, dz])


def color_temperature(rng: np.random.Generator, warm: tuple[float, float] = (-0.3, 0.3)) -> np.ndarray:
    """A light colour between cool blue-white and warm orange-white, unit luminance-ish."""
    w = rng.uniform(*warm)
    c = np.array([1.0 + 0.45 * w, 1.0 + 0.05 * w, 1.0 - 0.55 * w])
    return c / (0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2])
