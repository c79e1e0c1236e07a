"""Where the op's time goes beyond its kernels, on a CUDA machine: `python bench/op_overhead.py`.

ERP 96x256, C=128, G=8, D=48, B=1, V=1, float32, channels-last features. Times the op's forward and
forward+backward (CUDA events around loops of calls, as bench/gpu_sweep.py does) next to the
kernels alone (CUPTI), the host time of one call, the round trip of the value checks' pinned
verdict, then profiles the host side of the calls (cProfile)."""

from __future__ import annotations

import cProfile
import io
import os
import pstats
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gpu_sweep import features, kernel_ms, median_ms, random_pose  # noqa: E402

from fova_warp.ops import sweep as sweep_ops  # noqa: E402
from fova_warp.ops.sweep import default_tuning, reciprocal_tangent_distances, sweep_with  # noqa: E402


def main() -> None:
    gen = torch.Generator().manual_seed(3)
    sets = []
    for _ in range(3):
        r, s = features(False, 1, 1, 128, 96, 256, torch.float32, gen, channels_last=True)
        sets.append((r.requires_grad_(), s.requires_grad_()))
    pose = random_pose(1, 1, gen)
    dist = reciprocal_tangent_distances(0.5, 100.0, 48).cuda()
    seed = torch.randn((1, 8, 48, 96, 256), generator=gen).cuda()

    def fwd(i):
        with torch.no_grad():
            return sweep_with(sets[i][0], sets[i][1], pose, dist, groups=8, impl="coop")[0]

    def fb(i):
        sweep_with(sets[i][0], sets[i][1], pose, dist, groups=8, impl="coop")[0].backward(seed)

    print(f"tuning {default_tuning(torch.float32, False)} ({sweep_ops.__file__})", flush=True)
    for _ in range(3):
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        for _ in range(100):
            buf = torch.empty(2, dtype=torch.bool, pin_memory=True)
            buf.copy_(torch.zeros(2, dtype=torch.bool, device="cuda"), non_blocking=True)
            ev = torch.cuda.Event()
            ev.record()
            ev.synchronize()
        print(f"pinned verdict round trip {1e6 * (time.perf_counter() - t0) / 100:.1f} us", flush=True)
    k = kernel_ms(fb, ("coop_fwd", "coop_bwd", "texel_fwd"))
    print(f"kernels: fwd {(k['coop_fwd'] + k['texel_fwd']) * 1e3:.1f} us  bwd {k['coop_bwd'] * 1e3:.1f} us", flush=True)
    for _ in range(2):
        tf = median_ms(fwd, 3)
        tfb = median_ms(fb, 3)
        # host time of one call while the GPU is idle
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        fwd(0)
        t1 = time.perf_counter()
        torch.cuda.synchronize()
        t2 = time.perf_counter()
        fb(0)
        t3 = time.perf_counter()
        torch.cuda.synchronize()
        print(
            f"op fwd {tf:.3f} ms  fwd+bwd {tfb:.3f} ms  host of one fwd {1e3 * (t1 - t0):.3f} ms, "
            f"of one fwd+bwd {1e3 * (t3 - t2):.3f} ms",
            flush=True,
        )
    for i in range(5):
        fb(i % 3)
    torch.cuda.synchronize()
    prof = cProfile.Profile()
    prof.enable()
    for i in range(50):
        fb(i % 3)
    torch.cuda.synchronize()
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(30)
    print("--- cProfile, 50 forward+backward calls")
    print(buf.getvalue()[-6000:])
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(15)
    print(buf.getvalue()[-3500:])


if __name__ == "__main__":
    main()
