"""Where the texel forward's time goes, on a CUDA machine: `python bench/texel_diag.py`.

Times (CUPTI, kernel only) copies of kernels.sweep's texel forward with one part removed, each with
and without approximate trigonometry, at ERP 96x256, C=128, G=8, D=48, B=1, V=1, float32:
  base        the kernel as shipped;
  const_taps  no projection: every hypothesis taps a fixed 2x2 footprint near its pixel (about
              as many distinct texels a pixel as the benchmark's pose gives);
  no_loop     no texel correlations (the distinct-texel loop runs zero times).
A diagnostic: the altered kernels compute wrong volumes by construction, only their times count.
The copies are compiled from a temporary module file outside the source tree.
"""

import os
import sys
import tempfile

import torch
import warp as wp

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from gpu_sweep import features, kernel_ms, launch_forward, load_sweep_copy, random_pose  # noqa: E402

from fova_warp.ops.sweep import reciprocal_tangent_distances  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
base = open(os.path.join(HERE, "..", "kernels", "sweep.py")).read()
i = base.index("def texel_forward(")
fwd_start = base.index("    def texel_fwd(", i)
fwd_end = base.index("    texel_fwd.module.options", fwd_start)
exps = {
    "base": [],
    "const_taps": [
        (
            """                        if wp.static(not cube_map):
                            seen, faces, texels, w, corner = erp_view_taps_lean(
                                rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
                            )
                        else:
                            seen, faces, texels, w, corner = view_taps(
                                rep, rot[bv], trans[bv], point, width, height, src_valid, srow, has_valid
                            )
                        live = seen and lane < nd""",
            """                        seen = lane < nd
                        faces = vec8i()
                        x0 = p + lane / 2
                        texels = vec8i(x0 % npix, (x0 + 1) % npix, (x0 + 256) % npix, (x0 + 257) % npix, 0, 0, 0, 0)
                        w = wp.vec4f(0.25 + point[0] * 0.0, 0.25, 0.25, 0.25)
                        corner = False
                        live = seen and lane < nd""",
        )
    ],
    "no_loop": [
        ("for u0 in range(base, top, wp.static(batch)):", "for u0 in range(base, wp.min(top, base), wp.static(batch)):")
    ],
}


def variants():
    """(name, fast_math, forward kernel) for each diagnostic copy."""
    for name, reps in exps.items():
        for fm in (False, True):
            s = base
            seg = s[fwd_start:fwd_end]
            for a, b in reps:
                assert a in seg, (name, a)
                seg = seg.replace(a, b)
            mod = load_sweep_copy(s[:fwd_start] + seg + s[fwd_end:], f"texel_diag_{name}_{int(fm)}")
            f = mod.texel_forward(wp.float32, 4, False, 5, 8, loads_first=True)  # the op's float32 ERP settings
            f.module.options["fast_math"] = fm
            yield name, fm, f


def main() -> None:
    if "--compile-only" in sys.argv:  # build the copies for sm_90, no GPU needed
        for name, fm, f in variants():
            wp.compile_aot_module(f.module, arch=90, use_ptx=False, module_dir=tempfile.mkdtemp())
            print(f"built {name} fast_math={fm}", flush=True)
        return
    gen = torch.Generator().manual_seed(3)
    c, g, d, h, w = 128, 8, 48, 96, 256
    dist = reciprocal_tangent_distances(0.5, 100.0, d).cuda()
    pose = random_pose(1, 1, gen)
    rot = pose[:, :, :3, :3].float().reshape(1, 3, 3).contiguous()
    trans = pose[:, :, :3, 3].float().reshape(1, 3).contiguous()
    dview = dist.view(1, 1, d, 1).expand(1, 1, d, h * w)
    r, s_ = features(False, 1, 1, c, h, w, torch.float32, gen)
    sets = [
        (
            r.permute(0, 2, 3, 1).reshape(1, h * w, c).contiguous(),
            s_.permute(0, 1, 3, 4, 2).reshape(1, h * w, c).contiguous(),
        )
    ] * 3
    out = torch.empty((1, g, d, h * w), device="cuda")
    valid = torch.empty((1, d, h * w), dtype=torch.uint8, device="cuda")
    flags = (False, w, h, g, 0, False)
    for name, fm, f in variants():

        def run(i, f=f):
            launch_forward(f, *sets[i], rot, trans, dview, flags, out, valid)

        t = kernel_ms(run, ("texel_fwd",))["texel_fwd"]
        print(f"diag {name:12s} fast_math={fm}: {t * 1e3:7.1f} us", flush=True)


if __name__ == "__main__":
    main()
