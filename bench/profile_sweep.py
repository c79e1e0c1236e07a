"""One cooperative sweep forward and backward per forward kind (SweepTuning's texel and quad) at
ERP 96x256, C=128, G=8, D=48, B=1, V=1 (float32, rotated pose), each launched twice (the first
loads the module): a target for Nsight Compute, e.g. `ncu --clock-control none -k regex:coop
--section SpeedOfLight --section Occupancy --section WarpStateStats --section MemoryWorkloadAnalysis
python3 bench/profile_sweep.py` (every second report is the warm launch). Name kinds to run only
those: `... profile_sweep.py texel`."""

from __future__ import annotations

import pathlib
import sys

import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))  # the tests' factories
from factories import features, random_pose  # noqa: E402

from fova_warp.ops.sweep import default_tuning, reciprocal_tangent_distances, sweep_with  # noqa: E402


def main() -> None:
    gen = torch.Generator().manual_seed(3)
    ref, src = features(False, 1, 1, 128, 96, 256, torch.float32, gen, channels_last=True, device="cuda")
    ref.requires_grad_()
    src.requires_grad_()
    pose = random_pose(1, 1, gen).cuda()
    dist = reciprocal_tangent_distances(0.5, 100.0, 48).cuda()
    base = default_tuning(torch.float32, False)
    kinds = {
        "shuffle": base.replace(texel=False, quad=False),
        "quad": base.replace(texel=False),
        "texel": base,
    }
    for name in sys.argv[1:] or list(kinds):
        tuning = kinds[name]
        for _ in range(2):
            vol, _ = sweep_with(ref, src, pose, dist, groups=8, impl="coop", tuning=tuning)
            vol.sum().backward()
        torch.cuda.synchronize()
        print("ran", name, tuning, flush=True)


if __name__ == "__main__":
    main()
