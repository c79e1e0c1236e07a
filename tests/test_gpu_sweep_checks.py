"""bench/gpu_sweep.py's masked checks, run on the CPU with the generic kernel: well posed where
float32 and float64 geometry see a point through different taps, and still able to fail."""

from __future__ import annotations

import pathlib
import sys

import pytest
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "bench"))
import gpu_sweep  # noqa: E402


@pytest.fixture
def on_cpu(monkeypatch):
    monkeypatch.setattr(gpu_sweep, "DEV", torch.device("cpu"))
    monkeypatch.setattr(gpu_sweep, "poison", lambda: None)  # a 1 GiB NaN block is for the GPU's allocator


def _first_cube_case_inputs() -> torch.Generator:
    """The generator as check_all leaves it before its first masked cube case (--grads-only): the
    draw on which the H100 run of 2026-12-14 met a point whose source row was 8.999999981 texels.
    (It repeats check_masked's ERP draws; were they to change, the test below that the draw holds
    a flip would fail rather than pass on other inputs.)"""
    gen = torch.Generator().manual_seed(1)
    h, w = gpu_sweep.CHECK_HW[False]
    for v, per_view in ((2, False), (1, False), (2, True)):  # the ERP cases' draws
        gpu_sweep.random_pose(2, v, gen)
        gpu_sweep.features(False, 2, v, 128, h, w, torch.float64, gen)
        torch.rand((2, v, h, w), generator=gen)
        torch.randn(((2, v) if per_view else (2,)) + (8, 40, h, w), generator=gen)
    return gen


def test_masked_check_leaves_out_tap_flips_and_passes_float32_geometry(on_cpu, monkeypatch):
    dist = gpu_sweep.reciprocal_tangent_distances(0.5, 50.0, 40, dtype=torch.float64)
    failed = gpu_sweep.check_masked(True, 2, "gwc", False, _first_cube_case_inputs(), dist, impl="generic")
    assert failed == []
    # the draw does hold a flip: with nothing left out the same check fails, as it did on the H100
    monkeypatch.setattr(gpu_sweep, "TIE_TEXELS", 0.0)
    monkeypatch.setattr(gpu_sweep, "TIE_FACE", 0.0)
    failed = gpu_sweep.check_masked(True, 2, "gwc", False, _first_cube_case_inputs(), dist, impl="generic")
    assert failed == ["cube V=2 gwc masked float32 grad"]


def test_masked_check_fails_on_a_wrong_column(on_cpu, monkeypatch):
    real = gpu_sweep.sweep_with

    def one_column_off(ref, *args, **kwargs):
        vol, valid = real(ref, *args, **kwargs)
        if ref.dtype != torch.float64:  # the checked precision, not the reference
            vol = vol.clone()
            vol[..., 0, 3] *= 0.99
        return vol, valid

    monkeypatch.setattr(gpu_sweep, "sweep_with", one_column_off)
    dist = gpu_sweep.reciprocal_tangent_distances(0.5, 50.0, 40, dtype=torch.float64)
    failed = gpu_sweep.check_masked(True, 2, "gwc", False, _first_cube_case_inputs(), dist, impl="generic")
    assert "cube V=2 gwc masked float32 grad" in failed


def test_stable_points_flags_a_point_on_a_texel_centre():
    # a source straight ahead of the reference ray through ERP pixel (row 3, col 5) at every
    # distance: the point projects onto that pixel's centre, a tap flip by construction
    h, w = 8, 16
    pose = torch.eye(4, dtype=torch.float64)[None, None]
    dist = torch.tensor([1.0, 2.0], dtype=torch.float64)
    ok = gpu_sweep.stable_points(False, h, w, pose, dist, per_view=False)
    assert ok.shape == (1, 1, 2, h, w)
    assert not ok.any()  # with no motion every pixel lands on its own centre
    pose[0, 0, 0, 3] = 0.1234
    ok = gpu_sweep.stable_points(False, h, w, pose, dist, per_view=False)
    assert ok.float().mean() > 0.9
