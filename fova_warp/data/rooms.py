"""Indoor worlds: a main room with doorways into neighbouring rooms, furniture, pictures,
windows and ceiling lights (`indoor_scene`), built with `fova_warp.data.scenes.SceneBuilder`.
"""

from __future__ import annotations

import numpy as np

from fova_warp.data.scenes import UP, FreeSpace, Light, Scene, SceneBuilder, color_temperature, placer, yaw_matrix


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
        at = placer(x, z, R)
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
        col = color_temperature(rng) * power / n_lights
        lights.append(Light("point", (float(lx), float(-hgt + 0.3), float(lz)), tuple(float(c) for c in col)))
    amb = color_temperature(rng) * rng.uniform(0.15, 0.35)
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
