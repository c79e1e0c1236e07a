"""Does the texel forward lose time to its last, partial wave of blocks? On a CUDA machine:

    python bench/tail_study.py

Times the op's forward kernel (CUPTI) at ERP H x 256, C=128, G=8, D=48, B=1, V=1, float32 and
float16, for heights whose block counts fill a whole number of waves and heights that leave the
last wave nearly empty (a wave: the blocks the driver's occupancy calculator says fit at once,
`fova_warp._warp.resident_blocks`), each with whole-tile blocks and with the op's balanced
schedule (`ops.sweep.texel_schedule`, `TEXEL_BALANCE`), alternating in the same run; the two
schedules' volumes and masks must be identical (each pixel's arithmetic does not depend on which
block sweeps it).

    python bench/tail_study.py --schedules

instead times other schedules at H = 96: whole tiles for the first `full` waves, blocks of 1-3
quads for the rest (full = 0: every block short), against the op's, alternating."""

from __future__ import annotations

import math
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gpu_sweep import features, kernel_ms, random_pose  # noqa: E402

from fova_warp._warp import resident_blocks  # noqa: E402
from fova_warp.kernels import sweep as sweep_kernels  # noqa: E402
from fova_warp.ops import sweep as sweep_ops  # noqa: E402
from fova_warp.ops.sweep import reciprocal_tangent_distances, sweep_with  # noqa: E402

HEIGHTS = (82, 83, 96, 103, 124, 165)


def schedule_study(pose, dist, gen, chunks: int) -> None:
    """Forced (big, small_quads) schedules at ERP 96x256 against the op's, same inputs."""
    h = 96
    tiles = math.ceil(h * 256 / sweep_kernels.TEX_TILE)
    own = sweep_ops.texel_schedule
    for dtype in (torch.float32, torch.float16):
        kernel = sweep_ops._coop_kernels(dtype, 128, 8, 0, False, h * 256)[0]
        slots = resident_blocks(kernel, torch.device("cuda", 0), sweep_kernels.COOP_BLOCK)
        if slots is None:
            raise SystemExit("the driver's occupancy calculator did not answer (libcuda.so.1)")
        ref, src = features(False, 1, 1, 128, h, 256, dtype, gen, channels_last=True)

        def fwd(_set, ref=ref, src=src):
            with torch.no_grad():
                return sweep_with(ref, src, pose, dist, groups=8, impl="coop")

        plans = {"op": own(chunks, tiles, slots)}
        for full in range(0, chunks * tiles // slots + 1):
            big = full * slots
            if big >= chunks * tiles:
                continue
            for quads in (1, 2, 3):
                small = sweep_ops.texel_small_blocks(chunks, tiles, big, quads)
                plans[f"{full} waves + {quads}q"] = (big + small, big, quads)
        times = {k: [] for k in plans}
        first = None
        for _ in range(2):
            for name, plan in plans.items():
                sweep_ops.texel_schedule = lambda *a, plan=plan: plan
                out = fwd(0)
                if first is None:
                    first = out
                elif not (torch.equal(out[0], first[0]) and torch.equal(out[1], first[1])):
                    raise SystemExit(f"schedule {name} changed the volume")
                times[name].append(kernel_ms(fwd, ("texel_fwd",), iters=20)["texel_fwd"] * 1e3)
        sweep_ops.texel_schedule = own
        base = min(times["op"])
        for name, ts in times.items():
            print(
                f"| {dtype} | {name} | {plans[name]} | "
                + " / ".join(f"{t:.1f}" for t in ts)
                + f" | {base / min(ts):.3f} |",
                flush=True,
            )


def main() -> None:
    if not torch.cuda.is_available():
        raise SystemExit("tail_study.py needs a CUDA device")
    props = torch.cuda.get_device_properties(0)
    gen = torch.Generator().manual_seed(5)
    pose = random_pose(1, 1, gen)
    dist = reciprocal_tangent_distances(0.5, 100.0, 48).cuda()
    chunks = 2  # D = 48 in chunks of 24 (TEX_MAX_D)
    if "--schedules" in sys.argv[1:]:
        schedule_study(pose, dist, gen, chunks)
        return
    rows = []
    for dtype in (torch.float32, torch.float16):
        kernel = sweep_ops._coop_kernels(dtype, 128, 8, 0, False, 96 * 256)[0]
        slots = resident_blocks(kernel, torch.device("cuda", 0), sweep_kernels.COOP_BLOCK)
        if slots is None:
            raise SystemExit("the driver's occupancy calculator did not answer (libcuda.so.1)")
        name = "f32" if dtype == torch.float32 else "f16"
        print(f"{props.name}, {name}: {props.multi_processor_count} SMs, {slots} blocks a wave", flush=True)
        for h in HEIGHTS:
            ref, src = features(False, 1, 1, 128, h, 256, dtype, gen, channels_last=True)

            def fwd(_set, ref=ref, src=src):
                with torch.no_grad():
                    return sweep_with(ref, src, pose, dist, groups=8, impl="coop")

            tiles = math.ceil(h * 256 / sweep_kernels.TEX_TILE)
            blocks, big, small = sweep_ops.texel_schedule(chunks, tiles, slots)
            times = {False: [], True: []}
            outs = {}
            for _ in range(2):  # alternating, twice
                for balance in (False, True):
                    sweep_ops.TEXEL_BALANCE = balance
                    outs[balance] = fwd(0)
                    times[balance].append(kernel_ms(fwd, ("texel_fwd",), iters=20)["texel_fwd"] * 1e3)
            same = torch.equal(outs[False][0], outs[True][0]) and torch.equal(outs[False][1], outs[True][1])
            waves = chunks * tiles / slots
            rows.append(
                f"| {name} | {h} | {chunks * tiles} | {waves:.2f} | "
                + " / ".join(f"{t:.1f}" for t in times[False])
                + f" | {blocks} ({big} + {blocks - big} of {small} quads) | "
                + " / ".join(f"{t:.1f}" for t in times[True])
                + f" | {min(times[False]) / min(times[True]):.3f} | {same} |"
            )
            print(rows[-1], flush=True)
    sweep_ops.TEXEL_BALANCE = True
    print("| dtype | H | tile blocks | waves | whole tiles us | balanced blocks | balanced us | x | same output |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
