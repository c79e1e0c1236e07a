"""The canonical representations' direction math against float64 numpy formulas."""

from __future__ import annotations

import numpy as np
import warp as wp
from factories import face_axes_np

from fova_warp.kernels import spherical as sph

FACE_AXES = face_axes_np()  # rows: image x, image y, optical axis (tests/factories.py)


@wp.kernel
def _roundtrip(
    d: wp.array(dtype=wp.vec3d),
    # outputs
    uv: wp.array(dtype=wp.vec2d),
    erp_back: wp.array(dtype=wp.vec3d),
    face: wp.array(dtype=int),
    ab: wp.array(dtype=wp.vec2d),
    cube_back: wp.array(dtype=wp.vec3d),
):
    i = wp.tid()
    uv[i] = sph.erp_dir_to_uv(d[i])
    erp_back[i] = sph.erp_uv_to_dir(uv[i])
    f, a = sph.cube_dir_to_face_uv(d[i])
    face[i] = f
    ab[i] = a
    cube_back[i] = sph.cube_face_uv_to_dir(f, a)


@wp.kernel
def _wrap_edges(
    w: int,
    # outputs
    out: wp.array3d(dtype=int),
):
    f, k, side = wp.tid()
    x = k
    y = -1
    if side == 1:
        y = w
    elif side == 2:
        x = -1
        y = k
    elif side == 3:
        x = w
        y = k
    f2, x2, y2 = sph.cube_wrap_edge_texel(f, x, y, w, wp.float64(0.0))
    out[f, k * 4 + side, 0] = f2
    out[f, k * 4 + side, 1] = x2
    out[f, k * 4 + side, 2] = y2


def _run_roundtrip(d: np.ndarray):
    n = len(d)
    outs = [
        wp.zeros(n, dtype=wp.vec2d, device="cpu"),
        wp.zeros(n, dtype=wp.vec3d, device="cpu"),
        wp.zeros(n, dtype=int, device="cpu"),
        wp.zeros(n, dtype=wp.vec2d, device="cpu"),
        wp.zeros(n, dtype=wp.vec3d, device="cpu"),
    ]
    wp.launch(_roundtrip, dim=n, inputs=[wp.array(d, dtype=wp.vec3d, device="cpu")], outputs=outs, device="cpu")
    return [o.numpy() for o in outs]


def test_erp_matches_float64_formula_and_round_trips(rng):
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    uv, back, *_ = _run_roundtrip(d)
    np.testing.assert_allclose(uv[:, 0], np.arctan2(d[:, 0], d[:, 2]) / np.pi, atol=1e-12)
    np.testing.assert_allclose(uv[:, 1], 2 * np.arccos(-d[:, 1]) / np.pi - 1, atol=1e-12)
    np.testing.assert_allclose(back, d, atol=1e-12)


def test_erp_orientation_row0_up_centre_forward():
    d = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    uv, *_ = _run_roundtrip(d)
    np.testing.assert_allclose(uv[0, 1], -1.0, atol=1e-12)  # up is the top row
    np.testing.assert_allclose(uv[1], [0.0, 0.0], atol=1e-12)  # forward is the centre
    np.testing.assert_allclose(uv[2], [0.5, 0.0], atol=1e-12)  # right is right of centre
    np.testing.assert_allclose(uv[3, 0], -1.0, atol=1e-12)  # the back meridian is u = -1


def test_cube_faces_follow_design_table_and_round_trip(rng):
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    _, _, face, ab, back = _run_roundtrip(d)
    cos = np.einsum("nk,fk->nf", d, FACE_AXES[:, 2, :])
    expect_face = np.argmax(cos, axis=1)
    np.testing.assert_array_equal(face, expect_face)
    z = np.einsum("nk,nk->n", d, FACE_AXES[face, 2, :])
    np.testing.assert_allclose(ab[:, 0], np.einsum("nk,nk->n", d, FACE_AXES[face, 0, :]) / z, atol=1e-12)
    np.testing.assert_allclose(ab[:, 1], np.einsum("nk,nk->n", d, FACE_AXES[face, 1, :]) / z, atol=1e-12)
    np.testing.assert_allclose(back, d, atol=1e-12)


def test_cube_ties_go_to_lowest_face_index():
    d = np.array([[1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [-1.0, 0.0, -1.0], [1.0, -1.0, 1.0]])
    _, _, face, _, _ = _run_roundtrip(d / np.linalg.norm(d, axis=1, keepdims=True))
    np.testing.assert_array_equal(face, [0, 3, 1, 0])


def test_cube_edge_wrap_lands_on_every_neighbour_border_texel_once_per_edge():
    w = 8
    out = wp.zeros((6, 4 * w, 3), dtype=int, device="cpu")
    wp.launch(_wrap_edges, dim=(6, w, 4), inputs=[w], outputs=[out], device="cpu")
    res = out.numpy().reshape(-1, 3)
    # every target is an edge texel of another face, and all 6*4*w targets are distinct
    assert np.all((res[:, 1] == 0) | (res[:, 1] == w - 1) | (res[:, 2] == 0) | (res[:, 2] == w - 1))
    # each border texel is reached once per edge it lies on: corners twice, the rest once
    targets, counts = np.unique(res, axis=0, return_counts=True)
    assert len(targets) == 6 * (4 * w - 4)
    corner = np.isin(targets[:, 1], [0, w - 1]) & np.isin(targets[:, 2], [0, w - 1])
    np.testing.assert_array_equal(counts, np.where(corner, 2, 1))
    src_face = np.repeat(np.arange(6), 4 * w)
    assert np.all(res[:, 0] != src_face)
