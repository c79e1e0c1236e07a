"""The masked sweep checks (tests/twins.py, run by bench/gpu_sweep.py on the GPU), here on the CPU
with the generic kernel: passing with no point left out on a draw that holds a point a rounding
error from a texel centre, and still able to fail."""

from __future__ import annotations

import torch
import twins
from factories import features, masked_case, random_pose

from fova_warp.ops.sweep import reciprocal_tangent_distances, sweep_with

CHECK_HW = {False: (32, 64), True: (16, 16)}  # bench/gpu_sweep.py's ERP (H, W) and cube (W, W)


def _first_cube_case_inputs() -> torch.Generator:
    """The generator as check_all leaves it before its first masked cube case (--grads-only): the
    draw on which a GPU run of the checks met a point whose source row was 8.999999981 texels.
    (It repeats check_masked's ERP draws; were they to change, the test below that the draw holds
    a flip would fail rather than pass on other inputs.)"""
    gen = torch.Generator().manual_seed(1)
    h, w = CHECK_HW[False]
    for v, per_view in ((2, False), (1, False), (2, True)):  # the ERP cases' draws
        random_pose(2, v, gen)
        features(False, 2, v, 128, h, w, torch.float64, gen)
        torch.rand((2, v, h, w), generator=gen)
        torch.randn(((2, v) if per_view else (2,)) + (8, 40, h, w), generator=gen)
    return gen


def _check_first_cube_case(sweep=sweep_with) -> list[str]:
    gen = _first_cube_case_inputs()
    dist = reciprocal_tangent_distances(0.5, 50.0, 40, dtype=torch.float64)
    case = masked_case(True, 2, gen, CHECK_HW[True])
    return twins.check_masked(True, "gwc", False, gen, dist, case, sweep, impl="generic")


def test_masked_check_passes_at_every_point_on_a_draw_with_a_tap_flip():
    # float32 geometry once saw that point through other taps than float64 did, so the check had to
    # leave such points out; with the geometry float64 in every dtype it passes at every point
    assert _check_first_cube_case() == []


def test_masked_check_fails_on_a_wrong_column():
    def one_column_off(ref, *args, **kwargs):
        vol, valid = sweep_with(ref, *args, **kwargs)
        if ref.dtype != torch.float64:  # the checked precision, not the reference
            vol = vol.clone()
            vol[..., 0, 3] *= 0.99
        return vol, valid

    failed = _check_first_cube_case(one_column_off)
    assert "cube V=2 gwc masked float32 grad" in failed
