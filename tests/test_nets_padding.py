"""Cube padding against float64 references (an independent numpy face table and the cube sampler),
ERP wrap of the padding-aware layers, and culled faces."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from factories import face_axes_np

from fova_warp.nets import Conv2d, Conv3d, CubeFaces, CubePadMaps, ErpPadding, MaxPool2d, UpsampleBilinear2d

# docs/conventions.md's cube table, typed once in tests/factories.py apart from the library's: columns
# (image x, image y, optical axis) per face.
FACES = face_axes_np()


def ray_of_texel(face: int, row: int, col: int, w: int) -> np.ndarray:
    """Centre of texel (row, col) of `face`, possibly off the face, on its extended plane."""
    a = (2 * col + 1) / w - 1
    b = (2 * row + 1) / w - 1
    return a * FACES[face, 0] + b * FACES[face, 1] + FACES[face, 2]


def nearest_texel(ray: np.ndarray, w: int) -> tuple[int, int, int]:
    """(face, row, col) a nearest cube lookup returns for `ray` (ties to the lowest face)."""
    score = [float(ray @ FACES[f, 2]) for f in range(6)]
    face = int(np.argmax(score))  # first maximum
    t = ray / score[face]
    a, b = t @ FACES[face, 0], t @ FACES[face, 1]
    col = min(max(int(np.floor((a + 1) * w / 2)), 0), w - 1)
    row = min(max(int(np.floor((b + 1) * w / 2)), 0), w - 1)
    return face, row, col


def reference_cube_pad(cube: np.ndarray, p: int, present: np.ndarray) -> np.ndarray:
    """(M, 6, C, w, w) -> (M, 6, C, w+2p, w+2p), padding from neighbours (zeros where culled)."""
    m, _, c, w, _ = cube.shape
    out = np.zeros((m, 6, c, w + 2 * p, w + 2 * p))
    out[..., p : p + w, p : p + w] = cube
    for f in range(6):
        for r in range(-p, w + p):
            for q in range(-p, w + p):
                if 0 <= r < w and 0 <= q < w:
                    continue
                g, r2, q2 = nearest_texel(ray_of_texel(f, r, q, w), w)
                out[:, f, :, r + p, q + p] = cube[:, g, :, r2, q2] * present[:, g, None]
    return out


def sparse_pad(cube: torch.Tensor, p: int, present: torch.Tensor) -> torch.Tensor:
    faces = CubeFaces(present, CubePadMaps())
    padded, rest = faces.pad(faces.gather(cube), p)
    assert rest == (0, 0)
    return faces.scatter(padded)


@pytest.mark.parametrize(("w", "p"), [(1, 1), (2, 1), (4, 1), (5, 2), (8, 3), (7, 1)])
def test_cube_pad_matches_float64_face_table_reference_at_every_edge_and_corner(rng, w, p):
    cube = rng.standard_normal((2, 6, 3, w, w))
    present = np.ones((2, 6), dtype=bool)
    got = sparse_pad(torch.from_numpy(cube), p, torch.from_numpy(present)).numpy()
    np.testing.assert_array_equal(got, reference_cube_pad(cube, p, present))


def on_texel_boundary(ray: np.ndarray, w: int) -> bool:
    """Whether the nearest lookup of `ray` is an exact tie between two texels of one face."""
    face = int(np.argmax([ray @ FACES[f, 2] for f in range(6)]))
    t = ray / (ray @ FACES[face, 2])
    coords = (np.array([t @ FACES[face, 0], t @ FACES[face, 1]]) + 1) * w / 2
    return bool(np.any((np.abs(coords - np.round(coords)) < 1e-9) & (coords > 0.5) & (coords < w - 0.5)))


def test_cube_pad_equals_nearest_cube_sampling_at_the_extended_rays(rng):
    sample_cube = pytest.importorskip("fova_warp.ops.sampling").sample_cube
    w, p = 8, 3
    cube = torch.from_numpy(rng.standard_normal((1, 6, 2, w, w)))
    got = sparse_pad(cube, p, torch.ones(1, 6, dtype=torch.bool))[0]
    rings = [(f, r, q) for f in range(6) for r in range(-p, w + p) for q in range(-p, w + p)]
    rings = [(f, r, q) for f, r, q in rings if not (0 <= r < w and 0 <= q < w)]
    # Some rays of the wide ring land exactly between two texels of the neighbour: either is a
    # nearest texel, and rounding in the sampler's normalised rays may pick the other one.
    rings = [(f, r, q) for f, r, q in rings if not on_texel_boundary(ray_of_texel(f, r, q, w), w)]
    assert len(rings) > 0.9 * 6 * ((w + 2 * p) ** 2 - w * w)
    dirs = np.stack([ray_of_texel(f, r, q, w) for f, r, q in rings])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    sampled = sample_cube(cube, torch.from_numpy(dirs)[None], mode="nearest")[0]  # (C, N)
    expected = torch.stack([got[f, :, r + p, q + p] for f, r, q in rings], dim=1)
    torch.testing.assert_close(sampled, expected, rtol=0, atol=0)


def test_cube_pad_edges_are_reciprocal_between_neighbouring_faces():
    """The texel across an edge of face f lies on the neighbour's edge, and the neighbour's texel
    across that edge is back on f: padding is a consistent gluing of the six faces."""
    w = 5
    for f in range(6):
        for r in range(w):
            for q in (-1, w):
                for rr, qq in ((r, q), (q, r)):
                    g, r2, q2 = nearest_texel(ray_of_texel(f, rr, qq, w), w)
                    assert g != f and (r2 in (0, w - 1) or q2 in (0, w - 1))
                    # step off g across the edge nearest to the texel's original side
                    back = [(r2 + dr, q2 + dq) for dr, dq in ((-1, 0), (1, 0), (0, -1), (0, 1))]
                    back = [(a, b) for a, b in back if not (0 <= a < w and 0 <= b < w)]
                    hits = [nearest_texel(ray_of_texel(g, a, b, w), w) for a, b in back]
                    assert (f, min(max(rr, 0), w - 1), min(max(qq, 0), w - 1)) in hits


def test_culled_faces_are_skipped_and_culled_neighbours_pad_with_zeros(rng):
    w, p = 4, 2
    cube = rng.standard_normal((3, 6, 2, w, w))
    present = rng.random((3, 6)) < 0.6
    present[0] = [True, False, True, False, True, True]
    faces = CubeFaces(torch.from_numpy(present), CubePadMaps())
    assert faces.num_faces == present.sum()
    padded, _ = faces.pad(faces.gather(torch.from_numpy(cube)), p)
    assert padded.shape == (present.sum(), 2, w + 2 * p, w + 2 * p)
    dense = faces.scatter(padded).numpy()
    expected = reference_cube_pad(cube, p, present) * present[:, :, None, None, None]
    np.testing.assert_array_equal(dense, expected)
    assert np.abs(expected[0][present[0]]).min(axis=(0, 1)).min() == 0  # some ring is zeroed


def test_cube_pad_maps_are_buffers_that_follow_the_module(rng):
    maps = CubePadMaps([(8, 1), (8, 3)])
    names = {n for n, _ in maps.named_buffers()}
    assert {"face_w8_p1", "texel_w8_p1", "face_w8_p3", "texel_w8_p3"} <= names
    assert maps.state_dict() == {}  # derived data stays out of checkpoints
    maps = maps.double()  # index buffers keep their integer dtype
    assert maps.face_w8_p1.dtype == torch.int64
    face, texel = maps.get(4, 2, torch.device("cpu"))  # built on first use
    assert face.shape == texel.shape == (6, 8 * 8 - 4 * 4) and hasattr(maps, "face_w4_p2")


def test_cube_zero_padding_variant_pads_each_face_alone(rng):
    x = torch.from_numpy(rng.standard_normal((6, 3, 4, 4)))
    faces = CubeFaces(torch.ones(1, 6, dtype=torch.bool), CubePadMaps(), cube_padding=False)
    conv = Conv2d(3, 2, 3, bias=True).double()
    torch.testing.assert_close(conv(x, faces), F.conv2d(x, conv.weight, conv.bias, padding=1))


# ------------------------------------------------------------------------------------------- ERP


def wrap(x: torch.Tensor, p: int) -> torch.Tensor:
    return torch.cat([x[..., -p:], x, x[..., :p]], dim=-1)


def test_erp_conv2d_wraps_longitude_and_zero_pads_latitude(rng):
    x = torch.from_numpy(rng.standard_normal((2, 3, 6, 10)))
    for k, s in ((3, 1), (3, 2), (7, 2)):
        conv = Conv2d(3, 4, k, s, bias=True).double()
        p = k // 2
        expected = F.conv2d(wrap(x, p), conv.weight, conv.bias, s, (p, 0))
        torch.testing.assert_close(conv(x, ErpPadding()), expected, rtol=0, atol=1e-12)


def test_erp_conv3d_wraps_longitude_and_zero_pads_latitude_and_hypotheses(rng):
    x = torch.from_numpy(rng.standard_normal((1, 2, 4, 6, 8)))
    conv = Conv3d(2, 3, 3, 2, bias=True).double()
    expected = F.conv3d(wrap(x, 1), conv.weight, conv.bias, 2, (1, 1, 0))
    torch.testing.assert_close(conv(x, ErpPadding()), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("stride", [1, 2])
def test_conv3d_of_one_float32_volume_matches_a_float64_reference_with_gradients(rng, stride):
    """Batch 1 in float32 on a CPU takes oneDNN rather than torch's im2col path: the same function."""
    x = torch.from_numpy(rng.standard_normal((1, 8, 8, 12, 16))).float().requires_grad_()
    conv = Conv3d(8, 16, 3, stride, bias=True)
    out = conv(x, ErpPadding())
    ref_x = x.detach().double().requires_grad_()
    weight, bias = conv.weight.detach().double().requires_grad_(), conv.bias.detach().double().requires_grad_()
    ref = F.conv3d(wrap(ref_x, 1), weight, bias, stride, (1, 1, 0))
    scale = float(ref.detach().abs().max())
    torch.testing.assert_close(out.double(), ref, rtol=0, atol=1e-5 * scale)
    g = torch.from_numpy(rng.standard_normal(ref.shape))
    out.backward(g.float())
    ref.backward(g)
    for got, want in [(x.grad, ref_x.grad), (conv.weight.grad, weight.grad), (conv.bias.grad, bias.grad)]:
        torch.testing.assert_close(got.double(), want, rtol=0, atol=1e-5 * float(want.abs().max()))


def test_erp_max_pool_and_bilinear_upsampling_cross_the_seam(rng):
    x = torch.from_numpy(rng.standard_normal((1, 2, 6, 8)))
    pooled = MaxPool2d(3, 2)(x, ErpPadding())
    torch.testing.assert_close(pooled, F.max_pool2d(wrap(x, 1), 3, 2, (1, 0)))
    up = UpsampleBilinear2d()(x, ErpPadding())
    tiled = F.interpolate(torch.cat([x, x, x], -1), scale_factor=2.0, mode="bilinear", align_corners=False)
    torch.testing.assert_close(up, tiled[..., 16:32], rtol=0, atol=1e-12)
    plain = UpsampleBilinear2d()(x, None)
    torch.testing.assert_close(plain, F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False))


def test_cube_pad_and_scatter_pass_gradients_to_the_source_texels(rng):
    present = torch.tensor([[True, True, False, True, True, True]])
    faces = CubeFaces(present, CubePadMaps())
    x = torch.from_numpy(rng.standard_normal((5, 2, 3, 3))).requires_grad_()
    assert torch.autograd.gradcheck(lambda t: faces.scatter(faces.pad(t, 2)[0]), (x,))
