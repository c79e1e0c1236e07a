"""CPU benchmark of build_cost_volume ("fused": on the CPU, gwc runs the pixel kernels, a thread
per pixel with a channel loop per distinct source texel; "generic": the thread-per-hypothesis
kernels; one sweep is split over torch's threads) against the naive torch sweep (tests/twins.py:
grid_sample into the full warped volume, then the group mean; its grid precomputed, and in
"naive+proj" computed in the timing as the fused op does), forward and forward+backward, at a
small shape: ERP 32x64 and cube 6x16x16, C=32, G=8, D=16, B=1, V=1, float32, a random rotation
and translation between the views. `pytest bench/bench_sweep.py --benchmark-only` (torch threads
in the header)."""

from __future__ import annotations

import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))  # the twins

from twins import cube_pad_index, naive_cost_volume, sampling_grid  # noqa: E402

from fova_warp.ops.sweep import inverse_distances, sweep_with  # noqa: E402

C, G, D = 32, 8, 16


def setup(cube: bool):
    gen = torch.Generator().manual_seed(0)
    h, w = (16, 16) if cube else (32, 64)
    shape = (1, 6, C, w, w) if cube else (1, C, h, w)
    ref = torch.randn(shape, generator=gen)
    src = torch.randn((1, 1, *shape[1:]), generator=gen)
    q, _ = torch.linalg.qr(torch.randn(3, 3, dtype=torch.float64, generator=gen))
    pose = torch.eye(4, dtype=torch.float64).repeat(1, 1, 1, 1)
    pose[0, 0, :3, :3] = q * torch.det(q)
    pose[0, 0, :3, 3] = torch.tensor([0.3, -0.1, 0.2], dtype=torch.float64)
    dist = inverse_distances(0.5, 50.0, D)
    grid = sampling_grid(cube, h, w, pose.float(), dist)
    index = cube_pad_index(w) if cube else None
    return ref, src, pose, dist, grid, index


def shape_name(cube: bool) -> str:
    return f"{'cube 6x16x16' if cube else 'ERP 32x64'} C={C} G={G} D={D} B=1 V=1 float32"


def fused(ref, src, pose, dist, impl="auto"):
    return sweep_with(ref, src, pose, dist, groups=G, impl=impl)[0]


def naive(ref, src, grid, index):
    return naive_cost_volume(ref, src, grid, D, G, "gwc", index)


def naive_proj(ref, src, pose, dist, cube, index):
    """The naive sweep computing its sampling grid too (the fused op projects inside)."""
    h, w = ref.shape[-2:]
    return naive(ref, src, sampling_grid(cube, h, w, pose.float(), dist), index)


@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
@pytest.mark.parametrize("impl", ["fused", "generic", "naive", "naive+proj"])
def test_sweep_forward(benchmark, threads, cube, impl):
    ref, src, pose, dist, grid, index = setup(cube)
    # both project in float32: a few 1e-5 apart at the seam
    torch.testing.assert_close(fused(ref, src, pose, dist), naive(ref, src, grid, index), rtol=1e-4, atol=2e-4)
    benchmark.group = f"sweep forward {shape_name(cube)}, torch threads {threads}"
    if impl in ("fused", "generic"):
        benchmark(fused, ref, src, pose, dist, "auto" if impl == "fused" else impl)
    elif impl == "naive":
        benchmark(naive, ref, src, grid, index)
    else:
        torch.testing.assert_close(naive_proj(ref, src, pose, dist, cube, index), naive(ref, src, grid, index))
        benchmark(naive_proj, ref, src, pose, dist, cube, index)


@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
@pytest.mark.parametrize("impl", ["fused", "generic", "naive"])
def test_sweep_forward_backward(benchmark, threads, cube, impl):
    ref, src, pose, dist, grid, index = setup(cube)
    ref.requires_grad_(True)
    src.requires_grad_(True)
    seed = torch.randn_like(fused(ref, src, pose, dist))

    def step():
        if impl == "naive":
            out = naive(ref, src, grid, index)
        else:
            out = fused(ref, src, pose, dist, "auto" if impl == "fused" else impl)
        return torch.autograd.grad(out, (ref, src), seed)

    benchmark.group = f"sweep forward+backward {shape_name(cube)}, torch threads {threads}"
    benchmark(step)
