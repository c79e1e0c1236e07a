"""The Warp ray caster against float64 analytic intersections, texture/lighting references and
camera geometry: exact distances, cameras' project, photometric consistency between views."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fova_warp.cameras import Cube, Equirect, Mei, Pinhole
from fova_warp.data.render import WarpWorld, camera_rays, pixel_spread, render_rays, render_view
from fova_warp.data.rooms import indoor_scene
from fova_warp.data.scenes import FreeSpace, Light, Material, SceneBuilder
from fova_warp.data.street import street_scene
from fova_warp.data.synthetic import look_rotation, pose

# ------------------------------------------------------------------ helpers (float64 references)


def flat_material(rgb=(0.5, 0.5, 0.5), size: int = 4, scale: float = 1.0) -> Material:
    return Material(np.tile(np.asarray(rgb, np.float32), (size, size, 1)), scale)


def make_world(b: SceneBuilder, lights=(), ambient=(1.0, 1.0, 1.0), sky=(0.0, 0.0, 0.0)) -> WarpWorld:
    if not b.materials:
        b.materials.append(flat_material())
    if not b._v:  # the mesh needs a triangle: a tiny one far away
        b.quad(np.array([1e3, 1e3, 1e3]), np.array([1e-3, 0, 0]), np.array([0, 1e-3, 0]), 0)
    scene = b.build(
        lights=list(lights),
        ambient_up=ambient,
        ambient_down=ambient,
        sky_zenith=sky,
        sky_horizon=sky,
        exposure=1.0,
        free_space=FreeSpace((-1, 1, -1, 1, -1, 1)),
        kind="indoor",
    )
    return WarpWorld(scene)


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def ref_ray_sphere(o: np.ndarray, d: np.ndarray, c: np.ndarray, r: float) -> np.ndarray:
    """Nearest positive t of unit rays o + t d on the sphere, NaN on a miss (float64)."""
    oc = o - c
    b = (oc * d).sum(-1)
    disc = b * b - ((oc * oc).sum(-1) - r * r)
    sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
    t0, t1 = -b - sq, -b + sq
    return np.where(t0 > 0, t0, np.where(t1 > 0, t1, np.nan))


def ref_ray_box(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Nearest positive t on an axis-aligned box's surface (slab method, float64), NaN on a miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), -1)
    tmax = np.nanmin(np.maximum(t1, t2), -1)
    hit = tmax >= np.maximum(tmin, 0)
    t = np.where(tmin > 0, tmin, tmax)  # from inside the box: the exit
    return np.where(hit & (t > 0), t, np.nan)


# ------------------------------------------------------------------ exact distances


def test_sphere_distance_matches_analytic_float64_from_outside_and_inside(rng):
    c, r = np.array([0.3, -0.2, 5.0]), 1.7
    b = SceneBuilder()
    b.materials.append(flat_material())
    b.sphere(c, r, 0)
    world = make_world(b)
    n = 4000
    # outside: origins around, rays aimed near the sphere (some miss); inside: any direction
    o_out = c + unit(rng.normal(size=(n, 3))) * rng.uniform(2.5, 30.0, (n, 1))
    d_out = unit(c + rng.normal(size=(n, 3)) * r * 0.8 - o_out)
    o_in = c + unit(rng.normal(size=(n, 3))) * rng.uniform(0.0, r * 0.99, (n, 1))
    d_in = unit(rng.normal(size=(n, 3)))
    o, d = np.concatenate([o_out, o_in]).astype(np.float32), np.concatenate([d_out, d_in]).astype(np.float32)
    hits = render_rays(world, torch.from_numpy(o), torch.from_numpy(d), shade=False)
    ref = ref_ray_sphere(o.astype(np.float64), d.astype(np.float64), c, r)
    got = hits.distance.numpy().astype(np.float64)
    assert np.array_equal(np.isfinite(ref), hits.valid.numpy())
    assert np.isfinite(ref).sum() > n  # plenty of hits in both halves
    ok = np.isfinite(ref)
    np.testing.assert_allclose(got[ok], ref[ok], rtol=1e-5)
    # normals are the radial direction, turned towards the ray
    p = o[ok] + d[ok] * ref[ok][:, None]
    nrm = unit(p - c) * -np.sign(((p - c) * d[ok]).sum(-1, keepdims=True))
    np.testing.assert_allclose(hits.normal.numpy()[ok], nrm, atol=2e-4)


@pytest.mark.parametrize("inside", [False, True], ids=["outside", "inside-room"])
def test_box_distance_matches_analytic_slabs(rng, inside):
    lo, hi = np.array([-1.5, -2.0, 3.0]), np.array([2.0, 0.5, 7.5])
    b = SceneBuilder()
    b.materials.append(flat_material())
    b.box((lo + hi) / 2, hi - lo, 0, inward=inside)
    world = make_world(b)
    n = 5000
    if inside:
        o = lo + (hi - lo) * rng.uniform(0.05, 0.95, (n, 3))
        d = unit(rng.normal(size=(n, 3)))
    else:
        o = (lo + hi) / 2 + unit(rng.normal(size=(n, 3))) * rng.uniform(6.0, 20.0, (n, 1))
        d = unit(lo + (hi - lo) * rng.uniform(-0.2, 1.2, (n, 3)) - o)
    o32, d32 = o.astype(np.float32), d.astype(np.float32)
    hits = render_rays(world, torch.from_numpy(o32), torch.from_numpy(d32), shade=False)
    ref = ref_ray_box(o32.astype(np.float64), d32.astype(np.float64), lo, hi)
    got = hits.distance.numpy().astype(np.float64)
    # rays grazing an edge to within float32 rounding may go either way: leave them out
    p = o32 + d32 * np.nan_to_num(ref)[:, None]
    edge = (np.sort(np.minimum(np.abs(p - lo), np.abs(p - hi)), -1)[:, 1] < 1e-4) & np.isfinite(ref)
    keep = ~edge
    assert np.array_equal(np.isfinite(ref)[keep], hits.valid.numpy()[keep])
    ok = np.isfinite(ref) & keep
    assert ok.sum() > n // 3
    np.testing.assert_allclose(got[ok], ref[ok], rtol=1e-5)


def test_nearest_of_mesh_and_sphere_wins_and_zero_rays_are_skipped():
    b = SceneBuilder()
    b.materials.append(flat_material())
    b.box((0, 0, 10), (4, 10, 0.2), 0)  # a wall at z = 9.9
    b.sphere((0, 0, 5), 1.0, 0)
    world = make_world(b)
    o = torch.zeros(3)
    d = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.3, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # 2nd passes the ball
    d[1] /= d[1].norm()
    hits = render_rays(world, o, d, shade=False)
    expect_wall = 9.9 / float(d[1, 2])
    assert float(hits.distance[0]) == pytest.approx(4.0, rel=1e-6)
    assert float(hits.distance[1]) == pytest.approx(expect_wall, rel=1e-6)
    assert hits.valid.tolist() == [True, True, False, False]
    assert torch.isnan(hits.distance[2:]).all() and (hits.material[2:] == -1).all()


# ------------------------------------------------------------------ texture and lighting references


def ref_bilinear_wrap(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(T, T, 3) texture at normalised (u, v) (tiles repeat), texel centres at (i + 0.5) / T."""
    t = tex.shape[0]
    x, y = uv[:, 0] * t - 0.5, uv[:, 1] * t - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    ax, ay = (x - x0)[:, None], (y - y0)[:, None]

    def at(i, j):
        return tex[j % t, i % t]

    return (at(x0, y0) * (1 - ax) + at(x0 + 1, y0) * ax) * (1 - ay) + (
        at(x0, y0 + 1) * (1 - ax) + at(x0 + 1, y0 + 1) * ax
    ) * ay


def test_texture_lookup_matches_bilinear_wrap_reference(rng):
    tex = rng.uniform(0.0, 1.0, (16, 16, 3)).astype(np.float32)
    scale = 0.8  # metres per repeat
    b = SceneBuilder()
    b.materials.append(Material(tex, scale))
    # floor quad z in [0, 4], x in [0, 4] at y = 1, texture coordinates = metres along a and b
    b.quad(np.array([0.0, 1.0, 0.0]), np.array([4.0, 0, 0]), np.array([0, 0, 4.0]), 0)
    world = make_world(b, ambient=(1.0, 1.0, 1.0))
    n = 500
    target = np.stack([rng.uniform(0.1, 3.9, n), np.ones(n), rng.uniform(0.1, 3.9, n)], 1)
    o = np.array([2.0, -1.0, 2.0])
    d = unit(target - o).astype(np.float32)
    hits = render_rays(world, torch.from_numpy(o.astype(np.float32)), torch.from_numpy(d))
    p = o + d.astype(np.float64) * hits.distance.numpy()[:, None].astype(np.float64)
    uv = np.stack([p[:, 0], p[:, 2]], 1) / scale
    np.testing.assert_allclose(hits.color.numpy(), ref_bilinear_wrap(tex, uv), atol=2e-4)


def test_mip_level_follows_pixel_footprint(rng):
    """With a footprint of 2^k texels the lookup equals the k-th box-filtered level."""
    tex = rng.uniform(0.0, 1.0, (32, 32, 3)).astype(np.float32)
    b = SceneBuilder()
    b.materials.append(Material(tex, 1.0))
    b.quad(np.array([-5.0, 1.0, -5.0]), np.array([10.0, 0, 0]), np.array([0, 0, 10.0]), 0)
    world = make_world(b)
    o = torch.tensor([0.3, 0.0, 0.2])
    d = torch.tensor([[0.0, 1.0, 0.0]])  # straight down: distance 1, cos 1
    for level in (1, 2, 3):
        texels = 2.0**level
        spread = torch.tensor([texels / 32.0])  # footprint in metres = distance * spread
        hits = render_rays(world, o, d, spread=spread)
        lvl = tex.astype(np.float64)
        for _ in range(level):
            lvl = 0.25 * (lvl[0::2, 0::2] + lvl[1::2, 0::2] + lvl[0::2, 1::2] + lvl[1::2, 1::2])
        ref = ref_bilinear_wrap(lvl, np.array([[0.3, 0.2]]))
        np.testing.assert_allclose(hits.color.numpy(), ref, atol=2e-4)


def test_lambert_lighting_and_hard_shadow_match_reference():
    rgb = np.array([0.6, 0.4, 0.2])
    b = SceneBuilder()
    b.materials.append(flat_material(rgb))
    b.quad(np.array([-10.0, 0.0, -10.0]), np.array([0, 0, 20.0]), np.array([20.0, 0, 0]), 0)  # ground y = 0
    b.box((3.0, -1.0, 0.0), (1.0, 0.2, 1.0), 0)  # a slab hovering over x = 3
    sun = unit(np.array([0.0, -1.0, 0.5]))  # towards the light: up and forward
    world = make_world(b, lights=[Light("directional", tuple(sun), (2.0, 2.0, 2.0))], ambient=(0.1, 0.2, 0.3))
    o = torch.tensor([0.0, -2.0, -0.5])
    pts = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, -0.5]])  # lit; under the slab (sun from +z, above)
    d = torch.from_numpy(unit(pts - o.numpy().astype(np.float64)).astype(np.float32))
    hits = render_rays(world, o, d)
    ambient = rgb * np.array([0.1, 0.2, 0.3])  # normal is up: the "up" ambient only
    lit = ambient + rgb * 2.0 * sun[1] * -1.0  # n = (0, -1, 0), n.l = -sun_y
    np.testing.assert_allclose(hits.color.numpy()[0], lit, rtol=1e-5)
    np.testing.assert_allclose(hits.color.numpy()[1], ambient, rtol=1e-5)


def test_pixel_spread_is_the_angular_pixel_size_of_a_pinhole():
    cam = Pinhole(50.0, 50.0, 31.5, 23.5, 64, 48)
    _, d, _ = camera_rays(cam, torch.eye(4, dtype=torch.float64))
    s = pixel_spread(d)
    # at the image centre, neighbouring rays are 1/f apart
    assert float(s[24, 32]) == pytest.approx(1.0 / 50.0, rel=1e-3)
    assert s.shape == (48, 64) and bool((s > 0).all())


# ------------------------------------------------------------------ cameras


def geometry_world() -> WarpWorld:
    """A closed textured room with a few objects: every ray hits something."""
    return WarpWorld(indoor_scene(7, texture_size=32))


def test_render_view_distance_is_the_exact_hit_of_each_pixel_ray():
    world = geometry_world()
    cam = Pinhole(40.0, 40.0, 23.5, 17.5, 48, 36)
    fs = world.scene.free_space.bounds
    T = torch.from_numpy(pose(look_rotation(np.array([0.3, 0.1, 1.0])), np.array([fs[0] + 0.5, -1.5, fs[4] + 0.5])))
    view = render_view(world, cam, T, supersample=2)
    origin, dirs, ok = camera_rays(cam, T)
    ref = render_rays(world, origin, dirs, shade=False).distance
    assert torch.equal(view.distance[0], ref)
    assert view.image.shape == (3, 36, 48) and view.valid.all()
    assert float(view.image.min()) >= 0.0 and float(view.image.max()) <= 1.0


@pytest.mark.parametrize("target", ["erp", "cube", "fisheye"])
def test_pinhole_and_wide_renders_agree_with_camera_projection(target):
    """A surface point seen by a pinhole pixel appears in an ERP / cube / fisheye render elsewhere
    where that camera's `project` says, at the distance the render reports there."""
    world = geometry_world()
    fs = world.scene.free_space.bounds
    c0 = np.array([(fs[0] + fs[1]) / 2, -1.4, (fs[4] + fs[5]) / 2])
    pin = Pinhole(30.0, 30.0, 19.5, 14.5, 40, 30)
    T_pin = pose(look_rotation(np.array([0.6, 0.2, 0.8])), c0)
    cam = {
        "erp": Equirect(512, 256),
        "cube": Cube(128),
        "fisheye": Mei(120.0, 120.0, 127.5, 127.5, 256, 256, xi=2.2, k1=0.017, k2=1.65, max_angle=math.radians(95)),
    }[target]
    T_wide = pose(look_rotation(np.array([-0.3, 0.0, 1.0])), c0 + np.array([0.2, -0.1, 0.15]))
    o, d, ok = camera_rays(pin, torch.from_numpy(T_pin))
    hits = render_rays(world, o, d, shade=False)
    X = (o.double() + d.double() * hits.distance[..., None].double())[ok & hits.valid]  # (N, 3) world
    Tw = torch.from_numpy(T_wide)
    local = (X - Tw[:3, 3]) @ Tw[:3, :3]
    pix, dist, valid = cam.project(local)
    assert float(valid.double().mean()) > 0.5
    view = render_view(world, cam, Tw)
    w = cam.width
    ab = pix[valid][:, -2:]  # (a, b) on a cube face, else the image's normalised (u, v)
    col = ((ab[:, 0] + 1) * w / 2 - 0.5).round().long().clamp(0, w - 1)
    row = ((ab[:, 1] + 1) * cam.height / 2 - 0.5).round().long().clamp(0, cam.height - 1)
    dmap = view.distance[:, 0] if target == "cube" else view.distance
    face = pix[valid][:, 0].long() if target == "cube" else torch.zeros_like(col)
    got = dmap[face, row, col].double()
    # the nearest pixel centre's distance differs by about a footprint, except at depth edges
    # and where the wide camera sees an occluder in front
    rel = (got - dist[valid]).abs() / dist[valid]
    assert float(rel.median()) < 0.01
    assert float((rel < 0.05).double().mean()) > 0.9


def test_photometric_consistency_of_a_rendered_pair():
    """Warping the source into the reference with the rendered distance reproduces the reference
    colours where the source sees the same surface (Lambertian shading is view independent)."""
    world = geometry_world()
    fs = world.scene.free_space.bounds
    c0 = np.array([(fs[0] + fs[1]) / 2, -1.5, (fs[4] + fs[5]) / 2])
    cam = Pinhole(60.0, 60.0, 47.5, 35.5, 96, 72)
    T0 = pose(look_rotation(np.array([0.2, 0.15, 1.0])), c0)
    focus = c0 + T0[:3, 2] * 2.0
    c1 = c0 + np.array([0.35, -0.05, 0.1])
    T1 = pose(look_rotation(focus - c1), c1)
    ref = render_view(world, cam, torch.from_numpy(T0), supersample=2)
    src = render_view(world, cam, torch.from_numpy(T1), supersample=2)
    o, d, ok = camera_rays(cam, torch.from_numpy(T0))
    X = o.double() + d.double() * ref.distance[0, ..., None].double()  # (H, W, 3)
    Ts = torch.from_numpy(T1)
    local = (X - Ts[:3, 3]) @ Ts[:3, :3]
    pix, dist, valid = cam.project(local.reshape(-1, 3))
    grid = pix.reshape(1, 72, 96, 2).float()
    sampled = torch.nn.functional.grid_sample(src.image[None], grid, align_corners=False, mode="bilinear")[0]
    src_dist = torch.nn.functional.grid_sample(src.distance[None], grid, align_corners=False, mode="nearest")[0, 0]
    inside = valid.reshape(72, 96) & (pix.reshape(72, 96, 2).abs() < 1 - 2.0 / 72).all(-1)
    visible = inside & ((src_dist.double() - dist.reshape(72, 96)).abs() < 0.01 * dist.reshape(72, 96))
    assert float(visible.double().mean()) > 0.5
    err = (sampled - ref.image).abs().amax(0)[visible]
    assert float(err.median()) < 0.02
    assert float(torch.quantile(err, 0.9)) < 0.08
    # and the check has teeth: the same comparison against a source rendered elsewhere fails
    other = render_view(world, cam, torch.from_numpy(pose(T1[:3, :3], c1 + np.array([0.3, 0, 0]))), supersample=2)
    wrong = torch.nn.functional.grid_sample(other.image[None], grid, align_corners=False)[0]
    assert float((wrong - ref.image).abs().amax(0)[visible].median()) > 2 * float(err.median())


def test_fisheye_render_is_dark_and_unknown_outside_the_field_of_view():
    world = geometry_world()
    cam = Mei(18.0, 18.0, 15.5, 15.5, 32, 32, xi=2.2, k1=0.017, k2=1.65, max_angle=math.radians(95))
    fs = world.scene.free_space.bounds
    T = torch.from_numpy(pose(np.eye(3), np.array([(fs[0] + fs[1]) / 2, -1.5, (fs[4] + fs[5]) / 2])))
    view = render_view(world, cam, T, supersample=2)
    _, ok = cam.unproject(cam.pixel_grid())
    assert (~ok).any() and ok.any()
    assert torch.isnan(view.distance[0][~ok]).all() and (view.image[:, ~ok] == 0).all()
    assert torch.isfinite(view.distance[0][ok]).all()


def test_worlds_are_deterministic_from_the_seed():
    a, b, c = indoor_scene(11, texture_size=16), indoor_scene(11, texture_size=16), indoor_scene(12, texture_size=16)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.materials[0].texture, b.materials[0].texture)
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)
    s1, s2 = street_scene(3, texture_size=16), street_scene(3, texture_size=16)
    assert np.array_equal(s1.vertices, s2.vertices) and np.array_equal(s1.spheres, s2.spheres)
    # metres: rooms 3-12 m, the street reaches far geometry 100+ m away
    ext = a.vertices.max(0) - a.vertices.min(0)
    assert 3.0 <= min(ext[0], ext[2]) and max(ext[0], ext[2]) < 30.0
    assert np.abs(s1.vertices[:, [0, 2]]).max() > 100.0
