"""Texel-forward experiments on a CUDA machine:

    git show b2e9933:kernels/sweep.py > /tmp/base.py    # a revision to time against, optional
    python bench/texel_study.py --base /tmp/base.py     # --precompile: build the variants (any machine)

ERP 96x256, C=128, G=8, D=48, B=1, V=1, float32 and float16. Each variant is an altered copy of
kernels/sweep.py (`gpu_sweep.load_sweep_copy`) and/or a shared-memory carveout preference set on
its CUDA function, checked against the float64 generic sweep before it is timed (kernel time,
CUPTI), next to the op's texel forward in the same run. The alterations:
  trim      a texel list of 4 taps a hypothesis (ERP only) and no spare rows in the correlation
            table: 3 KB less shared memory a block, so 5 blocks fit a 132 KB carveout
  lockstep  a block barrier before each pixel of a warp, so the block's warps sweep neighbouring
            pixels together and share their texels through L1
  half      a step of 8 texels skips its second 4 where they lie past the round's end (the list's
            padding): 7 % fewer texel loads at the benchmark's pose (27.4 against 29.4 a unit),
            but 1.03-1.07x slower on an H100 (2026-12-14, bench/RESULTS.md)
  round32   32 distinct texels a round instead of the op's 64 (TEX_ROUND); round48: 48. At the
            benchmark's rotated pose 23 % of the units list more than 32 texels, 2.7 % more than
            48 and 1.1 % more than 64 (aligned: 43, 19 and 9 %), and take another blend round
  exact     not an alteration: the kernel's `fast_math` option off (the op's TEXEL_FAST_MATH is
            on: the GPU's approximate trigonometry and division)
VARIANTS holds the next run's list; bench/RESULTS.md (2026-12-14, 04:28, 16:30 and 17:45 UTC) has
the earlier ones.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import sys

import torch
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gpu_sweep import (  # noqa: E402
    kernel_ms,
    launch_forward,
    load_sweep_copy,
    poison_buffers,
    study_error,
    study_inputs,
    study_sets,
)
from precompile import cubin_resources  # noqa: E402

from fova_warp._warp import WP_DTYPE, cuda_driver  # noqa: E402
from fova_warp.kernels import sweep as sweep_kernels  # noqa: E402
from fova_warp.ops import sweep as sweep_ops  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE = os.path.join(HERE, "..", "kernels", "sweep.py")
CARVEOUT = 9  # CU_FUNC_ATTRIBUTE_PREFERRED_SHARED_MEMORY_CARVEOUT (percent of the maximum)


ROUNDS = (32, 48)  # the texels a round of the "roundN" alterations (the op holds TEX_ROUND)
ALTERATIONS = ("trim", "lockstep", "half", *(f"round{n}" for n in ROUNDS), "exact")


def altered(text: str, what: tuple[str, ...]) -> str:
    unknown = set(what) - set(ALTERATIONS)
    if unknown:
        raise ValueError(f"unknown texel-study alterations {sorted(unknown)}; known: {ALTERATIONS}")
    rounds = [n for n in ROUNDS if f"round{n}" in what]
    if len(rounds) > 1:
        raise ValueError(f"one texel-study round size at a time, got {rounds}")

    def sub(old: str, new: str) -> None:
        nonlocal text
        if text.count(old) != 1:
            raise RuntimeError(f"alteration anchor not unique: {old!r}")
        text = text.replace(old, new)

    if "trim" in what:
        sub("TEX_LIST = 8 * TEX_MAX_D", "TEX_LIST = 4 * TEX_MAX_D")
        sub("TEX_ROWS = TEX_ROUND + 8", "TEX_ROWS = TEX_ROUND")
    if "lockstep" in what:
        anchor = "            for jj in range(nq):  # a dynamic loop: unrolled, it spills\n"
        sub(anchor, anchor + "                block_sync()\n")
    if "half" in what:
        anchor = "                                if wp.static(batch == 8):\n"
        start = text.index(anchor) + len(anchor)
        end = text.index("                                if wp.static(loads_first):\n", start)
        body = "".join("    " + line for line in text[start:end].splitlines(True))
        sub(anchor + text[start:end], anchor + "                                    if u0 + 4 < top:\n" + body)
    if rounds:
        sub(f"TEX_ROUND = {sweep_kernels.TEX_ROUND}\n", f"TEX_ROUND = {rounds[0]}\n")
    return text


def set_carveout(kernel, percent: int) -> int:
    hooks = kernel.module.get_kernel_hooks(kernel, wp.get_device("cuda:0"))
    return cuda_driver().cuFuncSetAttribute(ctypes.c_void_p(hooks.forward), CARVEOUT, ctypes.c_int(percent))


# (alterations, min_blocks, batch, loads_first, carveout percent or None: the driver's choice);
# "base": the texel forward of the kernels/sweep.py given with --base (another revision), unaltered
VARIANTS = [
    ((), 5, 8, True, None),
    (("exact",), 5, 8, True, None),
    (("round32",), 5, 8, True, None),
    (("exact", "round32"), 5, 8, True, None),
    ((), 0, 8, False, None),
    (("exact", "round32"), 0, 8, False, None),
]


def load_copies(base: str | None = None) -> dict:
    text = open(SOURCE).read()
    copies = {(): None}
    for what in {v[0] for v in VARIANTS if v[0]}:
        if what == ("base",):
            if base is not None:
                copies[what] = load_sweep_copy(open(base).read(), "sweep_base")
            continue
        copy = altered(text, what)  # "exact" alone alters nothing: the op's module serves
        copies[what] = None if copy == text else load_sweep_copy(copy, "sweep_" + "_".join(what))
    return copies


def forward(mod, what: tuple, dtype, min_blocks: int, batch: int, loads_first: bool):
    """A variant's ERP texel forward (C = 128); an earlier revision ("base") lacks `loads_first`.
    "exact" turns off the kernel's own `fast_math` option (the op's setting otherwise), not a text
    alteration."""
    if what == ("base",):
        return mod.texel_forward(dtype, 4, False, min_blocks, batch)
    fast_math = sweep_ops.TEXEL_FAST_MATH and "exact" not in what
    return mod.texel_forward(dtype, 4, False, min_blocks, batch, fast_math, loads_first)


def precompile(base: str | None) -> None:
    """Build every variant's module for sm_90 into Warp's kernel cache (WARP_CACHE_PATH; any machine)."""
    for what, copy in load_copies(base).items():
        mod = copy or sweep_kernels
        for dtype in (wp.float32, wp.float16):
            for w, mb, batch, first, _ in VARIANTS:
                if w == what:
                    kernel = forward(mod, what, dtype, mb, batch, first)
                    path = wp.compile_aot_module(kernel.module, arch=90, use_ptx=False)[0]
                    print(what, dtype.__name__, mb, batch, cubin_resources(str(path)), flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description="Texel-forward variants, checked and timed in one run (CUDA).")
    ap.add_argument("--base", default=None, help="another kernels/sweep.py, timed as 'base'")
    ap.add_argument("--precompile", action="store_true", help="only build the variants (WARP_CACHE_PATH)")
    args = ap.parse_args()
    if args.precompile:
        precompile(args.base)
        return 0
    if not torch.cuda.is_available():
        print("texel_study.py times CUDA kernels: no CUDA device here (--precompile builds them anywhere)")
        return 2
    copies = load_copies(args.base)
    gen = torch.Generator().manual_seed(3)
    st = study_inputs(gen)
    failures = 0
    print(f"device {torch.cuda.get_device_name(0)}  warp {wp.__version__}", flush=True)
    for rnd in range(2):
        for dtype in (torch.float32, torch.float16):
            sets, out, valid = study_sets(st, dtype, gen)
            tol = 1e-4 if dtype == torch.float32 else 2e-3
            for what, mb, batch, first, carve in VARIANTS:
                if what not in copies:
                    continue
                fwd = forward(copies[what] or sweep_kernels, what, WP_DTYPE[dtype], mb, batch, first)

                def run(i, fwd=fwd, sets=sets, out=out, valid=valid):
                    launch_forward(fwd, *sets[i], st.rot, st.trans, st.dview, st.flags, out, valid)

                run(0)  # loads the module, so its function exists
                torch.cuda.synchronize()
                rc = set_carveout(fwd, -1 if carve is None else carve)  # -1: no preference
                poison_buffers(out, valid)
                run(0)
                err = study_error(st, out, valid)
                tf = kernel_ms(run, ("texel_fwd",), iters=12)["texel_fwd"]
                ok = err < tol
                failures += not ok
                name = "+".join(what) or "op's"
                print(
                    f"round {rnd} {str(dtype)[6:]:8s} {name:15s} ({mb}, {batch}, {first!s:5}) carveout "
                    f"{'driver' if carve is None else carve:>6} (rc {rc}): {tf * 1e3:7.1f} us  rel err {err:.1e}"
                    f"{'' if ok else '  FAILED'}",
                    flush=True,
                )
    print("checks: all passed" if not failures else f"checks: {failures} FAILED")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
