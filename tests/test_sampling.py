"""Cube and ERP sampling against independent float64 numpy references, seams, corners and poles included."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from factories import face_axes_np

from fova_warp.ops import sampling as ops
from fova_warp.ops.sampling import cube_args, erp_args, sample_cube, sample_erp

FACE_AXES = face_axes_np()  # rows: image x, image y, optical axis (tests/factories.py)


# ------------------------------------------------------------------ float64 numpy references


def ref_face_ab(d: np.ndarray) -> tuple[int, float, float]:
    """Face (largest axis component, ties to the lowest index) and gnomonic face coordinates."""
    face = int(np.argmax(FACE_AXES[:, 2, :] @ d))
    x, y, z = FACE_AXES[face]
    return face, float(d @ x / (d @ z)), float(d @ y / (d @ z))


def ref_texel(cube: np.ndarray, face: int, x: int, y: int) -> np.ndarray:
    """(C,) value of a tap of `face` at texel (x, y), possibly one texel past an edge or a corner."""
    w = cube.shape[-1]
    inx, iny = 0 <= x < w, 0 <= y < w
    if inx and iny:
        return cube[face, :, y, x]
    if not inx and not iny:  # corner: mean of the two texels adjacent to it across the two edges
        return 0.5 * (ref_texel(cube, face, min(max(x, 0), w - 1), y) + ref_texel(cube, face, x, min(max(y, 0), w - 1)))
    ax, ay, az = FACE_AXES[face]
    p = ((2 * x + 1) / w - 1) * ax + ((2 * y + 1) / w - 1) * ay + az  # texel centre on the extended plane
    f2, a, b = ref_face_ab(p)
    x2 = min(max(int(np.floor((a + 1) / 2 * w)), 0), w - 1)
    y2 = min(max(int(np.floor((b + 1) / 2 * w)), 0), w - 1)
    return cube[f2, :, y2, x2]


def ref_sample_cube(cube: np.ndarray, dirs: np.ndarray, mode: str) -> np.ndarray:
    """cube (6, C, W, W), dirs (N, 3) -> (C, N)."""
    w = cube.shape[-1]
    out = np.empty((cube.shape[1], len(dirs)))
    for n, d in enumerate(dirs):
        face, a, b = ref_face_ab(d)
        if mode == "nearest":
            x = min(max(int(np.floor((a + 1) / 2 * w)), 0), w - 1)
            y = min(max(int(np.floor((b + 1) / 2 * w)), 0), w - 1)
            out[:, n] = cube[face, :, y, x]
            continue
        px, py = (a + 1) / 2 * w - 0.5, (b + 1) / 2 * w - 0.5
        x0, y0 = int(np.floor(px)), int(np.floor(py))
        fx, fy = px - x0, py - y0
        out[:, n] = (
            (1 - fx) * (1 - fy) * ref_texel(cube, face, x0, y0)
            + fx * (1 - fy) * ref_texel(cube, face, x0 + 1, y0)
            + (1 - fx) * fy * ref_texel(cube, face, x0, y0 + 1)
            + fx * fy * ref_texel(cube, face, x0 + 1, y0 + 1)
        )
    return out


def ref_sample_erp(erp: np.ndarray, uv: np.ndarray, mode: str) -> np.ndarray:
    """erp (C, H, W), uv (N, 2) in [-1, 1) x [-1, 1] -> (C, N), wrapping in u and over the poles."""
    _, h, w = erp.shape

    def texel(x, y):
        if y < 0:
            x, y = x + w // 2, -1 - y
        elif y >= h:
            x, y = x + w // 2, 2 * h - 1 - y
        return erp[:, y, x % w]

    out = np.empty((erp.shape[0], len(uv)))
    for n, (u, v) in enumerate(uv):
        if mode == "nearest":
            out[:, n] = texel(int(np.floor((u + 1) / 2 * w)), min(int(np.floor((v + 1) / 2 * h)), h - 1))
            continue
        px, py = (u + 1) / 2 * w - 0.5, (v + 1) / 2 * h - 0.5
        x0, y0 = int(np.floor(px)), int(np.floor(py))
        fx, fy = px - x0, py - y0
        out[:, n] = (
            (1 - fx) * (1 - fy) * texel(x0, y0)
            + fx * (1 - fy) * texel(x0 + 1, y0)
            + (1 - fx) * fy * texel(x0, y0 + 1)
            + fx * fy * texel(x0 + 1, y0 + 1)
        )
    return out


def seam_and_corner_dirs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Directions near every cube edge and corner, plus uniform ones: (3n, 3) unit vectors."""
    corners = rng.choice([-1.0, 1.0], size=(n, 3)) + rng.normal(scale=0.02, size=(n, 3))
    edges = rng.choice([-1.0, 1.0], size=(n, 3)) + rng.normal(scale=0.02, size=(n, 3))
    free = rng.integers(0, 3, size=n)
    edges[np.arange(n), free] = rng.uniform(-0.9, 0.9, size=n)  # on an edge, away from its corners
    d = np.concatenate([corners, edges, rng.normal(size=(n, 3))])
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# -------------------------------------------------------------------------------------- cube


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
@pytest.mark.parametrize("w", [4, 7])
def test_cube_sampling_matches_float64_reference_across_seams_and_corners(rng, mode, w):
    cube = rng.normal(size=(2, 6, 3, w, w))
    dirs = np.stack([seam_and_corner_dirs(rng, 150) for _ in range(2)])
    # the exact corner and exact edge midpoints too: taps fall on both sides with equal weights
    exact = np.array([[1, 1, 1], [-1, 1, -1], [1, -1, 1], [1, 1, 0], [0, -1, 1], [-1, 0, -1.0]])
    dirs[:, : len(exact)] = exact / np.linalg.norm(exact, axis=1, keepdims=True)
    got = sample_cube(torch.from_numpy(cube), torch.from_numpy(dirs), mode).numpy()
    for b in range(2):
        np.testing.assert_allclose(got[b], ref_sample_cube(cube[b], dirs[b], mode), atol=1e-12)
    # float32 runs the same kernel; the direction-to-texel maths rounds, so compare loosely
    got32 = sample_cube(torch.from_numpy(cube).float(), torch.from_numpy(dirs).float(), mode).double().numpy()
    ok = np.abs(got32 - got) < 1e-4
    assert ok.mean() > 0.99  # a handful of nearest taps may flip at exact texel borders


def _cube_from_function(f, w: int) -> np.ndarray:
    """(6, 1, W, W) cube holding f(direction) at each texel centre."""
    c = (2 * np.arange(w) + 1) / w - 1
    a, b = np.meshgrid(c, c, indexing="xy")  # a along columns (image x), b along rows
    out = np.empty((6, 1, w, w))
    for face, (ax, ay, az) in enumerate(FACE_AXES):
        p = a[..., None] * ax + b[..., None] * ay + az
        out[face, 0] = f(p / np.linalg.norm(p, axis=-1, keepdims=True))
    return out


def _smooth(d: np.ndarray) -> np.ndarray:
    return np.sin(2 * d[..., 0]) + d[..., 1] * d[..., 2] + np.cos(3 * d[..., 2] + d[..., 1])


def test_cube_sampling_recovers_a_smooth_function_with_error_shrinking_with_width(rng):
    d = np.concatenate([seam_and_corner_dirs(rng, 400), rng.normal(size=(4000, 3))])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    truth = _smooth(d)
    m = np.sort(np.abs(d), axis=1)
    interior, band = [], []
    for w in (8, 16, 32):
        # within a texel of an edge, off-face taps read the neighbour's nearest texel: first order there
        inner = np.maximum(m[:, 0], m[:, 1]) / m[:, 2] < 1 - 2 / w
        cube = torch.from_numpy(_cube_from_function(_smooth, w))[None]
        err = np.abs(sample_cube(cube, torch.from_numpy(d)[None]).numpy()[0, 0] - truth)
        interior.append(err[inner].max())
        band.append(err[~inner].max())
    print(f"cube smooth-function max error W=8,16,32: face interiors {interior}, seam bands {band}")
    assert max(interior[0], band[0]) < 0.1
    assert interior[1] < 0.3 * interior[0] and interior[2] < 0.3 * interior[1]  # second order
    assert band[1] < 0.6 * band[0] and band[2] < 0.6 * band[1]  # first order, no seam blow-up


def test_cube_sampling_is_continuous_across_face_edges(rng):
    # pairs of directions a hair apart on either side of an edge (away from corners)
    w = 8
    cube = torch.from_numpy(rng.normal(size=(1, 6, 2, w, w)))
    n = 300
    edge = rng.choice([-1.0, 1.0], size=(n, 3))
    free = rng.integers(0, 3, size=n)
    edge[np.arange(n), free] = rng.uniform(-0.8, 0.8, size=n)
    push = np.zeros((n, 3))
    k = (free + 1) % 3
    push[np.arange(n), k] = 1e-7 * edge[np.arange(n), k]
    a = sample_cube(cube, torch.from_numpy(edge + push)[None]).numpy()
    b = sample_cube(cube, torch.from_numpy(edge - push)[None]).numpy()
    np.testing.assert_allclose(a, b, atol=1e-5)


def test_cube_sampling_gives_nan_for_zero_or_non_finite_directions():
    cube = torch.rand(1, 6, 2, 4, 4, dtype=torch.float64)
    dirs = torch.tensor([[[0.0, 0, 0], [float("nan"), 0, 1], [0, float("inf"), 0], [0, 0, 1]]], dtype=torch.float64)
    out = sample_cube(cube, dirs)
    assert torch.isnan(out[..., :3]).all() and torch.isfinite(out[..., 3]).all()


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
def test_cube_gradcheck_float64_tiny_cube(rng, mode):
    cube = torch.from_numpy(rng.normal(size=(2, 6, 2, 3, 3))).requires_grad_(True)
    dirs = torch.from_numpy(np.stack([seam_and_corner_dirs(rng, 10) for _ in range(2)]))
    assert torch.autograd.gradcheck(lambda c: sample_cube(c, dirs, mode), (cube,))


def test_cube_backward_reaches_every_face_through_seams(rng):
    cube = torch.zeros(1, 6, 1, 4, 4, dtype=torch.float64, requires_grad=True)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    sample_cube(cube, torch.from_numpy(corners / np.sqrt(3))[None]).sum().backward()
    g = cube.grad[0, :, 0]
    # every face's four corner texels receive gradient, including faces that own no corner direction
    assert (g[:, [0, 0, -1, -1], [0, -1, 0, -1]] > 0).all()
    np.testing.assert_allclose(g.sum().item(), 8.0)  # weights sum to one per sample


def test_sample_cube_float16_is_upcast_and_returned_as_float16():
    cube = torch.rand(1, 6, 3, 4, 4)
    dirs = torch.randn(1, 20, 3)
    out = sample_cube(cube.half(), dirs)
    assert out.dtype == torch.float16
    torch.testing.assert_close(out.float(), sample_cube(cube.half().float(), dirs), atol=1e-3, rtol=0)


def test_cube_views_are_zero_copy():
    cube = torch.rand(2, 6, 3, 4, 4)
    dirs = torch.randn(2, 5, 3)
    wcube, (wdirs, _) = cube_args(cube, dirs)
    assert wcube.data_ptr() == cube.data_ptr() and wdirs.data_ptr() == dirs.data_ptr()
    wcube, _ = cube_args(cube[:, :, 1:], dirs)  # a channel slice stays a view
    assert wcube.data_ptr() == cube[:, :, 1:].data_ptr()
    # and a replayed launch reads the new tensors: two cubes, same layout, each its own samples
    other = torch.rand(2, 6, 3, 4, 4)
    a, b = sample_cube(cube, dirs), sample_cube(other, dirs)
    torch.testing.assert_close(b, sample_cube(other.clone(), dirs))
    assert not torch.equal(a, b)


def test_strided_inputs_sample_as_their_contiguous_copies():
    # a channel slice and a transposed ERP cross uncopied with their own strides, each layout
    # its own recorded launch, and directions with a strided last axis are made contiguous
    gen = torch.Generator().manual_seed(4)
    cube = torch.rand(2, 6, 5, 4, 4, generator=gen, dtype=torch.float64)
    dirs = torch.randn(2, 3, 7, generator=gen, dtype=torch.float64).transpose(1, 2)
    for c in (cube, cube[:, :, 1:4]):
        torch.testing.assert_close(sample_cube(c, dirs), sample_cube(c.contiguous(), dirs.contiguous()), rtol=0, atol=0)
    erp = torch.rand(1, 3, 8, 4, generator=gen, dtype=torch.float64).transpose(2, 3)
    uv = torch.rand(1, 2, 9, generator=gen, dtype=torch.float64).transpose(1, 2) * 2 - 1
    torch.testing.assert_close(sample_erp(erp, uv), sample_erp(erp.contiguous(), uv.contiguous()), rtol=0, atol=0)


def test_sample_cube_rejects_bad_inputs_naming_the_argument():
    cube = torch.rand(1, 6, 2, 4, 4)
    dirs = torch.randn(1, 5, 3)
    with pytest.raises(ValueError, match="cube"):
        sample_cube(torch.rand(1, 5, 2, 4, 4), dirs)
    with pytest.raises(ValueError, match="cube"):
        sample_cube(torch.rand(1, 6, 2, 4, 3), dirs)
    with pytest.raises(ValueError, match="dirs"):
        sample_cube(cube, torch.randn(2, 5, 3))
    with pytest.raises(ValueError, match="dirs"):
        sample_cube(cube, torch.randn(1, 5, 2))
    with pytest.raises(TypeError, match="cube"):
        sample_cube(cube.int(), dirs)
    with pytest.raises(TypeError, match="dirs"):
        sample_cube(cube, dirs.numpy())
    with pytest.raises(ValueError, match="mode"):
        sample_cube(cube, dirs, "bicubic")
    with pytest.raises(ValueError, match="dirs"):
        sample_cube(cube, dirs.to("meta"))


# --------------------------------------------------------------------------------------- ERP


def _erp_uv_with_seams_and_poles(rng: np.random.Generator, n: int) -> np.ndarray:
    uv = np.stack([rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)], axis=1)
    uv[: n // 4, 0] = rng.choice([-1.0, 1.0 - 1e-9], n // 4) + rng.uniform(-0.05, 0.05, n // 4)
    uv[n // 4 : n // 2, 1] = rng.choice([-1.0, 1.0], n // 4) + rng.uniform(-0.05, 0.05, n // 4)
    uv[:, 0] = (uv[:, 0] + 1) % 2 - 1
    uv[:, 1] = np.clip(uv[:, 1], -1, 1)
    return uv


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
def test_erp_sampling_matches_float64_reference_across_seam_and_poles(rng, mode):
    erp = rng.normal(size=(2, 3, 6, 12))
    uv = np.stack([_erp_uv_with_seams_and_poles(rng, 300) for _ in range(2)])
    got = sample_erp(torch.from_numpy(erp), torch.from_numpy(uv), mode).numpy()
    for b in range(2):
        np.testing.assert_allclose(got[b], ref_sample_erp(erp[b], uv[b], mode), atol=1e-12)


def test_erp_sampling_wraps_u_and_continues_over_the_poles(rng):
    erp = torch.from_numpy(rng.normal(size=(1, 2, 8, 16)))
    uv = torch.from_numpy(np.stack([rng.uniform(-1, 1, 200), rng.uniform(-0.99, -0.9, 200)], axis=1))[None]
    base = sample_erp(erp, uv)
    shifted = uv + torch.tensor([2.0, 0.0], dtype=torch.float64)
    torch.testing.assert_close(sample_erp(erp, shifted), base, atol=1e-12, rtol=0)
    # (u, v) just past the top pole is the point (u + 1, -2 - v) on the other side of it
    over = torch.stack([uv[..., 0] - 1, -2 - uv[..., 1]], dim=-1)
    torch.testing.assert_close(sample_erp(erp, over), base, atol=1e-12, rtol=0)


def test_erp_sampling_has_no_discontinuity_at_the_180_degree_seam(rng):
    erp = torch.from_numpy(rng.normal(size=(1, 2, 8, 16)))
    v = torch.from_numpy(rng.uniform(-1, 1, 100))
    eps = 1e-9
    left = torch.stack([torch.full_like(v, -1 + eps), v], dim=-1)[None]
    right = torch.stack([torch.full_like(v, 1 - eps), v], dim=-1)[None]
    torch.testing.assert_close(sample_erp(erp, left), sample_erp(erp, right), atol=1e-6, rtol=0)


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
def test_erp_gradcheck_float64_tiny_erp(rng, mode):
    erp = torch.from_numpy(rng.normal(size=(2, 2, 4, 8))).requires_grad_(True)
    uv = torch.from_numpy(np.stack([_erp_uv_with_seams_and_poles(rng, 20) for _ in range(2)]))
    assert torch.autograd.gradcheck(lambda e: sample_erp(e, uv, mode), (erp,))


def test_erp_views_are_zero_copy_and_nan_for_non_finite_uv():
    erp = torch.rand(1, 3, 4, 8)
    uv = torch.tensor([[[0.1, 0.2], [float("nan"), 0.0], [0.0, float("inf")]]])
    werp, (wuv, _) = erp_args(erp, uv)
    assert werp.data_ptr() == erp.data_ptr() and wuv.data_ptr() == uv.data_ptr()
    out = sample_erp(erp, uv)
    assert torch.isfinite(out[..., 0]).all() and torch.isnan(out[..., 1:]).all()


def test_sample_erp_rejects_bad_inputs_naming_the_argument():
    erp = torch.rand(1, 3, 4, 8)
    uv = torch.rand(1, 5, 2)
    with pytest.raises(ValueError, match="erp"):
        sample_erp(torch.rand(3, 4, 8), uv)
    with pytest.raises(ValueError, match="erp width"):
        sample_erp(torch.rand(1, 3, 4, 7), uv)
    with pytest.raises(ValueError, match="uv"):
        sample_erp(erp, torch.rand(1, 5, 3))
    with pytest.raises(TypeError, match="erp"):
        sample_erp(erp.long(), uv)
    with pytest.raises(ValueError, match="mode"):
        sample_erp(erp, uv, "cubic")


def test_custom_ops_pass_torch_library_opcheck(rng):
    # schema, fake-tensor and autograd registration: what torch.compile relies on
    cube = torch.from_numpy(rng.normal(size=(1, 6, 2, 3, 3))).requires_grad_(True)
    dirs = torch.from_numpy(rng.normal(size=(1, 7, 3)))
    torch.library.opcheck(ops._sample_cube, (cube, dirs, 0))
    erp = torch.from_numpy(rng.normal(size=(1, 2, 4, 8))).requires_grad_(True)
    uv = torch.from_numpy(rng.uniform(-1, 1, size=(1, 7, 2)))
    torch.library.opcheck(ops._sample_erp, (erp, uv, 1))
