"""Camera models against independent float64 references (OpenCV, hand-written numpy formulas).

Every image camera runs the real Warp kernels (kernels/cameras.py) through its class; the
references here never call the code under test.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
import warp as wp

from fova_warp.cameras import (
    Cube,
    DoubleSphere,
    Equirect,
    KannalaBrandt,
    Mei,
    OCam,
    Pinhole,
    RadTan,
    Sphere,
)
from fova_warp.cameras.base import launch_project, launch_unproject
from fova_warp.cameras.cube import FACE_AXES as CUBE_FACE_AXES
from fova_warp.kernels import cameras as K
from fova_warp.kernels import spherical as sph
from fova_warp.nets.padding import FACE_AXES as PADDING_FACE_AXES

OCAM_SS = [-179.4, 0.0, 2.127e-3, -3.285e-6, 1.08e-8]  # made-up, shaped like a 185 degree lens

CASES = {
    "pinhole": lambda: Pinhole(500.0, 480.0, 319.2, 241.7, 640, 480),
    "radtan": lambda: RadTan(450.0, 460.0, 320.2, 241.1, 640, 480, k1=-0.28, k2=0.07, p1=1e-3, p2=-5e-4, k3=0.01),
    "radtan_folding": lambda: RadTan(450.0, 450.0, 320.0, 240.0, 640, 480, k1=-0.5, p1=2e-4),
    "kb_full": lambda: KannalaBrandt(300.0, 301.0, 640.3, 479.4, 1280, 960, k1=0.05, k2=-0.01, k3=2e-3, k4=-1e-4),
    "kb_190": lambda: KannalaBrandt(
        330.0, 330.0, 640.0, 480.0, 1280, 960, k1=0.02, k2=-5e-3, k3=1e-3, k4=-1e-4, max_angle=math.radians(95)
    ),
    "mei_kitti_like": lambda: Mei(1300.0, 1299.0, 701.5, 699.2, 1400, 1400, xi=2.0, k1=0.02, k2=1.2, p1=3e-4, p2=-2e-4),
    "mei_small_xi": lambda: Mei(300.0, 300.0, 320.0, 240.0, 640, 480, xi=0.8, k1=-0.1, k2=0.02, p1=1e-3, p2=1e-3),
    "ds_wide": lambda: DoubleSphere(350.0, 349.0, 640.0, 480.0, 1280, 960, xi=-0.27, alpha=0.56),
    "ds_low_alpha": lambda: DoubleSphere(300.0, 300.0, 320.0, 240.0, 640, 480, xi=0.3, alpha=0.4),
    "ocam": lambda: OCam(OCAM_SS, 515.47, 357.99, 1024, 768, c=1.000016, d=9.2e-5, e=-6.9e-5),
    "erp": lambda: Equirect(64, 32),
}


def field_of_view(cam) -> float:
    """The largest angle from the axis the camera sees, from its documented bounds."""
    if isinstance(cam, Pinhole):
        return math.pi / 2
    if isinstance(cam, RadTan):
        return math.atan(cam.r_max)
    if isinstance(cam, DoubleSphere):
        return math.acos(cam.cos_max)
    if isinstance(cam, Equirect):
        return math.pi
    return cam.theta_max


def directions_up_to(theta_max: float, n: int, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
    """(n, 3) unit directions with angles from +z on a grid over [0, theta_max - margin] (both ends)."""
    theta = np.linspace(0.0, theta_max - margin, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)


def to_pixels(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """Normalised -> OpenCV pixel coordinates (top-left centre 0)."""
    return np.stack([((uv[..., 0] + 1) * width - 1) / 2, ((uv[..., 1] + 1) * height - 1) / 2], axis=-1)


def t64(a: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float64)


def small(cam):
    """The same camera at about 256 pixels across, so pixel-grid tests stay fast."""
    if isinstance(cam, Equirect) or cam.width <= 256:
        return cam
    f = math.ceil(cam.width / 256)
    return cam.resized(cam.width // f, cam.height // f)


def newton_iterations(cam, x: torch.Tensor, project: bool) -> torch.Tensor:
    prm = cam.params(x.dtype).reshape(1, -1)
    flat = x.reshape(-1, x.shape[-1]).contiguous()
    fn = launch_project if project else launch_unproject
    return fn(cam.model_id, prm, flat, flat.shape[0])[-1]


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("name", [n for n in CASES if n not in ("erp", "radtan_folding")])
def test_round_trip_float64_over_the_whole_field_of_view(name, rng):
    cam = CASES[name]()
    theta_max = field_of_view(cam)
    # pinhole-like models reach infinity at 90 degrees: stop just short of it
    margin = 1e-3 if isinstance(cam, (Pinhole, RadTan)) and theta_max >= math.pi / 2 - 1e-9 else 0.0
    if isinstance(cam, DoubleSphere) and cam.alpha <= 0.5:
        margin = 1e-3  # the whole image plane maps inside the field of view: its rim is at infinity
    d = directions_up_to(theta_max, 4001, rng, margin)
    dist = rng.uniform(0.1, 50.0, len(d))
    pts = t64(d * dist[:, None])
    uv, distance, valid = cam.project(pts)
    assert valid.all(), f"{int((~valid).sum())} points inside the field of view flagged invalid"
    np.testing.assert_allclose(distance.numpy(), dist, rtol=1e-14)
    back, valid_back = cam.unproject(uv)
    assert valid_back.all()
    err = np.linalg.norm(back.numpy() - d, axis=-1)
    assert err[:-1].max() < 1e-9, f"max direction error {err[:-1].max():.3g}"
    # the edge itself may be a fold (MEI with xi > 1), where the inverse loses half the digits
    assert err[-1] < 1e-7, f"direction error at the edge {err[-1]:.3g}"


@pytest.mark.parametrize("name", list(CASES))
def test_round_trip_float64_from_every_pixel_edges_included(name):
    cam = small(CASES[name]())
    grid = cam.pixel_grid(torch.float64)
    # the pixel centres plus the image's outer border (edges and corners)
    border = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [0.0, -1.0], [-1.0, 0.0]])
    pix = torch.cat([grid.reshape(-1, 2), border.double()])
    dirs, valid = cam.unproject(pix)
    assert valid.any()
    uv, _, valid2 = cam.project(dirs[valid])
    assert valid2.all()
    gap = uv.numpy() - pix[valid].numpy()
    if isinstance(cam, Equirect):  # u = 1 and u = -1 are the same meridian
        gap[:, 0] = (gap[:, 0] + 1.0) % 2.0 - 1.0
    np.testing.assert_allclose(gap, 0.0, atol=1e-9)
    norms = dirs[valid].norm(dim=-1)
    np.testing.assert_allclose(norms.numpy(), 1.0, atol=1e-14)


def test_erp_round_trip_over_the_sphere_poles_and_seam(rng):
    cam = CASES["erp"]()
    d = rng.normal(size=(3000, 3))
    poles_and_seam = [[0, -1, 0], [0, 1, 0], [0, 0, -1], [1e-12, 0, -1], [-1e-12, 0, -1], [0, 0, 1]]
    d = np.concatenate([d / np.linalg.norm(d, axis=1, keepdims=True), np.array(poles_and_seam, float)])
    uv, _, valid = cam.project(t64(d))
    assert valid.all()
    lon, colat = np.arctan2(d[:, 0], d[:, 2]), np.arccos(np.clip(-d[:, 1], -1, 1))
    u_ref = np.where(lon / np.pi >= 1.0, lon / np.pi - 2.0, lon / np.pi)
    np.testing.assert_allclose(uv[:, 0].numpy(), u_ref, atol=1e-15)
    np.testing.assert_allclose(uv[:, 1].numpy(), 2 * colat / np.pi - 1, atol=1e-15)
    assert (uv[:, 0] >= -1).all() and (uv[:, 0] < 1).all()
    back, _ = cam.unproject(uv)
    np.testing.assert_allclose(back.numpy(), d, atol=1e-14)


# --------------------------------------------------------------------------- references


def test_pinhole_agrees_with_a_ray_plane_cast(rng):
    cam = CASES["pinhole"]()
    Kmat = np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])
    px = np.stack([rng.uniform(-0.5, 639.5, 500), rng.uniform(-0.5, 479.5, 500)], axis=-1)
    rays = np.linalg.solve(Kmat, np.concatenate([px, np.ones((500, 1))], axis=1).T).T
    normal, offset = np.array([0.2, -0.1, 1.0]), 4.0  # a tilted plane n . X = offset in front
    hits = rays * (offset / (rays @ normal))[:, None]
    uv, distance, valid = cam.project(t64(hits))
    assert valid.all()
    np.testing.assert_allclose(to_pixels(uv.numpy(), 640, 480), px, atol=1e-9)
    np.testing.assert_allclose(distance.numpy(), np.linalg.norm(hits, axis=1), rtol=1e-14)
    dirs, _ = cam.unproject(uv)
    np.testing.assert_allclose(dirs.numpy(), hits / np.linalg.norm(hits, axis=1, keepdims=True), atol=1e-14)


def _cv2_camera_matrix(cam) -> np.ndarray:
    return np.array([[cam.fx, 0, cam.cx], [0, cam.fy, cam.cy], [0, 0, 1.0]])


def test_radtan_matches_cv2_project_points(rng):
    cam = CASES["radtan"]()
    d = directions_up_to(math.atan(1.2), 2000, rng)  # |x/z| up to 1.2: beyond the image already
    pts = d * rng.uniform(0.5, 20.0, (len(d), 1))
    ref, _ = cv2.projectPoints(
        pts.reshape(-1, 1, 3),
        np.zeros(3),
        np.zeros(3),
        _cv2_camera_matrix(cam),
        np.array([cam.k1, cam.k2, cam.p1, cam.p2, cam.k3]),
    )
    uv, _, valid = cam.project(t64(pts))
    assert valid.all()
    np.testing.assert_allclose(to_pixels(uv.numpy(), cam.width, cam.height), ref.reshape(-1, 2), atol=1e-8)


def _kb_reference(pts: np.ndarray, cam: KannalaBrandt) -> np.ndarray:
    """Kannala-Brandt in float64 numpy, valid for any angle (OpenCV's covers z > 0 only)."""
    r = np.linalg.norm(pts[:, :2], axis=1)
    theta = np.arctan2(r, pts[:, 2])
    theta_d = theta * (1 + cam.k1 * theta**2 + cam.k2 * theta**4 + cam.k3 * theta**6 + cam.k4 * theta**8)
    xy = pts[:, :2] * np.divide(theta_d, r, out=np.zeros_like(r), where=r > 0)[:, None]  # axis -> centre
    return np.stack([cam.fx * xy[:, 0] + cam.cx, cam.fy * xy[:, 1] + cam.cy], axis=-1)


def test_kannala_brandt_matches_cv2_fisheye_in_front_and_formulas_behind(rng):
    cam = CASES["kb_full"]()
    d = directions_up_to(math.pi - 1e-6, 4000, rng)
    pts = d * rng.uniform(0.5, 20.0, (len(d), 1))
    uv, _, valid = cam.project(t64(pts))
    assert valid.all()
    px = to_pixels(uv.numpy(), cam.width, cam.height)
    front = pts[:, 2] > 1e-3
    ref, _ = cv2.fisheye.projectPoints(
        pts[front].reshape(-1, 1, 3),
        np.zeros(3),
        np.zeros(3),
        _cv2_camera_matrix(cam),
        np.array([cam.k1, cam.k2, cam.k3, cam.k4]),
    )
    np.testing.assert_allclose(px[front], ref.reshape(-1, 2), atol=1e-8)
    np.testing.assert_allclose(px, _kb_reference(pts, cam), atol=1e-9)
    assert (~front).sum() > 1500  # half the test lies behind the camera (FoV past 180 degrees)


def _mei_reference(pts: np.ndarray, cam: Mei) -> np.ndarray:
    """Unified model with radial-tangential distortion (Mei 2007; camodocal), float64."""
    p = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    mx, my = p[:, 0] / (p[:, 2] + cam.xi), p[:, 1] / (p[:, 2] + cam.xi)
    r2 = mx * mx + my * my
    rad = cam.k1 * r2 + cam.k2 * r2 * r2
    dx = mx * rad + 2 * cam.p1 * mx * my + cam.p2 * (r2 + 2 * mx * mx)
    dy = my * rad + cam.p1 * (r2 + 2 * my * my) + 2 * cam.p2 * mx * my
    return np.stack([cam.fx * (mx + dx) + cam.cx, cam.fy * (my + dy) + cam.cy], axis=-1)


def _ds_reference(pts: np.ndarray, cam: DoubleSphere) -> np.ndarray:
    """Double sphere (Usenko et al. 2018, Eq. 40-45), float64."""
    x, y, z = pts.T
    d1 = np.sqrt(x * x + y * y + z * z)
    k = cam.xi * d1 + z
    d2 = np.sqrt(x * x + y * y + k * k)
    den = cam.alpha * d2 + (1 - cam.alpha) * k
    return np.stack([cam.fx * x / den + cam.cx, cam.fy * y / den + cam.cy], axis=-1)


def _ds_unproject_reference(px: np.ndarray, cam: DoubleSphere) -> np.ndarray:
    mx, my = (px[:, 0] - cam.cx) / cam.fx, (px[:, 1] - cam.cy) / cam.fy
    r2 = mx * mx + my * my
    a, xi = cam.alpha, cam.xi
    mz = (1 - a * a * r2) / (a * np.sqrt(1 - (2 * a - 1) * r2) + 1 - a)
    f = (mz * xi + np.sqrt(mz * mz + (1 - xi * xi) * r2)) / (mz * mz + r2)
    return np.stack([f * mx, f * my, f * mz - xi], axis=-1)


@pytest.mark.parametrize("name", ["mei_kitti_like", "mei_small_xi", "ds_wide", "ds_low_alpha"])
def test_mei_and_double_sphere_match_float64_formulas(name, rng):
    cam = CASES[name]()
    ref_fn = _mei_reference if isinstance(cam, Mei) else _ds_reference
    d = directions_up_to(field_of_view(cam) - 1e-3, 3000, rng)
    pts = d * rng.uniform(0.5, 20.0, (len(d), 1))
    uv, _, valid = cam.project(t64(pts))
    assert valid.all()
    px = to_pixels(uv.numpy(), cam.width, cam.height)
    np.testing.assert_allclose(px, ref_fn(pts, cam), rtol=1e-12, atol=1e-8)
    if isinstance(cam, DoubleSphere):  # its inverse is closed-form too: check it directly
        dirs, _ = cam.unproject(uv)
        ref = _ds_unproject_reference(px, cam)
        np.testing.assert_allclose(dirs.numpy(), ref / np.linalg.norm(ref, axis=1, keepdims=True), atol=1e-12)


# --------------------------------------------------------------------------- OCamCalib


def _ocam_sensor(px: np.ndarray, cam: OCam) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV pixels -> OCamCalib's sensor coordinates (x_s along rows, y_s along columns)."""
    row, col = px[:, 1] - cam.cy, px[:, 0] - cam.cx
    det = cam.c - cam.d * cam.e
    return (row - cam.d * col) / det, (-cam.e * row + cam.c * col) / det


def _ocam_cam2world(px: np.ndarray, cam: OCam) -> np.ndarray:
    """OCamCalib's cam2world (its ocam_functions.c), returned in OpenCV axes."""
    xs, ys = _ocam_sensor(px, cam)
    zs = np.polynomial.polynomial.polyval(np.hypot(xs, ys), cam.ss)
    v = np.stack([ys, xs, -zs], axis=-1)  # OCam (x, y, z) = OpenCV (y, x, -z)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _ocam_world2cam_invpol(pts: np.ndarray, cam: OCam, invpol: np.ndarray) -> np.ndarray:
    """OCamCalib's world2cam with the fitted invpol, OpenCV points in, OpenCV pixels out."""
    xo, yo, zo = pts[:, 1], pts[:, 0], -pts[:, 2]
    norm = np.hypot(xo, yo)
    rho = np.polynomial.polynomial.polyval(np.arctan(zo / norm), invpol)
    x, y = xo / norm * rho, yo / norm * rho
    row, col = x * cam.c + y * cam.d + cam.cy, x * cam.e + y + cam.cx
    return np.stack([col, row], axis=-1)


def _fit_invpol(cam: OCam, degree: int = 10) -> tuple[np.ndarray, float]:
    """Fit invpol like OCamCalib does (rho against the elevation atan(z/norm)); -> (coeffs, max error)."""
    rho = np.linspace(0.0, cam.rho_max, 2000)[1:]
    elevation = np.arctan2(np.polynomial.polynomial.polyval(rho, cam.ss), rho)
    coeffs = np.polynomial.polynomial.polyfit(elevation, rho, degree)
    return coeffs, float(np.abs(np.polynomial.polynomial.polyval(elevation, coeffs) - rho).max())


def test_ocam_project_inverts_the_ss_polynomial_exactly(rng):
    cam = CASES["ocam"]()
    d = directions_up_to(cam.theta_max, 3000, rng)
    uv, _, valid = cam.project(t64(d * 3.0))
    assert valid.all()
    px = to_pixels(uv.numpy(), cam.width, cam.height)
    np.testing.assert_allclose(_ocam_cam2world(px, cam), d, atol=1e-10)  # cam2world is exact
    pix = cam.pixel_grid(torch.float64).reshape(-1, 2)[::7]
    dirs, valid = cam.unproject(pix)
    np.testing.assert_allclose(
        dirs[valid].numpy(), _ocam_cam2world(to_pixels(pix[valid].numpy(), 1024, 768), cam), atol=1e-13
    )


def test_ocam_invpol_is_only_a_seed_checked_to_its_fit_accuracy(rng):
    plain = CASES["ocam"]()
    invpol, fit_error = _fit_invpol(plain)
    seeded = OCam(OCAM_SS, plain.cx, plain.cy, 1024, 768, c=plain.c, d=plain.d, e=plain.e, invpol=invpol)
    d = directions_up_to(plain.theta_max, 3000, rng)[1:]  # world2cam is undefined on the axis
    uv_plain, _, _ = plain.project(t64(d))
    uv_seeded, _, _ = seeded.project(t64(d))
    np.testing.assert_allclose(uv_seeded.numpy(), uv_plain.numpy(), atol=1e-12)  # the seed changes nothing
    px_invpol = _ocam_world2cam_invpol(d, seeded, invpol)
    gap = np.abs(px_invpol - to_pixels(uv_seeded.numpy(), 1024, 768)).max()
    assert gap <= 1.01 * fit_error * (1 + abs(plain.d)) + 1e-9, (gap, fit_error)
    it_plain = newton_iterations(plain, t64(d), project=True)
    it_seeded = newton_iterations(seeded, t64(d), project=True)
    print(
        f"OCam project Newton iterations: no invpol mean {it_plain.double().mean():.2f} max {it_plain.max()}; "
        f"invpol seed (fit error {fit_error:.2g} px) mean {it_seeded.double().mean():.2f} max {it_seeded.max()}"
    )
    assert it_seeded.double().mean() < it_plain.double().mean()


# --------------------------------------------------------------------------- precision, validity, Newton


@pytest.mark.parametrize("name", list(CASES))
def test_float32_agrees_with_float64(name, rng):
    cam = CASES[name]()
    # away from folds, where float32 loses sqrt(eps): 98% of the field of view
    d = directions_up_to(0.98 * field_of_view(cam), 2000, rng) * 2.0
    uv64, dist64, v64 = cam.project(t64(d))
    uv32, dist32, v32 = cam.project(t64(d).float())
    assert v64.all() and v32.all()
    assert uv32.dtype == torch.float32 and dist32.dtype == torch.float32
    np.testing.assert_allclose(uv32.double().numpy(), uv64.numpy(), rtol=1e-5, atol=2e-5)
    np.testing.assert_allclose(dist32.double().numpy(), dist64.numpy(), rtol=1e-6)
    pix = small(cam).pixel_grid(torch.float64).reshape(-1, 2)
    dir64, w64 = cam.unproject(pix)
    dir32, w32 = cam.unproject(pix.float())
    agree = w64 & w32
    assert agree.sum() >= 0.99 * w64.sum()
    np.testing.assert_allclose(dir32[agree].double().numpy(), dir64[agree].numpy(), atol=1e-4)
    # where the model is ill-conditioned (towards a fold) the float32 ray still reprojects onto its pixel
    reproj, _, ok = cam.project(dir32[agree].double())
    assert ok.all()
    gap = reproj.numpy() - pix[agree].numpy()
    if isinstance(cam, Equirect):
        gap[:, 0] = (gap[:, 0] + 1.0) % 2.0 - 1.0
    np.testing.assert_allclose(gap, 0.0, atol=2e-5)


def test_points_outside_the_field_of_view_are_invalid_with_nan_pixels():
    behind = t64(np.array([[0.1, 0.2, -1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    for name in ("pinhole", "radtan"):
        uv, _, valid = CASES[name]().project(behind)
        assert not valid.any() and uv.isnan().all()
    kb = CASES["kb_190"]()
    outside = directions_up_to(math.pi, 50, np.random.default_rng(0))
    angle = np.arccos(outside[:, 2])
    _, _, valid = kb.project(t64(outside))
    np.testing.assert_array_equal(valid.numpy(), angle <= kb.theta_max)
    for name in ("mei_kitti_like", "ds_wide", "ocam"):
        cam = CASES[name]()
        beyond = directions_up_to(math.pi, 200, np.random.default_rng(1))
        beyond = beyond[np.arccos(beyond[:, 2]) > field_of_view(cam) + 1e-9]
        uv, _, valid = cam.project(t64(beyond))
        assert len(beyond) > 10 and not valid.any() and uv.isnan().all(), name
    _, _, valid = Equirect(8, 4).project(t64(np.zeros((1, 3))))
    assert not valid.any()
    for name in CASES:  # non-finite input is never a valid point or pixel
        cam = CASES[name]()
        _, _, valid = cam.project(t64(np.array([[np.nan, 0.0, 1.0], [0.0, np.inf, 1.0]])))
        _, valid_pix = cam.unproject(t64(np.array([[np.nan, 0.0], [0.0, -np.inf]])))
        assert not valid.any() and not valid_pix.any(), name


def test_radtan_fold_bounds_the_field_of_view():
    cam = CASES["radtan_folding"]()  # r (1 - 0.5 r^2) peaks at r = sqrt(2/3); p1 moves the fold in
    assert math.sqrt(2 / 3) * (1 - 1e-3) < cam.r_max < math.sqrt(2 / 3)
    r = np.array([0.5, 0.8, 0.82, 1.0, 1.5])  # 1.5 would land back inside the image
    uv, _, valid = cam.project(t64(np.stack([r, np.zeros(5), np.ones(5)], axis=-1)))
    np.testing.assert_array_equal(valid.numpy(), r <= cam.r_max)
    # inside the fold the model is one-to-one: round trips up to the edge (error ~ sqrt(eps) there)
    d = directions_up_to(math.atan(cam.r_max), 2001, np.random.default_rng(3))
    back, ok = cam.unproject(cam.project(t64(d))[0])
    assert ok.all()
    err = np.linalg.norm(back.numpy() - d, axis=-1)
    assert err[:-100].max() < 1e-9 and err.max() < 1e-6
    # pixels beyond the fold's image radius have no preimage
    rd_max = math.sqrt(2 / 3) * (1 - 0.5 * 2 / 3)  # the radial image's rim (p1 shifts it by ~1e-4)
    px = np.array([[cam.cx + cam.fx * rd_max * s, cam.cy] for s in (0.9, 0.99, 1.01, 1.1)])
    uv = np.stack([(2 * px[:, 0] + 1) / cam.width - 1, (2 * px[:, 1] + 1) / cam.height - 1], axis=-1)
    dirs, valid = cam.unproject(t64(uv))
    np.testing.assert_array_equal(valid.numpy(), [True, True, False, False])
    assert dirs[~valid].isnan().all()


def test_pixels_outside_the_image_circle_are_invalid():
    far = t64(np.array([[3.0, 0.0], [0.0, -3.5], [2.5, 2.5]]))
    for name in ("kb_190", "mei_kitti_like", "ds_wide", "ocam"):
        dirs, valid = CASES[name]().unproject(far)
        assert not valid.any() and dirs.isnan().all(), name
    _, valid = Equirect(8, 4).unproject(t64(np.array([[0.0, 1.5], [0.3, -1.01], [0.9, 0.99]])))
    np.testing.assert_array_equal(valid.numpy(), [False, False, True])


@pytest.mark.parametrize("name", ["radtan", "kb_full", "kb_190", "mei_kitti_like", "mei_small_xi"])
def test_newton_unprojection_converges_before_the_cap(name):
    cam = small(CASES[name]())
    pix = cam.pixel_grid(torch.float64)
    for dtype in (torch.float64, torch.float32):
        it = newton_iterations(cam, pix.to(dtype), project=False)
        _, valid = cam.unproject(pix.to(dtype))
        it = it.reshape(valid.shape)[valid]
        print(f"{name} {dtype}: Newton iterations mean {it.double().mean():.2f}, max {it.max()}")
        assert it.max() < K.NEWTON_MAX_ITERS


def test_projection_is_batched_over_leading_dims_and_handles_empty_input():
    cam = CASES["kb_190"]()
    pts = torch.randn(2, 3, 4, 3, dtype=torch.float64)
    uv, dist, valid = cam.project(pts)
    assert uv.shape == (2, 3, 4, 2) and dist.shape == valid.shape == (2, 3, 4) and valid.dtype == torch.bool
    one, _, _ = cam.project(pts[1, 2, 3])
    torch.testing.assert_close(one, uv[1, 2, 3], equal_nan=True)
    dirs, valid = cam.unproject(torch.zeros(0, 2))
    assert dirs.shape == (0, 3) and valid.shape == (0,)
    dirs, valid = cam.unproject(uv.transpose(0, 2))  # non-contiguous input
    assert dirs.shape == (4, 3, 2, 3)


def test_resized_keeps_rays_and_scales_pixel_intrinsics():
    cam = CASES["radtan"]()
    half = cam.resized(320, 240)
    assert half.fx == pytest.approx(cam.fx / 2) and half.cx == pytest.approx((cam.cx + 0.5) / 2 - 0.5)
    uv = torch.rand(50, 2, dtype=torch.float64) * 1.6 - 0.8
    torch.testing.assert_close(half.unproject(uv)[0], cam.unproject(uv)[0])
    assert half.pixel_grid().shape == (240, 320, 2)
    ocam = CASES["ocam"]().resized(512, 384)
    assert (ocam.calib_width, ocam.width) == (1024, 512)
    torch.testing.assert_close(ocam.unproject(uv)[0], CASES["ocam"]().unproject(uv)[0], equal_nan=True)


@pytest.mark.parametrize("name", list(CASES))
def test_to_dict_round_trips_and_repr_names_the_class(name):
    cam = CASES[name]()
    again = type(cam).from_dict(cam.to_dict())
    torch.testing.assert_close(again.params(torch.float64), cam.params(torch.float64), rtol=1e-14, atol=1e-14)
    assert repr(cam).startswith(type(cam).__name__ + "(")


def test_pixel_grid_holds_normalised_pixel_centres():
    g = Pinhole(1.0, 1.0, 0.0, 0.0, 4, 2).pixel_grid(torch.float64)
    assert g.shape == (2, 4, 2)
    np.testing.assert_allclose(g[0, :, 0].numpy(), [-0.75, -0.25, 0.25, 0.75])
    np.testing.assert_allclose(g[:, 0, 1].numpy(), [-0.5, 0.5])


# --------------------------------------------------------------------------- the dispatch itself


@wp.kernel
def _dispatch_twice(
    model: int,
    prm: wp.array2d(dtype=wp.float64),
    pts: wp.array(dtype=wp.vec3d),
    # outputs
    back: wp.array(dtype=wp.vec3d),
    ok: wp.array(dtype=wp.bool),
):
    i = wp.tid()
    uv, _d, v1 = K.camera_project(model, prm[0], pts[i])
    d, v2 = K.camera_unproject(model, prm[0], uv)
    back[i] = d
    ok[i] = v1 and v2


@pytest.mark.parametrize("name", ["pinhole", "kb_190", "mei_kitti_like", "ocam", "erp"])
def test_dispatch_funcs_run_inside_another_kernel(name, rng):
    cam = CASES[name]()
    d = directions_up_to(0.99 * field_of_view(cam), 200, rng)
    back, ok = wp.zeros(len(d), dtype=wp.vec3d, device="cpu"), wp.zeros(len(d), dtype=wp.bool, device="cpu")
    prm = wp.array(cam.params(torch.float64).numpy()[None], dtype=wp.float64, device="cpu")
    wp.launch(
        _dispatch_twice,
        dim=len(d),
        inputs=[cam.model_id, prm, wp.array(d, dtype=wp.vec3d, device="cpu")],
        outputs=[back, ok],
        device="cpu",
    )
    assert ok.numpy().all()
    np.testing.assert_allclose(back.numpy(), d, atol=1e-9)


def test_per_camera_rows_in_one_launch():
    cams = [CASES["kb_190"](), CASES["kb_190"]().resized(640, 480), KannalaBrandt(200, 200, 100, 100, 200, 200)]
    prm = torch.stack([c.params(torch.float64) for c in cams])
    pts = torch.randn(3, 10, 3, dtype=torch.float64)
    uv, _, _, _ = launch_project(K.MODEL_KB, prm, pts.reshape(-1, 3), 10)
    for b, c in enumerate(cams):
        torch.testing.assert_close(uv.reshape(3, 10, 2)[b], c.project(pts[b])[0], equal_nan=True)


# --------------------------------------------------------------------------- Cube and Sphere


@wp.kernel
def _cube_reference(d: wp.array(dtype=wp.vec3d), face: wp.array(dtype=int), ab: wp.array(dtype=wp.vec2d)):
    i = wp.tid()
    f, a = sph.cube_dir_to_face_uv(d[i])
    face[i] = f
    ab[i] = a


def test_cube_face_math_agrees_with_kernels_spherical_ties_included(rng):
    d = rng.normal(size=(3000, 3))
    edges = [[1, 1, 0], [1, -1, 0], [-1, 0, 1], [0, -1, -1], [1, 1, 1], [-1, -1, -1], [1, -1, 1], [0, 0, -1]]
    d = np.concatenate([d, np.array(edges, float)])
    face, ab = wp.zeros(len(d), dtype=int, device="cpu"), wp.zeros(len(d), dtype=wp.vec2d, device="cpu")
    wp.launch(
        _cube_reference,
        dim=len(d),
        inputs=[wp.array(d, dtype=wp.vec3d, device="cpu")],
        outputs=[face, ab],
        device="cpu",
    )
    cube = Cube(16)
    pix, dist, valid = cube.project(t64(d))
    assert valid.all()
    np.testing.assert_array_equal(pix[:, 0].numpy(), face.numpy())
    np.testing.assert_allclose(pix[:, 1:].numpy(), ab.numpy(), atol=1e-15)
    np.testing.assert_allclose(dist.numpy(), np.linalg.norm(d, axis=1))
    back, ok = cube.unproject(pix)
    assert ok.all()
    np.testing.assert_allclose(back.numpy(), d / np.linalg.norm(d, axis=1, keepdims=True), atol=1e-14)


def test_cube_face_table_of_the_padding_nets_equals_the_cube_cameras():
    assert np.array(CUBE_FACE_AXES).shape == (6, 3, 3)
    np.testing.assert_array_equal(np.array(PADDING_FACE_AXES, np.float64), np.array(CUBE_FACE_AXES, np.float64))


def test_cube_faces_follow_the_design_table():
    cube = Cube(4)
    grid = cube.pixel_grid(torch.float64)
    assert grid.shape == (6, 4, 4, 3)
    dirs, ok = cube.unproject(grid)
    assert ok.all()
    centre, _ = cube.unproject(torch.tensor([[f, 0.0, 0.0] for f in range(6)], dtype=torch.float64))
    axes = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    np.testing.assert_allclose(centre.numpy(), axes, atol=1e-15)
    # +Z (face 4) is an upright view: +a looks right (+x), +b looks down (+y)
    right, _ = cube.unproject(torch.tensor([[4.0, 1.0, 0.0], [4.0, 0.0, 1.0]], dtype=torch.float64))
    assert right[0, 0] > 0 and right[1, 1] > 0
    _, ok = cube.unproject(torch.tensor([[6.0, 0, 0], [1.5, 0, 0], [-1.0, 0, 0]], dtype=torch.float64))
    assert not ok.any()


def test_sphere_round_trips_and_rejects_zero():
    s = Sphere()
    pts = torch.tensor([[1.0, 2.0, 2.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    pix, dist, valid = s.project(pts)
    np.testing.assert_allclose(pix[0].numpy(), [1 / 3, 2 / 3, 2 / 3])
    assert dist[0] == 3 and valid.tolist() == [True, False]
    back, ok = s.unproject(pix[:1])
    torch.testing.assert_close(back, pix[:1]) and ok.all()


# --------------------------------------------------------------------------- bad input

BAD_PARAMS = [
    (Pinhole, dict(fx=-1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4), "fx"),
    (Pinhole, dict(fx=1.0, fy=0.0, cx=0.0, cy=0.0, width=4, height=4), "fy"),
    (Pinhole, dict(fx=1.0, fy=1.0, cx=float("nan"), cy=0.0, width=4, height=4), "cx"),
    (Pinhole, dict(fx=1.0, fy=1.0, cx=0.0, cy=float("inf"), width=4, height=4), "cy"),
    (Pinhole, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=0, height=4), "width"),
    (Pinhole, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=2.5), "height"),
    (RadTan, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, k3=float("nan")), "k3"),
    (RadTan, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, p1="x"), "p1"),
    (KannalaBrandt, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, k4=float("inf")), "k4"),
    (KannalaBrandt, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, max_angle=4.0), "max_angle"),
    (Mei, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, xi=-0.1), "xi"),
    (Mei, dict(fx=1.0, fy=-1.0, cx=0.0, cy=0.0, width=4, height=4, xi=1.0), "fy"),
    (Mei, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, xi=1.0, k2=float("nan")), "k2"),
    (DoubleSphere, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, xi=1.5, alpha=0.5), "xi"),
    (DoubleSphere, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, xi=-1.2, alpha=0.5), "xi"),
    (DoubleSphere, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, xi=0.1, alpha=1.1), "alpha"),
    (DoubleSphere, dict(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=4, height=4, xi=0.1, alpha=-0.1), "alpha"),
    (OCam, dict(ss=[100.0, 0.0], cx=2.0, cy=2.0, width=4, height=4), "ss"),
    (OCam, dict(ss=[-100.0, float("nan")], cx=2.0, cy=2.0, width=4, height=4), "ss"),
    (OCam, dict(ss=[-100.0] * 9, cx=2.0, cy=2.0, width=4, height=4), "ss"),
    (OCam, dict(ss=[-100.0], cx=2.0, cy=2.0, width=4, height=4, invpol=[1.0] * 25), "invpol"),
    (OCam, dict(ss=[-100.0], cx=2.0, cy=2.0, width=4, height=4, c=0.0, d=1.0, e=0.0), "affine"),
    (Equirect, dict(width=-4, height=2), "width"),
    (Cube, dict(width=True), "width"),
]


@pytest.mark.parametrize(("cls", "kwargs", "argument"), BAD_PARAMS)
def test_bad_parameters_raise_value_error_naming_the_argument(cls, kwargs, argument):
    with pytest.raises(ValueError, match=argument):
        cls(**kwargs)


@pytest.mark.parametrize("cam", [CASES["kb_190"](), Cube(4), Sphere()], ids=["kb", "cube", "sphere"])
def test_bad_project_inputs_raise_naming_the_argument(cam):
    with pytest.raises(TypeError, match="points"):
        cam.project(np.zeros((2, 3)))
    with pytest.raises(TypeError, match="points"):
        cam.project(torch.zeros(2, 3, dtype=torch.int64))
    with pytest.raises(ValueError, match="points"):
        cam.project(torch.zeros(2, 4))
    width = 3 if isinstance(cam, (Cube, Sphere)) else 2
    with pytest.raises(ValueError, match="pixels"):
        cam.unproject(torch.zeros(2, width + 1))
    with pytest.raises(TypeError, match="pixels"):
        cam.unproject(torch.zeros(2, width, dtype=torch.float16))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("name", list(CASES))
def test_cuda_matches_cpu(name):
    cam = CASES[name]()
    pts = torch.randn(1000, 3, dtype=torch.float64)
    uv, d, v = cam.project(pts)
    uv_c, d_c, v_c = cam.project(pts.cuda())
    torch.testing.assert_close(uv_c.cpu(), uv, equal_nan=True)
    assert (v_c.cpu() == v).all()
