"""Outdoor worlds: a street with facades, poles, trees, cars and far geometry under a sky
(`street_scene`), built with `fova_warp.data.scenes.SceneBuilder`.
"""

from __future__ import annotations

import numpy as np

from fova_warp.data.scenes import FreeSpace, Light, Scene, SceneBuilder, color_temperature, placer, yaw_matrix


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
    sun_col = color_temperature(rng, (0.0, 0.5)) * rng.uniform(2.0, 4.0)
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
    at = placer(x, z, R)
    ln, wd = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
    b.box(at(0, -0.65, 0), (wd, 0.7, ln), body_m, yaw)
    b.box(at(0, -1.25, -0.2), (wd * 0.9, 0.55, ln * 0.55), body_m, yaw, obstacle=False)
    for sx in (-1, 1):
        for sz in (-1, 1):
            c = at(sx * (wd / 2 - 0.05), -0.32, sz * (ln / 2 - 0.7))
            b.box(c, (0.2, 0.64, 0.64), tyre_m, yaw, obstacle=False)
