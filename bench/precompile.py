"""Compile the project's Warp kernels for a CUDA architecture ahead of time, on any machine
(NVRTC ships inside warp-lang; no GPU or driver needed), into Warp's kernel cache layout.

    python bench/precompile.py --arch 90 --cache .warp-cache      # then, on the GPU machine:
    WARP_CACHE_PATH=.warp-cache python bench/gpu_sweep.py          # loads instead of compiling

Covers the modules of kernels/ (every declared overload), the cooperative sweep kernels the
op builds under its default tunings and under `bench/gpu_sweep.py --coop`'s, and the gwc pixel
kernels. Prints each module's registers per thread and stack frame (bytes; spills show as frames
larger than the 32-64 bytes of the kernels' small local arrays), read from the cubin: the
resource report that decides occupancy.
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import time


def cubin_resources(path: str) -> dict[str, int | None]:
    """Registers per thread (EIATTR_REGCOUNT) and stack frame (EIATTR_FRAME_SIZE) of a cubin's
    first kernel, from its .nv.info sections (ELF64)."""
    with open(path, "rb") as f:
        b = f.read()
    shoff = struct.unpack_from("<Q", b, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", b, 0x3A)
    secs = [struct.unpack_from("<IIQQQQIIQQ", b, shoff + i * shentsize) for i in range(shnum)]
    strtab = secs[shstrndx][4]
    found: dict[int, int] = {}
    for sec in secs:
        name = b[strtab + sec[0] : b.index(b"\0", strtab + sec[0])]
        if not name.startswith(b".nv.info"):
            continue
        i, end = sec[4], sec[4] + sec[5]
        while i < end:
            fmt, attr = b[i], b[i + 1]
            if fmt == 0x04:  # EIFMT_SVAL: u16 size, then the value
                size = struct.unpack_from("<H", b, i + 2)[0]
                if size == 8:
                    found[attr] = struct.unpack_from("<II", b, i + 4)[1]
                i += 4 + size
            else:
                i += 4
    return {"regs": found.get(0x2F), "frame": found.get(0x11)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--arch", type=int, nargs="+", default=[90], help="CUDA architectures (90: H100/H200)")
    p.add_argument("--cache", default=None, help="kernel cache folder (default: Warp's)")
    p.add_argument("--ptx", action="store_true", help="also write PTX (for drivers that load PTX)")
    p.add_argument("--texel-only", action="store_true", help="skip the pixel kernels")
    args = p.parse_args(argv)
    if args.cache:
        os.environ["WARP_CACHE_PATH"] = os.path.abspath(args.cache)
    import warp as wp

    if args.cache:
        wp.config.kernel_cache_dir = os.path.abspath(args.cache)
    wp.config.quiet = True
    wp.init()
    import torch

    import fova_warp.kernels.cameras  # noqa: F401  (their modules register on import)
    import fova_warp.kernels.render  # noqa: F401
    import fova_warp.kernels.sampling  # noqa: F401
    import fova_warp.kernels.warping  # noqa: F401
    from fova_warp.kernels import sweep as sweep_kernels
    from fova_warp.ops.sweep import cuda as sweep_cuda
    from fova_warp.ops.sweep import default_tuning

    # the cooperative kernels the op launches for the model's features (C=128, G=8 and G=8 with
    # the texel forward off: the quad and shuffle forwards of gpu_sweep.py --coop), per tuning
    labels: dict[str, str] = {}  # module name -> which kernel and tuning
    for dtype in (torch.float16, torch.float32):
        for cube in (False, True):
            base = default_tuning(dtype, cube)
            for tuning in (base, base.replace(texel=False), base.replace(texel=False, quad=False)):
                for kernel in sweep_cuda.coop_kernels(dtype, 128, 8, 0, cube, 4096, tuning):
                    name = kernel.module.name
                    layout = "cube" if cube else "erp"
                    labels.setdefault(name, f"{kernel.key} {str(dtype)[6:]} {layout} {tuning}")

    for width in () if args.texel_only else sweep_kernels.PIX_WIDTHS:  # the gwc pixel kernels (the CPU's default)
        for kernel in sweep_kernels.pixel_kernels(width):
            labels[kernel.module.name] = f"{kernel.key} width {width}"
    for pose_dtype in (wp.float32, wp.float64):  # the op's per-call geometry preparation
        sweep_kernels.geometry_kernel(pose_dtype)
    from warp._src.context import user_modules

    started = time.monotonic()
    failed = []
    for name, module in sorted(user_modules.items()):
        if not module.kernels:
            continue
        for arch in args.arch:
            for use_ptx in (False, True) if args.ptx else (False,):
                t0 = time.monotonic()
                try:
                    paths = wp.compile_aot_module(module, arch=arch, use_ptx=use_ptx)
                except Exception as exc:  # a build error: reported, the other modules go on
                    failed.append(f"{name} sm{arch}: {type(exc).__name__}: {exc}")
                    print(f"{name[-60:]:60s} sm{arch} FAILED ({type(exc).__name__}: {str(exc)[:80]})", flush=True)
                    continue
                res = {} if use_ptx else cubin_resources(str(paths[0]))
                kind = "ptx" if use_ptx else "cubin"
                label = labels.get(name, name[-60:])
                print(f"{label:60s} sm{arch} {kind:5s} {time.monotonic() - t0:5.1f} s {res}", flush=True)
    print(f"compiled in {time.monotonic() - started:.0f} s into {wp.config.kernel_cache_dir}")
    if failed:
        print(f"{len(failed)} module build(s) failed:\n  " + "\n  ".join(failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
