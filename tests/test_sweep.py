"""build_cost_volume against a float64 pure-torch twin that materialises the warped volume.

The twin has its own ERP and cube math (docs/conventions.md's formulas and face table, nothing from
kernels/): it lifts every reference pixel to every hypothesis, projects into each source,
gathers the four bilinear taps with longitude wrap, pole crossing and cube face crossing, and
fuses the full (B, V, C, D, N) volume in torch.
"""

from __future__ import annotations

import math

import pytest
import torch
from factories import face_axes, random_rotations, turned_pose

from fova_warp.kernels import sweep as sweep_kernels
from fova_warp.ops.sweep import build_cost_volume, sweep_with

FACE_AXES = face_axes()  # rows: image x, image y, optical axis of faces +X .. -Z (tests/factories.py)


# ------------------------------------------------------------------------------ the twin


def erp_rays(h: int, w: int) -> torch.Tensor:
    """(H*W, 3) unit rays through ERP pixel centres, row-major."""
    y, x = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    lon = ((2 * x + 1) / w - 1) * math.pi
    theta = (2 * y + 1) / h * math.pi / 2
    d = torch.stack([torch.sin(theta) * torch.sin(lon), -torch.cos(theta), torch.sin(theta) * torch.cos(lon)], -1)
    return d.reshape(-1, 3)


def cube_plane_point(face: torch.Tensor, x: torch.Tensor, y: torch.Tensor, w: int) -> torch.Tensor:
    """Texel centre (x, y) of `face` on its (extended) image plane, as a 3-D point."""
    a = (2 * x.double() + 1) / w - 1
    b = (2 * y.double() + 1) / w - 1
    ax = FACE_AXES[face]
    return a[..., None] * ax[..., 0, :] + b[..., None] * ax[..., 1, :] + ax[..., 2, :]


def cube_rays(w: int) -> torch.Tensor:
    """(6*W*W, 3) unit rays through cube texel centres, face-major then row-major."""
    f, y, x = torch.meshgrid(torch.arange(6), torch.arange(w), torch.arange(w), indexing="ij")
    p = cube_plane_point(f, x, y, w).reshape(-1, 3)
    return p / p.norm(dim=-1, keepdim=True)


def cube_project(q: torch.Tensor, w: int):
    """Points (..., 3) -> (face, px, py) with texel centres at integers."""
    face = torch.argmax(q @ FACE_AXES[:, 2, :].T, dim=-1)  # first maximum: ties to the lowest face
    ax = FACE_AXES[face]
    z = (q * ax[..., 2, :]).sum(-1)
    a = (q * ax[..., 0, :]).sum(-1) / z
    b = (q * ax[..., 1, :]).sum(-1) / z
    return face, (a + 1) * w / 2 - 0.5, (b + 1) * w / 2 - 0.5


def cube_resolve(face, x, y, w):
    """A tap at integer texel (x, y) of `face`, at most one texel off the face -> two (face, x, y)
    texels whose mean is its value: the neighbour face's texel nearest to the tap's centre on the
    extended plane; past a corner, the two texels next to the corner."""

    def nearest(f, xx, yy):
        off = (xx < 0) | (xx >= w) | (yy < 0) | (yy >= w)
        nf, px, py = cube_project(cube_plane_point(f, xx, yy, w), w)
        nx = torch.clamp(torch.round(px), 0, w - 1).long()
        ny = torch.clamp(torch.round(py), 0, w - 1).long()
        return torch.where(off, nf, f), torch.where(off, nx, xx), torch.where(off, ny, yy)

    corner = ((x < 0) | (x >= w)) & ((y < 0) | (y >= w))
    fa, xa, ya = nearest(face, torch.where(corner, x.clamp(0, w - 1), x), y)
    fb, xb, yb = nearest(face, x, torch.where(corner, y.clamp(0, w - 1), y))
    return (fa, xa, ya), (torch.where(corner, fb, fa), torch.where(corner, xb, xa), torch.where(corner, yb, ya))


def twin_taps(q: torch.Tensor, cube: bool, h: int, w: int):
    """Bilinear taps of points q (M, 3) in an h x w ERP or w x w cube grid -> (taps, in front):
    four (weight (M,), two (face, x, y) texels), a tap's value being the mean of its two texels
    (the same one except past a cube corner)."""
    r = q.norm(dim=-1)
    qs = torch.where((r > 1e-6)[:, None], q, torch.tensor([0.0, 0.0, 1.0], dtype=q.dtype))
    if cube:
        face, px, py = cube_project(qs, w)
        px, py = px.clamp(-0.5, w - 0.5), py.clamp(-0.5, w - 0.5)
    else:
        lon = torch.atan2(qs[:, 0], qs[:, 2])
        lon = torch.where(lon >= math.pi, lon - 2 * math.pi, lon)
        theta = torch.acos((-qs[:, 1] / qs.norm(dim=-1)).clamp(-1, 1))
        px = (lon / math.pi + 1) * w / 2 - 0.5
        py = theta / math.pi * h - 0.5
        face = torch.zeros_like(px, dtype=torch.long)
    x0, y0 = torch.floor(px), torch.floor(py)
    ax, ay = px - x0, py - y0
    x0, y0 = x0.long(), y0.long()
    taps = []
    for dx, dy, wt in ((0, 0, (1 - ax) * (1 - ay)), (1, 0, ax * (1 - ay)), (0, 1, (1 - ax) * ay), (1, 1, ax * ay)):
        x, y = x0 + dx, y0 + dy
        if cube:
            texels = cube_resolve(face, x, y, w)
        else:
            over = (y < 0) | (y >= h)  # across the pole: mirrored row, half a turn in longitude
            yy = torch.where(y < 0, -1 - y, torch.where(y >= h, 2 * h - 1 - y, y))
            xx = torch.remainder(torch.where(over, x + w // 2, x), w)
            texels = ((face, xx, yy), (face, xx, yy))
        taps.append((wt, texels))
    return taps, r > 1e-6


def twin_sample(src: torch.Tensor, valid: torch.Tensor, q: torch.Tensor, cube: bool, h: int, w: int):
    """Bilinear sample of one source at points q (M, 3).

    src: (F, C, H, W); valid: (F, H, W) bool. Returns (C, M) values, (M,) seen.
    """
    taps, seen = twin_taps(q, cube, h, w)
    out = 0
    for wt, texels in taps:
        out = out + wt * sum(src[f, :, yy, xx].T for f, xx, yy in texels) / 2  # (C, M)
        for f, xx, yy in texels:
            seen = seen & valid[f, yy, xx]
    return out, seen


def twin_cost_volume(ref, src, src_from_ref, distances, fusion, groups, src_valid=None, per_view=False):
    """Float64 materialising twin of build_cost_volume, same argument conventions."""
    cube = ref.ndim == 5
    if not cube:
        ref, src = ref[:, None], src[:, :, None]
        if src_valid is not None:
            src_valid = src_valid[:, :, None]
    b, v, f, c, h, w = src.shape
    n = f * h * w
    rays = cube_rays(w) if cube else erp_rays(h, w)
    if distances.ndim == 1:
        dist = distances[None, :, None].expand(b, -1, n)
    elif distances.ndim == 2:
        dist = distances[:, :, None].expand(-1, -1, n)
    elif cube:
        dist = distances.permute(0, 2, 1, 3, 4).reshape(b, -1, n)
    else:
        dist = distances.reshape(b, distances.shape[1], n)
    d = dist.shape[1]
    if src_valid is None:
        src_valid = torch.ones((b, v, f, h, w), dtype=torch.bool)
    refn = ref.permute(0, 2, 1, 3, 4).reshape(b, c, 1, n)  # (B, C, 1, N), pixels face-major
    samples, seen = [], []
    for bi in range(b):
        pts = dist[bi][..., None] * rays  # (D, N, 3)
        s_b, m_b = [], []
        for vi in range(v):
            rot, t = src_from_ref[bi, vi, :3, :3].double(), src_from_ref[bi, vi, :3, 3].double()
            q = pts.reshape(-1, 3) @ rot.T + t
            val, ok = twin_sample(src[bi, vi], src_valid[bi, vi], q, cube, h, w)
            s_b.append(val.reshape(c, d, n))
            m_b.append(ok.reshape(d, n))
        samples.append(torch.stack(s_b))
        seen.append(torch.stack(m_b))
    sampled = torch.stack(samples)  # (B, V, C, D, N): the materialised warped volume
    m = torch.stack(seen).to(sampled.dtype)  # (B, V, D, N)
    cg = c // groups
    if fusion == "gwc":
        corr = (refn[:, None] * sampled).reshape(b, v, groups, cg, d, n).mean(3)
        if per_view:
            vol = corr * m[:, :, None]
        else:
            vol = (corr * m[:, :, None]).sum(1) / m.sum(1).clamp(min=1)[:, None]
    else:
        if per_view:
            var = ((sampled - refn[:, None]) / 2) ** 2
            vol = var.reshape(b, v, groups, cg, d, n).mean(3) * m[:, :, None]
        else:
            x = torch.cat([refn.expand(b, c, d, n)[:, None], sampled], 1)  # (B, 1+V, C, D, N)
            mm = torch.cat([torch.ones_like(m[:, :1]), m], 1)[:, :, None]
            cnt = mm.sum(1)
            mean = (mm * x).sum(1) / cnt
            var = (mm * (x - mean[:, None]) ** 2).sum(1) / cnt
            vol = var.reshape(b, groups, cg, d, n).mean(2) * (cnt[:, 0] > 1)[:, None]
    valid = m > 0 if per_view else m.sum(1) > 0
    lead = (b, v) if per_view else (b,)
    vol = vol.reshape(*lead, groups, d, f, h, w)
    valid = valid.reshape(*lead, d, f, h, w)
    if cube:
        k = len(lead)
        vol = vol.movedim(k + 2, k)
        valid = valid.movedim(k + 1, k)
        return vol, valid
    return vol[..., 0, :, :], valid[..., 0, :, :]


# ---------------------------------------------------------------------------- input factories


def random_poses(b: int, v: int, gen: torch.Generator, max_shift: float = 0.4) -> torch.Tensor:
    pose = torch.eye(4, dtype=torch.float64).repeat(b, v, 1, 1)
    pose[:, :, :3, :3] = random_rotations(b * v, gen).reshape(b, v, 3, 3)
    pose[:, :, :3, 3] = (torch.rand(b, v, 3, dtype=torch.float64, generator=gen) * 2 - 1) * max_shift
    return pose


def random_inputs(cube: bool, b: int, v: int, c: int, h: int, w: int, gen: torch.Generator, dtype=torch.float64):
    if cube:
        ref = torch.randn(b, 6, c, w, w, dtype=torch.float64, generator=gen)
        src = torch.randn(b, v, 6, c, w, w, dtype=torch.float64, generator=gen)
    else:
        ref = torch.randn(b, c, h, w, dtype=torch.float64, generator=gen)
        src = torch.randn(b, v, c, h, w, dtype=torch.float64, generator=gen)
    return ref.to(dtype), src.to(dtype), random_poses(b, v, gen)


def random_src_valid(cube: bool, b: int, v: int, h: int, w: int, gen: torch.Generator) -> torch.Tensor:
    shape = (b, v, 6, w, w) if cube else (b, v, h, w)
    return torch.rand(shape, generator=gen) > 0.3


# ---------------------------------------------------------------------------------- the tests

CASES = [  # (cube, B, V, C, H, W, G, D)
    (False, 2, 1, 8, 6, 12, 4, 5),
    (False, 1, 3, 6, 5, 8, 3, 4),
    (True, 2, 1, 8, 4, 4, 2, 5),
    (True, 1, 2, 4, 3, 3, 4, 3),
]


# On the CPU, "auto" sweeps gwc with the pixel kernels and variance with the generic ones; the
# generic gwc kernels (CUDA's fallback) are pinned here so that they stay checked too.
FUSION_IMPLS = [("gwc", "auto"), ("gwc", "generic"), ("variance", "auto")]


@pytest.mark.parametrize(("fusion", "impl"), FUSION_IMPLS, ids=lambda x: x)
@pytest.mark.parametrize("per_view", [False, True])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{'cube' if c[0] else 'erp'}-B{c[1]}V{c[2]}")
def test_sweep_matches_float64_twin_with_random_poses_and_masks(case, fusion, impl, per_view):
    cube, b, v, c, h, w, g, d = case
    gen = torch.Generator().manual_seed(7 + b * 10 + v)
    ref, src, pose = random_inputs(cube, b, v, c, h, w, gen)
    src_valid = random_src_valid(cube, b, v, h, w, gen)
    dist = 0.5 + 2.5 * torch.rand(b, d, dtype=torch.float64, generator=gen)
    for mask in (None, src_valid):
        vol, valid = sweep_with(
            ref, src, pose, dist, fusion=fusion, groups=g, src_valid=mask, per_view=per_view, impl=impl
        )
        want, want_valid = twin_cost_volume(ref, src, pose, dist, fusion, g, mask, per_view)
        assert vol.shape == want.shape and valid.shape == want_valid.shape
        torch.testing.assert_close(valid, want_valid)
        torch.testing.assert_close(vol, want, rtol=1e-10, atol=1e-10)
        if mask is not None:
            assert 0 < valid.float().mean() < 1  # the mask really removed some points


def test_sweep_twin_exercises_erp_seam_and_poles_and_cube_corners():
    """The random poses above reach the ERP's +-pi meridian and pole rows and the cube's corners."""
    gen = torch.Generator().manual_seed(3)
    q = random_rotations(64, gen) @ torch.randn(3, 2000, dtype=torch.float64, generator=gen)
    q = q.transpose(1, 2).reshape(-1, 3)
    face, px, py = cube_project(q, 4)
    corner = ((px < 0) | (px > 3)) & ((py < 0) | (py > 3))
    assert corner.float().mean() > 0.01
    lon = torch.atan2(q[:, 0], q[:, 2])
    theta = torch.acos(-q[:, 1] / q.norm(dim=-1))
    assert ((lon / math.pi + 1) * 6 - 0.5 < 0).any()  # left of the first column's centre: wraps
    assert (theta / math.pi * 6 - 0.5 < 0).any() and (theta / math.pi * 6 - 0.5 > 5).any()  # pole rows


@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_sweep_at_source_centre_samples_rotated_rays_across_seams_and_poles(cube):
    """A source at the reference's centre, rotated: every hypothesis samples the same texels."""
    gen = torch.Generator().manual_seed(11)
    b, v, c, h, w = 1, 2, 4, 8, 16
    ref, src, pose = random_inputs(cube, b, v, c, h, w if not cube else 6, gen)
    pose[:, :, :3, 3] = 0
    dist = torch.tensor([0.3, 1.0, 7.0], dtype=torch.float64)
    for fusion in ("gwc", "variance"):
        vol, valid = build_cost_volume(ref, src, pose, dist, fusion=fusion, groups=2)
        want, _ = twin_cost_volume(ref, src, pose, dist, fusion, 2)
        torch.testing.assert_close(vol, want, rtol=1e-10, atol=1e-10)
        assert valid.all()
        dim = 3 if cube else 2
        torch.testing.assert_close(vol.select(dim, 0), vol.select(dim, 2), rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_sweep_per_pixel_distances_match_twin(cube):
    gen = torch.Generator().manual_seed(5)
    b, v, c, h, w, d = 2, 2, 4, 4, 8, 3
    hh, ww = (4, 4) if cube else (h, w)
    ref, src, pose = random_inputs(cube, b, v, c, hh, ww, gen)
    shape = (b, 6, d, ww, ww) if cube else (b, d, hh, ww)
    dist = 0.5 + 2 * torch.rand(shape, dtype=torch.float64, generator=gen)
    vol, valid = build_cost_volume(ref, src, pose, dist, fusion="gwc", groups=2)
    want, want_valid = twin_cost_volume(ref, src, pose, dist, "gwc", 2)
    torch.testing.assert_close(vol, want, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(valid, want_valid)


def test_sweep_distances_shared_per_sample_and_per_pixel_agree():
    gen = torch.Generator().manual_seed(9)
    ref, src, pose = random_inputs(False, 2, 1, 4, 4, 8, gen)
    dist = torch.tensor([0.7, 1.5, 4.0], dtype=torch.float64)
    a, _ = build_cost_volume(ref, src, pose, dist, groups=2)
    b_, _ = build_cost_volume(ref, src, pose, dist.expand(2, 3), groups=2)
    c_, _ = build_cost_volume(ref, src, pose, dist[None, :, None, None].expand(2, 3, 4, 8).contiguous(), groups=2)
    torch.testing.assert_close(a, b_, rtol=0, atol=0)
    torch.testing.assert_close(a, c_, rtol=0, atol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float16])
@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_sweep_low_precision_features_match_twin(cube, dtype):
    gen = torch.Generator().manual_seed(13)
    b, v, c, h, w, d = 1, 2, 16, 4, 8, 4
    ref, src, pose = random_inputs(cube, b, v, c, h, 4 if cube else w, gen)
    ref, src = ref.to(dtype), src.to(dtype)
    dist = torch.linspace(0.5, 3.0, d, dtype=torch.float64)
    tol = 2e-3 if dtype == torch.float16 else 1e-5
    for fusion in ("gwc", "variance"):
        vol, valid = build_cost_volume(ref, src, pose, dist, fusion=fusion, groups=4)
        assert vol.dtype == dtype
        want, want_valid = twin_cost_volume(ref.double(), src.double(), pose, dist, fusion, 4)
        rel = (vol.double() - want).norm() / want.norm()
        assert rel < tol, (fusion, rel)
        torch.testing.assert_close(valid, want_valid)


@pytest.mark.parametrize("impl", ["generic", "pixel"])
def test_float32_volume_is_exact_at_every_row_near_the_sources_poles(impl):
    """At the paper's ERP size and a pose rotated 1.1 rad about a tilted axis, many hypotheses
    land a few texels from a source's pole, where a column spans a hundredth of its width at the
    equator: the float32 volume must stay within 1e-5 of its largest value of the float64
    twin's at every reference row (float32 geometry was off by 1e-3 there)."""
    gen = torch.Generator().manual_seed(29)
    h, w, c, groups = 96, 256, 16, 8
    ref = torch.randn(1, c, h, w, generator=gen, dtype=torch.float64).float()
    src = torch.randn(1, 1, c, h, w, generator=gen, dtype=torch.float64).float()
    pose = turned_pose(1, (1.1,))  # the user-layout benchmark's: 1.1 rad about a tilted axis, 0.3 m
    dist = torch.tensor([0.5, 0.58, 1.4, 6.0], dtype=torch.float64)
    vol, valid = sweep_with(ref, src, pose, dist, groups=groups, impl=impl)
    want, want_valid = twin_cost_volume(ref.double(), src.double(), pose, dist, "gwc", groups)
    err = (vol.double() - want).abs().amax(dim=(0, 1, 2, 4)) / want.abs().max()  # per reference row
    assert err.max() < 1e-5, (int(err.argmax()), float(err.max()))
    assert torch.equal(valid, want_valid)


@pytest.mark.parametrize(("fusion", "impl"), FUSION_IMPLS, ids=lambda x: x)
@pytest.mark.parametrize("per_view", [False, True])
@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_sweep_gradients_match_twin(cube, fusion, impl, per_view):
    gen = torch.Generator().manual_seed(17)
    b, v, c, h, w, d = 2, 3, 4, 4, 8, 3
    hh, ww = (3, 3) if cube else (h, w)
    ref, src, pose = random_inputs(cube, b, v, c, hh, ww, gen)
    src_valid = random_src_valid(cube, b, v, hh, ww, gen)
    dist = 0.5 + 2.5 * torch.rand(d, dtype=torch.float64, generator=gen)
    ref.requires_grad_(True)
    src.requires_grad_(True)
    kw = {"fusion": fusion, "groups": 2, "src_valid": src_valid, "per_view": per_view, "impl": impl}
    vol, _ = sweep_with(ref, src, pose, dist, **kw)
    want, _ = twin_cost_volume(ref, src, pose, dist, fusion, 2, src_valid, per_view)
    seed = torch.randn(vol.shape, dtype=torch.float64, generator=gen)
    g_ref, g_src = torch.autograd.grad((vol * seed).sum(), (ref, src))
    w_ref, w_src = torch.autograd.grad((want * seed).sum(), (ref, src))
    torch.testing.assert_close(g_ref, w_ref, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(g_src, w_src, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize(("fusion", "impl"), FUSION_IMPLS, ids=lambda x: x)
@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_sweep_passes_gradcheck_in_float64(cube, fusion, impl):
    gen = torch.Generator().manual_seed(19)
    b, v, c, h, w = 1, 2, 4, 2, 4
    hh, ww = (2, 2) if cube else (h, w)
    ref, src, pose = random_inputs(cube, b, v, c, hh, ww, gen)
    dist = torch.tensor([0.6, 2.0], dtype=torch.float64)
    ref.requires_grad_(True)
    src.requires_grad_(True)
    for per_view in (False, True):

        def fn(r, s, per_view=per_view):
            return sweep_with(r, s, pose, dist, fusion=fusion, groups=2, per_view=per_view, impl=impl)[0]

        assert torch.autograd.gradcheck(fn, (ref, src), eps=1e-6, atol=1e-7, rtol=1e-5)


@pytest.mark.parametrize("fusion", ["gwc", "variance"])
def test_sweep_float16_gradients_match_float64(fusion):
    gen = torch.Generator().manual_seed(23)
    ref, src, pose = random_inputs(False, 1, 2, 8, 4, 8, gen)
    dist = torch.tensor([0.6, 2.0, 3.0], dtype=torch.float64)
    seed = torch.randn(1, 2, 3, 4, 8, dtype=torch.float64, generator=gen)
    grads = []
    for dtype in (torch.float64, torch.float16):
        r = ref.to(dtype).requires_grad_(True)
        s = src.to(dtype).requires_grad_(True)
        vol, _ = build_cost_volume(r, s, pose, dist, fusion=fusion, groups=2)
        grads.append(torch.autograd.grad((vol.double() * seed).sum(), (r, s)))
    for g64, g16 in zip(*grads, strict=True):
        assert g16.dtype == torch.float16
        assert (g16.double() - g64).norm() / g64.norm() < 3e-3


@pytest.mark.parametrize("fusion", ["gwc", "variance"])
@pytest.mark.parametrize("per_view", [False, True])
def test_culled_reference_faces_are_zero_unseen_and_the_rest_match_twin(fusion, per_view):
    gen = torch.Generator().manual_seed(23)
    b, v, c, w, g, d = 2, 2, 4, 3, 2, 3
    ref, src, pose = random_inputs(True, b, v, c, w, w, gen)
    src_valid = random_src_valid(True, b, v, w, w, gen)
    dist = 0.5 + 2.5 * torch.rand(d, dtype=torch.float64, generator=gen)
    faces = torch.tensor([[1, 0, 1, 1, 0, 0], [0, 0, 0, 1, 1, 0]], dtype=torch.bool)
    ref.requires_grad_(True)
    src.requires_grad_(True)
    kw = {"fusion": fusion, "groups": g, "src_valid": src_valid, "per_view": per_view}
    vol, valid = build_cost_volume(ref, src, pose, dist, ref_faces=faces, **kw)
    want, want_valid = twin_cost_volume(ref, src, pose, dist, fusion, g, src_valid, per_view)
    keep = faces.view(b, *(1,) * per_view, 6, 1, 1, 1, 1)
    torch.testing.assert_close(vol, torch.where(keep, want, 0.0), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(valid, want_valid & keep[..., 0])
    assert valid[keep[..., 0].expand_as(valid)].any()  # the kept faces do see something
    # no gradient from a culled face: the same as the twin's with those outputs masked out
    seed = torch.randn(vol.shape, dtype=torch.float64, generator=gen)
    got = torch.autograd.grad((vol * seed).sum(), (ref, src))
    expected = torch.autograd.grad((want * keep * seed).sum(), (ref, src))
    for x, y in zip(got, expected, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("groups", [2, 8, 16])  # the pixel kernels' three static group widths
@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_pixel_kernels_long_sweeps_evict_and_still_match_twin(cube, groups):
    """Sweeps that tap more distinct texels than a pixel's cache holds, so the forward recomputes
    evicted texels and the backward scatters them on eviction; both must still equal the twin,
    for one source and two, averaged and per view. "cycle": five far-apart distances repeated, no
    mask: where their taps cover more than 16 texels, the cycle overruns the 16 round-robin slots,
    so texels are evicted and come back. "random": per-pixel hypotheses in random
    order, with a source mask."""
    gen = torch.Generator().manual_seed(29 + groups)
    b, v, c, h, w, d = 1, 2, 16, 16, 32, 40
    hh, ww = (8, 8) if cube else (h, w)
    ref, src, _ = random_inputs(cube, b, v, c, hh, ww, gen)
    pose = random_poses(b, v, gen)
    pose[..., :3, 3] /= pose[..., :3, 3].norm(dim=-1, keepdim=True)  # unit baselines
    src_valid = random_src_valid(cube, b, v, hh, ww, gen)
    assert sweep_kernels.pixel_width(groups) == {2: 4, 8: 8, 16: 16}[groups]
    base = torch.tensor([0.1, 0.55, 1.2, 3.1, 30.0], dtype=torch.float64)  # ~22 degrees apart off the epipoles
    # most pixels tap more distinct texels (of non-zero weight) over the five than the cache holds
    rays = cube_rays(ww) if cube else erp_rays(h, w)
    q = (base[:, None, None] * rays) @ pose[0, 0, :3, :3].T + pose[0, 0, :3, 3]
    taps, _ = twin_taps(q.reshape(-1, 3), cube, hh, ww)
    # (8 texels x 5 distances, pixels, (face, x, y)) and whether each carries weight
    keys = torch.cat([torch.stack(t, -1).reshape(len(base), -1, 3) for _, texels in taps for t in texels])
    live = torch.cat([(wt > 0).reshape(len(base), -1) for wt, texels in taps for _ in texels])
    distinct = torch.tensor([len(set(map(tuple, keys[live[:, i], i].tolist()))) for i in range(rays.shape[0])])
    assert (distinct > sweep_kernels.PIX_SLOTS).float().mean() > 0.4, distinct
    shape = (b, 6, d, ww, ww) if cube else (b, d, h, w)
    sweeps = {
        "cycle": (base.repeat(d // len(base)), None),
        "random": (0.2 + 3.0 * torch.rand(shape, dtype=torch.float64, generator=gen), src_valid),
    }
    for dist, mask in sweeps.values():
        for views, per_view in ((1, False), (2, False), (2, True)):
            r = ref.clone().requires_grad_(True)
            s = src[:, :views].clone().requires_grad_(True)
            m = None if mask is None else mask[:, :views]
            kw = {"groups": groups, "src_valid": m, "per_view": per_view}
            vol, valid = sweep_with(r, s, pose[:, :views], dist, impl="pixel", **kw)
            want, want_valid = twin_cost_volume(r, s, pose[:, :views], dist, "gwc", groups, m, per_view)
            torch.testing.assert_close(valid, want_valid)
            assert valid.float().mean() > 0.1
            torch.testing.assert_close(vol, want, rtol=1e-10, atol=1e-10)
            seed = torch.randn(vol.shape, dtype=torch.float64, generator=gen)
            got = torch.autograd.grad((vol * seed).sum(), (r, s))
            expected = torch.autograd.grad((want * seed).sum(), (r, s))
            for a, e in zip(got, expected, strict=True):
                torch.testing.assert_close(a, e, rtol=1e-9, atol=1e-10)


def use_host_threads(monkeypatch, runtime: str) -> None:
    """Run host_parallel on torch's OpenMP team ("torch"; skipped where torch has none) or on
    the thread pool that stands in for it elsewhere ("pool")."""
    from fova_warp import _warp

    if runtime == "pool":
        monkeypatch.setattr(_warp, "_openmp", lambda: None)
    elif _warp._openmp() is None:
        pytest.skip("torch runs no libgomp OpenMP team here")


@pytest.mark.parametrize("runtime", ["torch", "pool"])
def test_host_parallel_runs_each_index_once_and_reraises(monkeypatch, runtime):
    import threading

    from fova_warp._warp import host_parallel

    use_host_threads(monkeypatch, runtime)
    seen = []
    lock = threading.Lock()

    def record(i):
        with lock:
            seen.append((i, threading.get_ident()))
        host_parallel(2, lambda j: None)  # nested: must not deadlock

    host_parallel(5, record)
    assert sorted(i for i, _ in seen) == list(range(5))
    assert len({t for _, t in seen}) > 1  # more than the calling thread took part

    def fail(i):
        if i == 3:
            raise KeyError("range 3")

    with pytest.raises(KeyError, match="range 3"):
        host_parallel(4, fail)


@pytest.mark.parametrize("runtime", ["torch", "pool"])
@pytest.mark.parametrize(("fusion", "impl"), [("gwc", "pixel"), ("gwc", "generic"), ("variance", "generic")])
@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_cpu_sweep_split_over_host_threads_equals_one_launch(monkeypatch, cube, fusion, impl, runtime):
    """On the CPU one sweep runs as contiguous thread ranges on several host threads (3 here,
    whatever the machine's cores; the ERP's 100 pixels split unevenly). A range left out would
    leave the forward's buffers (poisoned with NaN and 255 here) unwritten, one run twice would
    double its gradients: forward, `valid` and both gradients must equal the single launch's,
    averaged and per view, with and without a source mask."""
    from fova_warp.ops.sweep import generic

    new_outputs = generic.new_outputs

    def poisoned(*args):
        out, valid = new_outputs(*args)
        return out.fill_(float("nan")), valid.fill_(255)

    monkeypatch.setattr(generic, "new_outputs", poisoned)
    use_host_threads(monkeypatch, runtime)
    from fova_warp import _warp

    parallel_calls = []
    host_parallel = _warp.host_parallel

    def spy(n, fn):
        parallel_calls.append(n)
        host_parallel(n, fn)

    monkeypatch.setattr(_warp, "host_parallel", spy)

    gen = torch.Generator().manual_seed(41)
    b, v, c, h, w, g, d = 2, 2, 8, 5, 10, 4, 7
    hh, ww = (4, 4) if cube else (h, w)
    ref, src, pose = random_inputs(cube, b, v, c, hh, ww, gen)
    src_valid = random_src_valid(cube, b, v, hh, ww, gen)
    dist = 0.5 + 2.5 * torch.rand(b, d, dtype=torch.float64, generator=gen)
    # a kernel's first split launch runs its ranges one after another (module load): warm up
    monkeypatch.setattr(generic, "_cpu_workers", lambda total, device, private=0: 3)
    r = ref.clone().requires_grad_(True)
    sweep_with(r, src, pose, dist, fusion=fusion, groups=g, impl=impl)[0].sum().backward()
    for per_view, mask in ((False, None), (True, None), (False, src_valid), (True, src_valid)):
        results = []
        for workers in (1, 3):
            monkeypatch.setattr(generic, "_cpu_workers", lambda total, device, private=0, n=workers: n)
            r = ref.clone().requires_grad_(True)
            s = src.clone().requires_grad_(True)
            vol, valid = sweep_with(
                r, s, pose, dist, fusion=fusion, groups=g, src_valid=mask, per_view=per_view, impl=impl
            )
            seed = torch.randn(vol.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
            results.append((vol, valid, *torch.autograd.grad((vol * seed).sum(), (r, s))))
        one, split = results
        assert parallel_calls[-2:] == [3, 3]  # the split forward and backward ran in parallel
        assert one[0].isfinite().all() and one[1].any() and (one[1] <= 1).all()
        for a, e in zip(split, one, strict=True):
            torch.testing.assert_close(a, e, rtol=1e-12, atol=1e-12)
