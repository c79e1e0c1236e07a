"""warp_image, ERA rotations and the canonical warps against float64 numpy references."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from factories import random_rotations_np as random_rotations
from test_sampling import FACE_AXES, ref_sample_cube, ref_sample_erp

from fova_warp.cameras import Cube, Equirect, KannalaBrandt, Mei, Pinhole, Sphere
from fova_warp.ops import warping as ops
from fova_warp.ops.sampling import sample_cube
from fova_warp.ops.warping import era_rotations, warp_from_canonical, warp_image, warp_to_canonical

# ------------------------------------------------------------------ float64 numpy references


def centres(n: int) -> np.ndarray:
    return (2 * np.arange(n) + 1) / n - 1


def ref_pinhole_unproject(k: tuple, uv: np.ndarray) -> np.ndarray:
    fx, fy, cx, cy, w, h = k
    x = (uv[..., 0] - ((2 * cx + 1) / w - 1)) / (2 * fx / w)
    y = (uv[..., 1] - ((2 * cy + 1) / h - 1)) / (2 * fy / h)
    d = np.stack([x, y, np.ones_like(x)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def ref_pinhole_project(k: tuple, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    fx, fy, cx, cy, w, h = k
    with np.errstate(divide="ignore", invalid="ignore"):
        u = 2 * fx / w * p[..., 0] / p[..., 2] + (2 * cx + 1) / w - 1
        v = 2 * fy / h * p[..., 1] / p[..., 2] + (2 * cy + 1) / h - 1
    ok = (p[..., 2] > 0) & (np.abs(u) <= 1) & (np.abs(v) <= 1)
    return np.stack([u, v], axis=-1), ok


def ref_erp_unproject(uv: np.ndarray) -> np.ndarray:
    lon, theta = uv[..., 0] * np.pi, (uv[..., 1] + 1) / 2 * np.pi
    return np.stack([np.sin(theta) * np.sin(lon), -np.cos(theta), np.sin(theta) * np.cos(lon)], axis=-1)


def ref_erp_project(p: np.ndarray) -> np.ndarray:
    d = p / np.linalg.norm(p, axis=-1, keepdims=True)
    return np.stack([np.arctan2(d[..., 0], d[..., 2]) / np.pi, 2 * np.arccos(-d[..., 1]) / np.pi - 1], axis=-1)


def ref_bilinear_border(img: np.ndarray, uv: np.ndarray, mode: str) -> np.ndarray:
    """img (C, H, W), uv (N, 2) -> (C, N), taps past the border clamped to it."""
    _, h, w = img.shape
    if mode == "nearest":
        x = np.clip(np.floor((uv[:, 0] + 1) / 2 * w).astype(int), 0, w - 1)
        y = np.clip(np.floor((uv[:, 1] + 1) / 2 * h).astype(int), 0, h - 1)
        return img[:, y, x]
    px, py = (uv[:, 0] + 1) / 2 * w - 0.5, (uv[:, 1] + 1) / 2 * h - 0.5
    x0, y0 = np.floor(px).astype(int), np.floor(py).astype(int)
    fx, fy = px - x0, py - y0

    def tap(x, y):
        return img[:, np.clip(y, 0, h - 1), np.clip(x, 0, w - 1)]

    return (
        (1 - fx) * (1 - fy) * tap(x0, y0)
        + fx * (1 - fy) * tap(x0 + 1, y0)
        + (1 - fx) * fy * tap(x0, y0 + 1)
        + fx * fy * tap(x0 + 1, y0 + 1)
    )


def ref_cube_rays(w: int) -> np.ndarray:
    """(6, W, W, 3) unit directions of the cube's texel centres."""
    a, b = np.meshgrid(centres(w), centres(w), indexing="xy")
    p = a[None, ..., None] * FACE_AXES[:, None, None, 0] + b[None, ..., None] * FACE_AXES[:, None, None, 1]
    p = p + FACE_AXES[:, None, None, 2]
    return p / np.linalg.norm(p, axis=-1, keepdims=True)


def ref_rays(cam: tuple) -> np.ndarray:
    """Destination rays: ("pinhole", k) -> (H, W, 3); ("erp", w, h) -> (H, W, 3); ("cube", w) -> (6, W, W, 3)."""
    if cam[0] == "cube":
        return ref_cube_rays(cam[1])
    if cam[0] == "erp":
        u, v = np.meshgrid(centres(cam[1]), centres(cam[2]), indexing="xy")
        return ref_erp_unproject(np.stack([u, v], axis=-1))
    k = cam[1]
    u, v = np.meshgrid(centres(k[4]), centres(k[5]), indexing="xy")
    return ref_pinhole_unproject(k, np.stack([u, v], axis=-1))


def ref_warp(img: np.ndarray, src: tuple, dst: tuple, rot: np.ndarray, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """One sample: img (C, H, W) or (6, C, W, W) -> (warped (C, ...dst), valid (...dst))."""
    rays = ref_rays(dst)
    lead = rays.shape[:-1]
    p = rays.reshape(-1, 3) @ rot.T
    if src[0] == "cube":
        out, ok = ref_sample_cube(img, p, mode), np.ones(len(p), bool)
    elif src[0] == "erp":
        out, ok = ref_sample_erp(img, ref_erp_project(p), mode), np.ones(len(p), bool)
    else:
        uv, ok = ref_pinhole_project(src[1], p)
        out = ref_bilinear_border(img, np.where(ok[:, None], uv, 0.0), mode)
    out = np.where(ok[None], out, np.nan)
    c = out.shape[0]
    out = out.reshape(c, *lead)
    if dst[0] == "cube":
        out = out.transpose(1, 0, 2, 3)
    return out, ok.reshape(lead)


def to_camera(desc: tuple):
    if desc[0] == "cube":
        return Cube(desc[1])
    if desc[0] == "erp":
        return Equirect(desc[1], desc[2])
    return Pinhole(*desc[1])


def smooth_of_direction(d: np.ndarray) -> np.ndarray:
    """(..., 3) unit directions -> (3, ...) a smooth colourful function on the sphere."""
    return np.stack(
        [
            0.5 + 0.4 * np.sin(2 * d[..., 0] + d[..., 1]),
            0.5 + 0.4 * d[..., 1] * d[..., 2],
            0.5 + 0.4 * np.cos(3 * d[..., 2]),
        ]
    )


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(1.0 / np.mean((a - b) ** 2)))


PIN = ("pinhole", (9.0, 8.0, 7.3, 5.6, 16, 12))
PIN_WIDE = ("pinhole", (4.0, 4.0, 7.5, 5.5, 16, 12))
ERP = ("erp", 16, 8)


# ------------------------------------------------------------------------------- warp_image


CASES = [(PIN, ERP), (ERP, PIN), (ERP, ERP), (PIN_WIDE, PIN)]
CUBE_CASES = [(ERP, ("cube", 5)), (("cube", 5), ERP), (("cube", 4), PIN), (("cube", 4), ("cube", 3))]


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
@pytest.mark.parametrize("src,dst", CASES + CUBE_CASES, ids=lambda c: c[0])
def test_warp_image_matches_float64_reference(rng, src, dst, mode):
    b = 2
    shape = (b, 6, 2, src[1], src[1]) if src[0] == "cube" else (b, 2, *ref_rays(src).shape[:2])
    img = rng.normal(size=shape)
    rot = random_rotations(rng, b)
    rot[0] = np.eye(3)
    got, valid = warp_image(torch.from_numpy(img), to_camera(src), to_camera(dst), torch.from_numpy(rot), mode)
    for i in range(b):
        want, want_valid = ref_warp(img[i], src, dst, rot[i], mode)
        np.testing.assert_array_equal(valid[i].numpy(), want_valid)
        np.testing.assert_allclose(got[i].numpy(), want, atol=1e-10)
    assert np.isnan(got.numpy()).sum() == (~valid.numpy()).sum() * img.shape[-3]


def test_warp_image_float32_agrees_with_float64(rng):
    img = rng.uniform(size=(1, 3, 8, 16))
    rot = torch.from_numpy(random_rotations(rng, 1))
    w64, v64 = warp_image(torch.from_numpy(img), Equirect(16, 8), Pinhole(*PIN[1]), rot)
    w32, v32 = warp_image(torch.from_numpy(img).float(), Equirect(16, 8), Pinhole(*PIN[1]), rot.float())
    assert w32.dtype == torch.float32 and (v32 == v64).all()
    torch.testing.assert_close(w32.double(), w64, atol=1e-5, rtol=0)
    w16, _ = warp_image(torch.from_numpy(img).half(), Equirect(16, 8), Pinhole(*PIN[1]), rot.float())
    assert w16.dtype == torch.float16
    torch.testing.assert_close(w16.double(), w64, atol=2e-3, rtol=0)
    w16, _ = warp_image(torch.from_numpy(img).half(), Equirect(16, 8), Pinhole(*PIN[1]))  # no rotation
    assert w16.dtype == torch.float16


def test_warp_image_per_sample_intrinsics_equal_separate_calls(rng):
    cams = [Pinhole(9, 8, 7.3, 5.6, 16, 12), Pinhole(5, 6, 8.0, 5.0, 16, 12), Pinhole(12, 12, 6.5, 6.0, 16, 12)]
    img = torch.from_numpy(rng.normal(size=(3, 2, 12, 16)))
    rot = torch.from_numpy(random_rotations(rng, 3))
    got, valid = warp_image(img, cams, Equirect(16, 8), rot)
    for i, cam in enumerate(cams):
        one, one_valid = warp_image(img[i : i + 1], cam, Equirect(16, 8), rot[i : i + 1])
        torch.testing.assert_close(got[i : i + 1], one, equal_nan=True)
        assert (valid[i : i + 1] == one_valid).all()
    # and back: a list as the destination
    back, _ = warp_image(torch.nan_to_num(got), Equirect(16, 8), cams, rot.transpose(1, 2))
    assert back.shape == (3, 2, 12, 16)


def test_outside_the_source_field_of_view_is_nan_and_invalid(rng):
    # a forward pinhole seen from an ERP: only rays with z > 0 that land inside the image are valid
    k = PIN[1]
    img = torch.from_numpy(rng.uniform(size=(1, 3, 12, 16)))
    got, valid = warp_image(img, Pinhole(*k), Equirect(32, 16))
    rays = ref_rays(("erp", 32, 16))
    _, want = ref_pinhole_project(k, rays)
    np.testing.assert_array_equal(valid[0].numpy(), want)
    assert 0.02 < want.mean() < 0.5  # both kinds of pixel are there
    assert torch.isnan(got[0][:, ~valid[0]]).all() and torch.isfinite(got[0][:, valid[0]]).all()
    # rays behind the camera never wrap around to the front
    assert not valid[0][:, :8].any() and not valid[0][:, -8:].any()


def test_warp_gradcheck_float64_tiny(rng):
    img = torch.from_numpy(rng.normal(size=(2, 2, 4, 8))).requires_grad_(True)
    rot = torch.from_numpy(random_rotations(rng, 2))
    pin = Pinhole(2.0, 2.0, 2.5, 1.5, 6, 4)
    assert torch.autograd.gradcheck(lambda t: warp_image(t, Equirect(8, 4), pin, rot)[0], (img,))
    img2 = torch.from_numpy(rng.normal(size=(2, 1, 4, 6))).requires_grad_(True)
    # outside the pinhole's view the output is NaN with no dependence on the image
    assert torch.autograd.gradcheck(
        lambda t: torch.nan_to_num(warp_image(t, pin, Equirect(8, 4), rot, "nearest")[0]), (img2,)
    )


def test_warp_gradcheck_float64_tiny_cube_source(rng):
    cube = torch.from_numpy(rng.normal(size=(1, 6, 1, 3, 3))).requires_grad_(True)
    rot = torch.from_numpy(random_rotations(rng, 1))
    assert torch.autograd.gradcheck(lambda t: warp_image(t, Cube(3), Equirect(8, 4), rot)[0], (cube,))


def test_warp_custom_op_passes_torch_library_opcheck(rng):
    src, dst = Equirect(8, 4), Pinhole(2.0, 2.0, 2.5, 1.5, 6, 4)
    img = torch.from_numpy(rng.normal(size=(1, 2, 4, 8))).requires_grad_(True)
    prm = (src.params(torch.float64)[None], dst.params(torch.float64)[None])
    rot = torch.from_numpy(random_rotations(rng, 1))
    torch.library.opcheck(ops._warp_image, (img, *prm, rot, src.model_id, dst.model_id, 4, 6, 0))


# -------------------------------------------------------------------------------- round trips


def _smooth_erp(w: int, h: int) -> np.ndarray:
    return smooth_of_direction(ref_rays(("erp", w, h)))


def test_sampling_a_cube_warped_from_a_smooth_erp_recovers_the_function(rng):
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    errs = []
    for w in (8, 16, 32):
        erp = torch.from_numpy(_smooth_erp(16 * w, 8 * w))[None]
        cube, _ = warp_image(erp, Equirect(16 * w, 8 * w), Cube(w))
        got = sample_cube(cube, torch.from_numpy(d)[None]).numpy()[0]
        errs.append(np.abs(got - smooth_of_direction(d)).max())
    print("ERP -> cube -> sample max error for W = 8, 16, 32:", errs)
    assert errs[0] < 0.1 and errs[1] < 0.6 * errs[0] and errs[2] < 0.6 * errs[1]


def test_erp_to_cube_to_erp_reproduces_the_image():
    erp = torch.from_numpy(_smooth_erp(128, 64))[None]
    cube, cube_valid = warp_image(erp, Equirect(128, 64), Cube(48))
    back, valid = warp_image(cube, Cube(48), Equirect(128, 64))
    assert cube_valid.all() and valid.all()
    value = psnr(back.numpy(), erp.numpy())
    print(f"ERP 64x128 -> cube 6x48x48 -> ERP PSNR {value:.1f} dB")
    assert value > 40


def test_pinhole_to_erp_to_pinhole_reproduces_the_image_where_defined(rng):
    k = (40.0, 40.0, 31.5, 23.5, 64, 48)
    img = smooth_of_direction(ref_rays(("pinhole", k)))[None]
    rot = torch.from_numpy(random_rotations(rng, 1))
    erp, erp_valid = warp_image(torch.from_numpy(img), Pinhole(*k), Equirect(512, 256), rot)
    back, valid = warp_image(erp, Equirect(512, 256), Pinhole(*k), rot.transpose(1, 2))
    v = valid[0].numpy() & np.isfinite(back[0].numpy()).all(axis=0)
    assert v.mean() > 0.9  # only the outermost ring, whose ERP taps straddle the image border, is lost
    value = psnr(back[0].numpy()[:, v], img[0][:, v])
    print(f"pinhole 48x64 -> ERP 256x512 -> pinhole PSNR {value:.1f} dB over {v.mean():.1%} of pixels")
    assert value > 35


def test_erp_seam_at_180_degrees_shows_no_discontinuity():
    # a pinhole looking backwards sees the ERP's +-180 degree meridian down its middle column
    w, h = 64, 32
    erp = torch.from_numpy(_smooth_erp(w, h))[None]
    k = (12.0, 12.0, 15.5, 11.5, 32, 24)
    back = torch.tensor([[[-1.0, 0, 0], [0, 1, 0], [0, 0, -1]]], dtype=torch.float64)  # yaw 180
    got, valid = warp_image(erp, Equirect(w, h), Pinhole(*k), back)
    assert valid.all()
    truth = smooth_of_direction(ref_rays(("pinhole", k)) @ back[0].numpy().T)
    err = np.abs(got[0].numpy() - truth).max(axis=(0, 1))  # per column
    print("max error next to the seam", err[14:18].max(), "elsewhere", np.delete(err, range(14, 18)).max())
    assert err[14:18].max() < 1.5 * np.delete(err, range(14, 18)).max() and err.max() < 0.05
    # adjacent columns across the seam differ no more than adjacent columns elsewhere
    jump = np.abs(np.diff(got[0].numpy(), axis=2)).max(axis=(0, 1))
    assert jump[15] < 1.5 * np.delete(jump, 15).max()


def test_rotation_keeps_distances_copied_not_rescaled(rng):
    # ranges of a plane z = 2 seen by a pinhole; a rotated ERP of them is the same scene's ranges
    k = (8.0, 8.0, 15.5, 11.5, 32, 24)
    rays = ref_rays(("pinhole", k))
    dist = (2.0 / rays[..., 2])[None, None]
    rot = random_rotations(rng, 1)
    warped, valid = warp_image(torch.from_numpy(dist), Pinhole(*k), Equirect(128, 64), torch.from_numpy(rot), "nearest")
    w = warped[0, 0].numpy()[valid[0].numpy()]
    assert valid.sum() > 200
    assert np.isin(w, dist).all()  # every value is one of the input ranges, bit for bit
    expect = 2.0 / (ref_rays(("erp", 128, 64)) @ rot[0].T)[..., 2][valid[0].numpy()]
    assert np.median(np.abs(w / expect - 1)) < 0.02


# ------------------------------------------------------------------------------------- ERA


def test_era_rotations_are_proper_orthonormal_and_seedable():
    r = era_rotations(500, generator=torch.Generator().manual_seed(3))
    assert r.shape == (500, 3, 3) and r.dtype == torch.float64
    torch.testing.assert_close(r @ r.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(500, 3, 3))
    torch.testing.assert_close(torch.linalg.det(r), torch.ones(500, dtype=torch.float64))
    again = era_rotations(500, generator=torch.Generator().manual_seed(3))
    assert torch.equal(r, again)
    assert not torch.allclose(r, era_rotations(500, generator=torch.Generator().manual_seed(4)))
    assert era_rotations(4, dtype=torch.float32).dtype == torch.float32
    assert torch.equal(era_rotations(3, identity=True), torch.eye(3, dtype=torch.float64).expand(3, 3, 3))


def test_era_rotations_are_haar_uniform():
    n = 20000
    r = era_rotations(n, generator=torch.Generator().manual_seed(0)).numpy()
    # E[R] = 0 under the Haar measure; each entry has variance 1/3, so the mean's sd is 0.004
    assert np.abs(r.mean(axis=0)).max() < 0.02
    # the rotated z axis is uniform on the sphere: equal-area cells (z bands x azimuth sectors)
    z = r[:, :, 2]
    cell = (
        np.minimum(((z[:, 2] + 1) / 2 * 10).astype(int), 9) * 8
        + ((np.arctan2(z[:, 1], z[:, 0]) + np.pi) / (2 * np.pi) * 8).astype(int) % 8
    )
    counts = np.bincount(cell, minlength=80)
    chi2 = ((counts - n / 80) ** 2 / (n / 80)).sum()
    assert chi2 < 140  # 79 degrees of freedom: p < 1e-4 for a uniform draw to exceed this
    # a rotation's angle has density (1 - cos a) / pi on [0, pi]: mean angle pi/2 + 2/pi
    angle = np.arccos(np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert abs(angle.mean() - (np.pi / 2 + 2 / np.pi)) < 0.02


# ---------------------------------------------------------------------------- canonical views


def _pose(rng: np.random.Generator, n: int) -> np.ndarray:
    t = np.tile(np.eye(4), (n, 1, 1))
    t[:, :3, :3] = random_rotations(rng, n)
    t[:, :3, 3] = rng.normal(size=(n, 3))
    return t


def test_warp_to_canonical_puts_world_directions_where_canon_to_world_says(rng):
    # the image shows a function of world direction; the canonical view must show the same function
    k = (10.0, 10.0, 15.5, 11.5, 32, 24)
    pose = _pose(rng, 2)
    rays = ref_rays(("pinhole", k))
    img = np.stack([smooth_of_direction(rays @ pose[i, :3, :3].T) for i in range(2)])
    dist = np.stack([(3.0 / rays[..., 2])[None]] * 2)
    canon_rot = era_rotations(2, generator=torch.Generator().manual_seed(1))
    view = warp_to_canonical(
        torch.from_numpy(img), torch.from_numpy(dist), Pinhole(*k), torch.from_numpy(pose), Equirect(64, 32), canon_rot
    )
    assert view.image.shape == (2, 3, 32, 64) and view.distance.shape == (2, 1, 32, 64)
    np.testing.assert_allclose(view.canon_to_world[:, :3, :3].numpy(), canon_rot.numpy())
    np.testing.assert_allclose(view.canon_to_world[:, :3, 3].numpy(), pose[:, :3, 3])
    np.testing.assert_allclose(view.canon_to_world[:, 3].numpy(), [[0, 0, 0, 1]] * 2)
    erp_rays = ref_rays(("erp", 64, 32))
    for i in range(2):
        v = view.valid[i].numpy()
        assert v.sum() > 100
        truth = smooth_of_direction(erp_rays @ canon_rot[i].numpy().T)
        assert np.abs(view.image[i].numpy()[:, v] - truth[:, v]).max() < 0.05
        assert torch.isnan(view.image[i][:, ~view.valid[i]]).all()
        # the distance map keeps the camera's ranges: along each canonical ray, range = 3 / cos
        cam_ray = erp_rays @ (pose[i, :3, :3].T @ canon_rot[i].numpy()).T
        d = view.distance[i, 0].numpy()[v]
        assert np.isin(d, dist).all() and np.median(np.abs(d * cam_ray[..., 2][v] / 3 - 1)) < 0.03


def test_warp_to_canonical_without_rotation_is_aligned_with_the_camera(rng):
    k = (10.0, 10.0, 15.5, 11.5, 32, 24)
    pose = torch.from_numpy(_pose(rng, 1))
    img = torch.rand(1, 3, 24, 32, dtype=torch.float64)
    view = warp_to_canonical(img, None, [Pinhole(*k)], pose, Equirect(64, 32))
    assert view.distance is None
    torch.testing.assert_close(view.canon_to_world, pose)
    direct, valid = warp_image(img, Pinhole(*k), Equirect(64, 32))
    torch.testing.assert_close(view.image, direct, equal_nan=True)
    assert valid[0, 16, 32] and not valid[0, 16, 0]  # the optical axis is the ERP centre


def test_warp_from_canonical_returns_the_original_image(rng):
    k = (30.0, 30.0, 23.5, 17.5, 48, 36)
    pose = torch.from_numpy(_pose(rng, 2))
    rays = ref_rays(("pinhole", k))
    dist = torch.from_numpy(np.stack([(3.0 / rays[..., 2])[None]] * 2))
    canon_rot = era_rotations(2, generator=torch.Generator().manual_seed(2))
    view = warp_to_canonical(dist, dist, Pinhole(*k), pose, Equirect(256, 128), canon_rot)
    back = warp_from_canonical(view.distance, Equirect(256, 128), Pinhole(*k), view.canon_to_world, pose)
    assert back.shape == (2, 1, 36, 48)
    ok = torch.isfinite(back)
    assert ok.float().mean() > 0.9
    rel = (back[ok] / dist[ok] - 1).abs()
    print(f"pinhole distance -> ERA ERP -> pinhole: median relative error {rel.median():.2e}")
    assert rel.median() < 0.01
    with pytest.raises(ValueError, match="translation"):
        moved = view.canon_to_world.clone()
        moved[:, :3, 3] += 1.0
        warp_from_canonical(view.distance, Equirect(256, 128), Pinhole(*k), moved, pose)


def _fisheyes() -> list:
    half = np.radians(95.0)  # a 190 degree lens whose image circle touches the borders
    kb = KannalaBrandt(32 / half, 32 / half, 31.5, 31.5, 64, 64, max_angle=half)
    return [kb, Mei(40.0, 40.0, 31.5, 31.5, 64, 64, xi=1.2)]


@pytest.mark.parametrize("fisheye", _fisheyes(), ids=lambda c: type(c).__name__)
def test_fisheye_to_era_canonical_and_back_reproduces_the_image(rng, fisheye):
    rays, ray_ok = fisheye.unproject(fisheye.pixel_grid(torch.float64))
    img = torch.from_numpy(smooth_of_direction(rays.numpy()))[None]  # NaN outside the lens
    pose = torch.from_numpy(_pose(rng, 1))
    canon = Equirect(512, 256)
    view = warp_to_canonical(img, None, fisheye, pose, canon, era_rotations(1, torch.Generator().manual_seed(5)))
    # the canonical view covers the lens's field of view: (1 - cos theta_max) / 2 of the sphere
    lat_weight = np.cos((np.arange(256) + 0.5) / 256 * np.pi - np.pi / 2)[:, None]
    covered = (view.valid[0].numpy() * lat_weight).sum() / (lat_weight.sum() * 512)
    expect = (1 - np.cos(fisheye.theta_max)) / 2 if isinstance(fisheye, KannalaBrandt) else None
    print(f"{type(fisheye).__name__}: canonical ERP covers {covered:.3f} of the sphere (expected {expect})")
    if expect is not None:
        assert abs(covered - expect) < 0.01
    back = warp_from_canonical(view.image, canon, fisheye, view.canon_to_world, pose, "bilinear")
    assert torch.isnan(back[0][:, ~ray_ok]).all()  # outside the image circle
    ok = (ray_ok & torch.isfinite(back[0]).all(0)).numpy()
    assert ok.sum() > 0.9 * ray_ok.sum().item()
    value = psnr(back[0].numpy()[:, ok], img[0].numpy()[:, ok])
    print(f"{type(fisheye).__name__} 64x64 -> ERA ERP 256x512 -> fisheye PSNR {value:.1f} dB")
    assert value > 35


# ----------------------------------------------------------------------------------- checks


def test_bad_inputs_raise_errors_naming_the_argument(rng):
    erp_cam, pin = Equirect(16, 8), Pinhole(*PIN[1])
    img = torch.rand(2, 3, 8, 16, dtype=torch.float64)
    rot = torch.from_numpy(random_rotations(rng, 2))
    with pytest.raises(ValueError, match="image"):
        warp_image(torch.rand(2, 3, 8, 15), erp_cam, pin)
    with pytest.raises(TypeError, match="image"):
        warp_image(img.int(), erp_cam, pin)
    with pytest.raises(TypeError, match="src_camera"):
        warp_image(img, "erp", pin)
    with pytest.raises(TypeError, match="dst_camera"):
        warp_image(img, erp_cam, Sphere())
    with pytest.raises(ValueError, match="image"):
        warp_image(torch.rand(2, 6, 3, 5, 5), Cube(4), pin)
    with pytest.raises(TypeError, match="dst_camera"):
        warp_image(img, erp_cam, [pin, erp_cam])
    with pytest.raises(ValueError, match="dst_camera"):
        warp_image(img, erp_cam, [pin, pin, pin])
    with pytest.raises(ValueError, match="dst_camera"):
        warp_image(img, erp_cam, [pin, Pinhole(9, 8, 7, 5, 16, 10)])
    with pytest.raises(ValueError, match="src_camera"):
        warp_image(torch.rand(2, 3, 8, 15), Equirect(15, 8), pin)
    with pytest.raises(ValueError, match="dst_to_src"):
        warp_image(img, erp_cam, pin, rot * 1.1)
    with pytest.raises(ValueError, match="dst_to_src"):
        warp_image(img, erp_cam, pin, -rot)  # det -1
    with pytest.raises(ValueError, match="dst_to_src"):
        warp_image(img, erp_cam, pin, rot[:1])
    with pytest.raises(ValueError, match="dst_to_src"):
        warp_image(img, erp_cam, pin, torch.full((2, 3, 3), float("nan"), dtype=torch.float64))
    with pytest.raises(ValueError, match="mode"):
        warp_image(img, erp_cam, pin, rot, "area")
    pose = torch.from_numpy(_pose(rng, 2))
    dist = torch.rand(2, 1, 8, 16, dtype=torch.float64)
    with pytest.raises(ValueError, match="cam_to_world"):
        bad = pose.clone()
        bad[0, 0, 3] = float("inf")
        warp_to_canonical(img, dist, erp_cam, bad, erp_cam)
    with pytest.raises(ValueError, match="cam_to_world"):
        warp_to_canonical(img, dist, erp_cam, pose * 2, erp_cam)
    with pytest.raises(ValueError, match="cam_to_world"):
        warp_to_canonical(img, dist, erp_cam, pose[:, :3], erp_cam)
    with pytest.raises(ValueError, match="distance"):
        warp_to_canonical(img, dist[:, :, :4], erp_cam, pose, erp_cam)
    with pytest.raises(TypeError, match="canonical"):
        warp_to_canonical(img, dist, erp_cam, pose, pin)
    with pytest.raises(ValueError, match="canon_to_world_rotation"):
        warp_to_canonical(img, dist, erp_cam, pose, erp_cam, rot + 0.01)
    with pytest.raises(ValueError, match="n must"):
        era_rotations(-1)


@pytest.mark.parametrize("dst", ["erp", "cube"])
def test_cpu_warp_split_over_row_bands_equals_one_launch(monkeypatch, rng, dst):
    """On the CPU warp_image's destination rows run as bands on several threads (3 here,
    whatever the machine's cores, over uneven bands): the output, poisoned first through a
    wrapped torch.empty (so a band left out shows), must equal one launch's, NaN outside the
    field of view included."""
    from fova_warp import _warp

    k = (40.0, 40.0, 31.5, 23.5, 64, 48)
    img = torch.from_numpy(rng.standard_normal((2, 3, 48, 64)))
    rot = torch.from_numpy(random_rotations(rng, 2))
    camera = Equirect(40, 20) if dst == "erp" else Cube(7)
    empty = torch.empty

    def poisoned(*args, **kwargs):
        t = empty(*args, **kwargs)
        return t.fill_(True) if t.dtype == torch.bool else t.fill_(12345.0)

    calls = []
    host_parallel = _warp.host_parallel
    monkeypatch.setattr(_warp, "host_parallel", lambda n, fn: (calls.append(n), host_parallel(n, fn)))
    threads = torch.get_num_threads()
    try:
        monkeypatch.setattr(ops, "CPU_MIN_PIXELS", 10**9)
        one = warp_image(img, Pinhole(*k), camera, rot)
        monkeypatch.setattr(ops, "CPU_MIN_PIXELS", 1)
        torch.set_num_threads(3)
        warp_image(img, Pinhole(*k), camera, rot)  # a kernel's first split launch runs its bands in turn
        calls.clear()
        torch.empty = poisoned
        split = warp_image(img, Pinhole(*k), camera, rot)
    finally:
        torch.empty = empty
        torch.set_num_threads(threads)
    assert calls == [3]  # the split ran in parallel
    assert one[1].any() and not one[1].all()
    torch.testing.assert_close(split[1], one[1])
    torch.testing.assert_close(split[0], one[0], equal_nan=True, rtol=0, atol=0)
