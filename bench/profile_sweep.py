"""One cooperative sweep forward per kernel variant at ERP 96x256, C=128, G=8, D=48, B=1, V=1
(float32, rotated pose), forward and backward, each launched twice (the first loads the module): a target for Nsight
Compute, e.g. `ncu --clock-control none -k regex:coop --section SpeedOfLight --section Occupancy
--section WarpStateStats --section MemoryWorkloadAnalysis python3 bench/profile_sweep.py` (every
second report is the warm launch). Name variants to run only those: `... profile_sweep.py texel`."""

from __future__ import annotations

import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gpu_sweep import features, random_pose  # noqa: E402

from fova_warp.ops import sweep as sweep_ops  # noqa: E402
from fova_warp.ops.sweep import reciprocal_tangent_distances, sweep_with  # noqa: E402


def main() -> None:
    gen = torch.Generator().manual_seed(3)
    ref, src = features(False, 1, 1, 128, 96, 256, torch.float32, gen, channels_last=True)
    ref.requires_grad_()
    src.requires_grad_()
    pose = random_pose(1, 1, gen).cuda()
    dist = reciprocal_tangent_distances(0.5, 100.0, 48).cuda()
    variants = {
        "shuffle": {"table": False, "quad": False, "reuse": False, "texel": False},
        "table": {"table": True, "quad": False, "reuse": False, "texel": False},
        "quad": {"table": True, "quad": True, "reuse": False, "texel": False},
        "quad+reuse": {"table": False, "quad": True, "reuse": True, "texel": False},
        "texel": {"table": False, "quad": True, "reuse": True, "texel": True},
    }
    for name in sys.argv[1:] or list(variants):
        variant = variants[name]
        sweep_ops.COOP_VARIANT.update(variant)
        for _ in range(2):
            vol, _ = sweep_with(ref, src, pose, dist, groups=8, impl="coop")
            vol.sum().backward()
        torch.cuda.synchronize()
        print("ran", variant, flush=True)


if __name__ == "__main__":
    main()
