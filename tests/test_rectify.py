"""ERP top-bottom rectification: R-hat as the supplementary builds it, epipolar curves that become
meridians, rectified images that match an independent float64 warp, and input checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fova_warp.cameras import Cube, Equirect, Pinhole
from fova_warp.ops.warping import era_rotations
from fova_warp.rectify import rectification_rotation, rectify_erp_pair


def random_pair(gen: torch.Generator, batch: int = 3) -> torch.Tensor:
    """(batch, 2, 4, 4) float64 poses with random rotations and positions."""
    pose = torch.eye(4, dtype=torch.float64).repeat(batch, 2, 1, 1)
    pose[:, :, :3, :3] = era_rotations(2 * batch, generator=gen).reshape(batch, 2, 3, 3)
    pose[:, :, :3, 3] = torch.randn(batch, 2, 3, generator=gen, dtype=torch.float64) * 2.0
    return pose


def erp_directions(h: int, w: int) -> np.ndarray:
    """(h, w, 3) float64 unit rays of the ERP pixel centres (docs/conventions.md: u = lon/pi, v = 2 theta/pi - 1)."""
    v = (2 * np.arange(h) + 1) / h - 1
    u = (2 * np.arange(w) + 1) / w - 1
    theta, lon = ((v + 1) * np.pi / 2)[:, None], (u * np.pi)[None, :]
    return np.stack(
        [np.sin(theta) * np.sin(lon), np.broadcast_to(-np.cos(theta), (h, w)), np.sin(theta) * np.cos(lon)], -1
    )


def test_rectification_rotation_is_the_supplementarys_r_hat():
    gen = torch.Generator().manual_seed(0)
    pose = random_pair(gen, batch=5)
    # One pair whose baseline runs along the reference's optical axis (the fallback axis).
    pose[4, 1, :3, 3] = pose[4, 0, :3, 3] + 1.7 * pose[4, 0, :3, 2]
    r_hat = rectification_rotation(pose).numpy()
    p = pose.numpy()
    for b in range(5):
        r = r_hat[b]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert abs(np.linalg.det(r) - 1.0) < 1e-12
        baseline = p[b, 1, :3, 3] - p[b, 0, :3, 3]
        np.testing.assert_allclose(r[:, 1], baseline / np.linalg.norm(baseline), atol=1e-12)  # r1
        np.testing.assert_allclose(r[:, 0], np.cross(r[:, 1], r[:, 2]), atol=1e-12)  # r0 = r1 x r2
        # Rectified, the source stands on the reference's +y axis: t = (0, b, 0).
        np.testing.assert_allclose(r.T @ baseline, [0.0, np.linalg.norm(baseline), 0.0], atol=1e-12)
        if b < 4:  # r2 leans towards the reference's optical axis
            assert r[:, 2] @ p[b, 0, :3, 2] > 0


def test_rectified_epipolar_curves_are_meridians():
    """Points on random reference rays, at any distance, project into the rectified source ERP at
    the reference pixel's longitude (same u): the epipolar curve is that pixel's meridian."""
    gen = torch.Generator().manual_seed(1)
    pose = random_pair(gen, batch=4)
    erp = Equirect(64, 32)
    images = torch.rand(4, 2, 3, 32, 64, generator=gen, dtype=torch.float64)
    _, rect_pose, r_hat = rectify_erp_pair(images, [erp, erp], pose)
    torch.testing.assert_close(rect_pose[:, 0, :3, :3], r_hat)
    torch.testing.assert_close(rect_pose[:, 1, :3, :3], r_hat)
    torch.testing.assert_close(rect_pose[..., :3, 3], pose[..., :3, 3])
    rng = np.random.default_rng(2)
    pixels = torch.from_numpy(np.stack([rng.uniform(-1, 1, 200), rng.uniform(-0.95, 0.95, 200)], -1))
    rays, ok = erp.unproject(pixels)
    assert bool(ok.all())
    for b in range(4):
        ref_to_world = rect_pose[b, 0]
        world_to_src = torch.linalg.inv(rect_pose[b, 1])
        for distance in (0.2, 0.7, 1.5, 4.0, 30.0, 1e3):
            world = ray_points(ref_to_world, rays * distance)
            src = world @ world_to_src[:3, :3].T + world_to_src[:3, 3]
            uv, _, valid = erp.project(src)
            assert bool(valid.all())
            du = torch.remainder(uv[:, 0] - pixels[:, 0] + 1.0, 2.0) - 1.0  # u wraps at the seam
            assert float(du.abs().max()) < 1e-9, (b, distance, float(du.abs().max()))


def ray_points(cam_to_world: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    return points @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]


def test_rectified_images_match_a_float64_warp_for_erp_and_pinhole_views():
    """Views whose pixels hold their own ray in camera coordinates: the rectified image at a
    rectified ray d must hold R_i^T R-hat d (bilinear interpolation error aside), and be NaN
    where the pinhole cannot see."""
    gen = torch.Generator().manual_seed(4)
    pose = random_pair(gen, batch=2)
    h, w = 48, 96
    erp_cam = Equirect(w, h)
    ph, pw, f = 48, 64, 40.0
    pinhole = Pinhole(f, f, (pw - 1) / 2, (ph - 1) / 2, pw, ph)
    erp_img = torch.from_numpy(erp_directions(h, w)).permute(2, 0, 1).expand(2, 3, h, w).contiguous()
    ys, xs = np.meshgrid(np.arange(ph), np.arange(pw), indexing="ij")
    rays = np.stack([(xs - (pw - 1) / 2) / f, (ys - (ph - 1) / 2) / f, np.ones_like(xs, dtype=float)], -1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    pin_img = torch.from_numpy(rays).permute(2, 0, 1).expand(2, 3, ph, pw).contiguous()
    rect = Equirect(64, 32)
    out, _, r_hat = rectify_erp_pair([erp_img, pin_img], [erp_cam, pinhole], pose, erp=rect)
    assert out.shape == (2, 2, 3, 32, 64) and out.dtype == torch.float64
    dirs = erp_directions(32, 64)
    for b in range(2):
        for i in range(2):
            rot = pose[b, i, :3, :3].numpy().T @ r_hat[b].numpy()
            expected = dirs @ rot.T  # (32, 64, 3): the rectified rays in camera i
            got = out[b, i].permute(1, 2, 0).numpy()
            if i == 0:
                assert np.isfinite(got).all()
                assert np.abs(got - expected).max() < 5e-3
                continue
            z = expected[..., 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                x = f * expected[..., 0] / z + (pw - 1) / 2
                y = f * expected[..., 1] / z + (ph - 1) / 2
            inside = (z > 0) & (x > 0.5) & (x < pw - 1.5) & (y > 0.5) & (y < ph - 1.5)
            outside = (z <= 0) | (x < -1.5) | (x > pw + 0.5) | (y < -1.5) | (y > ph + 0.5)
            assert inside.sum() > 50 and outside.sum() > 50
            assert np.isfinite(got[inside]).all() and np.isnan(got[outside]).all()
            assert np.abs(got[inside] - expected[inside]).max() < 5e-3


def test_rectify_checks_its_inputs():
    gen = torch.Generator().manual_seed(5)
    pose = random_pair(gen, batch=1)
    erp = Equirect(64, 32)
    images = torch.rand(1, 2, 3, 32, 64, generator=gen)
    with pytest.raises(ValueError, match="images"):
        rectify_erp_pair(torch.rand(1, 3, 3, 32, 64), [erp, erp], pose)
    with pytest.raises(TypeError, match="images"):
        rectify_erp_pair([images[:, 0]], [erp, erp], pose)
    with pytest.raises(ValueError, match="cameras"):
        rectify_erp_pair(images, [erp], pose)
    with pytest.raises(TypeError, match="Cube"):
        rectify_erp_pair(images, [erp, Cube(16)], pose)
    with pytest.raises(ValueError, match="cam_to_world"):
        rectify_erp_pair(images, [erp, erp], pose[:, :1])
    same = pose.clone()
    same[:, 1, :3, 3] = same[:, 0, :3, 3]
    with pytest.raises(ValueError, match="baseline"):
        rectify_erp_pair(images, [erp, erp], same)
    bent = pose.clone()
    bent[:, 1, :3, :3] *= 1.1
    with pytest.raises(ValueError, match="rotation"):
        rectify_erp_pair(images, [erp, erp], bent)
    with pytest.raises(TypeError, match="erp"):
        rectify_erp_pair(images, [erp, erp], pose, erp=Cube(16))
    assert math.isfinite(float(rectify_erp_pair(images, [erp, erp], pose)[2].sum()))
