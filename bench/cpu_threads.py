"""How the CPU sweep scales with host threads: build_cost_volume (on the CPU, gwc runs the pixel
kernels, one sweep split over torch.get_num_threads() host threads) against the naive torch
sweep (tests/twins.py, its grid precomputed) at the same thread count, forward and
forward+backward, for each thread count given. Shapes: the pytest benchmark's (ERP 32x64, C=32,
G=8, D=16, B=1, V=1) and the default training job's sweep (ERP 48x96, C=128, G=8, D=32, B=2,
V=1). Prints one markdown table (min and median ms of --iters calls).

    python bench/cpu_threads.py --threads 1 2 4 8 16
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests"))  # the twins

from twins import naive_cost_volume, sampling_grid  # noqa: E402

from fova_warp.ops.sweep import inverse_distances, sweep_with  # noqa: E402

SHAPES = {  # name: (B, C, H, W, D)
    "bench ERP 32x64 C=32 D=16 B=1": (1, 32, 32, 64, 16),
    "training ERP 48x96 C=128 D=32 B=2": (2, 128, 48, 96, 32),
}
G = 8


def inputs(b: int, c: int, h: int, w: int, d: int):
    gen = torch.Generator().manual_seed(0)
    ref = torch.randn((b, c, h, w), generator=gen)
    src = torch.randn((b, 1, c, h, w), generator=gen)
    pose = torch.eye(4, dtype=torch.float64).repeat(b, 1, 1, 1)
    for i in range(b):
        q, _ = torch.linalg.qr(torch.randn(3, 3, dtype=torch.float64, generator=gen))
        pose[i, 0, :3, :3] = q * torch.det(q)
    pose[:, 0, :3, 3] = torch.tensor([0.3, -0.1, 0.2], dtype=torch.float64)
    dist = inverse_distances(0.5, 50.0, d)
    return ref, src, pose, dist, sampling_grid(False, h, w, pose.float(), dist)


def calls(b: int, c: int, h: int, w: int, d: int) -> list:
    """The fused forward, naive forward, fused forward+backward and naive forward+backward."""
    ref, src, pose, dist, grid = inputs(b, c, h, w, d)
    r, s = ref.clone().requires_grad_(True), src.clone().requires_grad_(True)
    seed = torch.randn((b, G, d, h, w))
    return [
        lambda: sweep_with(ref, src, pose, dist, groups=G),
        lambda: naive_cost_volume(ref, src, grid, d, G, "gwc", None),
        lambda: torch.autograd.grad(sweep_with(r, s, pose, dist, groups=G)[0], (r, s), seed),
        lambda: torch.autograd.grad(naive_cost_volume(r, s, grid, d, G, "gwc", None), (r, s), seed),
    ]


def timed(fn, iters: int) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(iters):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    times.sort()
    return 1e3 * times[0], 1e3 * times[len(times) // 2]


def positive(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=positive, nargs="+", default=[1, 2, os.cpu_count() or 1])
    parser.add_argument("--iters", type=positive, default=15)
    args = parser.parse_args()
    print(f"# CPU sweep by host threads: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}")  # fmt: skip
    print("| shape | threads | fused fwd | naive fwd | x | fused fwd+bwd | naive fwd+bwd | x |")
    print("|---|---|---|---|---|---|---|---|")
    for name, shape in SHAPES.items():
        for n in args.threads:
            torch.set_num_threads(n)
            row = [timed(f, args.iters) for f in calls(*shape)]
            cells = [f"{lo:.2f} / {mid:.2f}" for lo, mid in row]
            print(
                f"| {name} | {n} | {cells[0]} | {cells[1]} | {row[1][1] / row[0][1]:.2f} | {cells[2]} | {cells[3]} "
                f"| {row[3][1] / row[2][1]:.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
