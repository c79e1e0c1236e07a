"""GPU benchmark of build_cost_volume against the naive torch sweep (run from a checkout on a CUDA
machine, no network): `python bench/gpu_sweep.py`.

First checks the CUDA results (cooperative and generic kernels, float32 and float16, forward
and gradients, seams, masks, per-view) against float64 references on the GPU: the naive torch
sweep (an independent projection and grid_sample) and the generic kernel in float64 (itself
checked against the tests' twin on CPU). Then times, at the paper's sizes (ERP 96x256 and cube
6x64x64, C=128, G=8, D=48, V=1 and 2, B=1 and 4, float32 and float16), with a random ERA-like
rotation and a translation between the views:
  naive      grid_sample into the warped volume + group mean, sampling grid precomputed;
  naive+proj the same with its projection computed in torch inside the timed region;
  fused      build_cost_volume (cooperative kernels) on channels-last features (used in place);
  fused cf   the same on channels-first features (includes their transpose into a copy);
  generic    the thread-per-(hypothesis, pixel) channels-first kernel.
Forward and forward+backward medians (CUDA events, inputs rotated over 3 sets), the op's
forward+backward replayed from CUDA graphs (its host path out of the timing), and the
forward's peak extra memory next to the output's size. Prints one table last; writes JSON
to $OUT/gpu_sweep.json when OUT is set.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import sys
import types

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from naive_sweep import (  # noqa: E402
    cube_pad_index,
    naive_cost_volume,
    ref_rays,
    sampling_grid,
    source_pixels,
    source_points,
)

from fova_warp._warp import WP_DTYPE  # noqa: E402
from fova_warp.kernels import sweep as sweep_kernels  # noqa: E402
from fova_warp.ops import sweep as sweep_ops  # noqa: E402
from fova_warp.ops.sweep import reciprocal_tangent_distances, sweep_with  # noqa: E402

DEV = torch.device("cuda")

# The variant study's cooperative kernels at C=128, G=8: (unroll, min_blocks, shared-memory tap
# table, quad, reuse, bwd_min_blocks), printed as such; the first is the shuffle kernel, the op's default before quad.
VARIANTS = {
    torch.float32: (
        (4, 0, False, False, False, 0),
        (4, 0, True, False, False, 0),
        (1, 4, False, True, False, 0),
        (4, 0, True, False, True, 0),
        (1, 4, False, True, True, 0),
        (1, 4, False, True, True, 3),
    ),
    torch.float16: (
        (4, 0, False, False, False, 0),
        (1, 0, False, True, False, 0),
        (1, 0, False, True, True, 0),
    ),
}
# The texel-correlation forward (kernels.sweep.texel_forward, ERP): (min_blocks, batch, fast_math,
# loads_first), the register cap (0: none), the distinct texels loaded per step, the forward's
# approximate trigonometry and the order of a step's loads; timed and checked like the others. The
# first two are the op's ERP settings (float16's, then float32's), read from ops.sweep.
OP_TEXEL_VARIANTS = tuple(
    (mb, batch, sweep_ops.TEXEL_FAST_MATH, first)
    for mb, batch, first in (sweep_ops.TEXEL_OPTIONS[(dt, False)] for dt in (torch.float16, torch.float32))
)
TEXEL_VARIANTS = (
    *OP_TEXEL_VARIANTS,
    (5, 8, False, True),
    (0, 8, False, False),
    (0, 4, True, False),
    (6, 8, True, True),
)


def random_pose(b: int, v: int, gen: torch.Generator, rotate: bool = True, shift: float = 0.3) -> torch.Tensor:
    pose = torch.eye(4, dtype=torch.float64).repeat(b, v, 1, 1)
    if rotate:
        q, r = torch.linalg.qr(torch.randn(b * v, 3, 3, dtype=torch.float64, generator=gen))
        q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1))[:, None, :]
        pose[:, :, :3, :3] = (q * torch.det(q)[:, None, None]).reshape(b, v, 3, 3)
    t = torch.randn(b, v, 3, dtype=torch.float64, generator=gen)
    pose[:, :, :3, 3] = shift * t / t.norm(dim=-1, keepdim=True)
    return pose.to(DEV)


def features(cube: bool, b: int, v: int, c: int, h: int, w: int, dtype, gen, channels_last=False):
    shape_r = (b, 6, c, w, w) if cube else (b, c, h, w)
    ref = torch.randn(shape_r, generator=gen).to(DEV, dtype)
    src = torch.randn((b, v, *shape_r[1:]), generator=gen).to(DEV, dtype)
    if channels_last:  # same values, channels-last memory (what a channels_last network produces)
        if cube:
            ref = ref.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
            src = src.permute(0, 1, 2, 4, 5, 3).contiguous().permute(0, 1, 2, 5, 3, 4)
        else:
            ref = ref.contiguous(memory_format=torch.channels_last)
            src = src.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)
    return ref, src


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    a, b = a.detach().double(), b.detach().double()
    if not torch.isfinite(a).all():
        return float("nan")
    return float((a - b).norm() / b.norm().clamp(min=1e-300))


def poison() -> None:
    """Leave NaN-filled blocks in torch's cache so an unwritten output element shows up."""
    x = torch.full((1 << 28,), float("nan"), device=DEV)
    del x


# ------------------------------------------------------------------------------- checks

CHECK_HW = {False: (32, 64), True: (16, 16)}  # the checks' ERP (H, W) and cube (W, W), keyed by `cube`


def check_all(failures: list[str], grads_only: bool = False) -> None:
    """The op against float64 references on the GPU: forwards (every impl, dtype and layout)
    against the naive sweep, then masked forwards with both gradients against the generic
    kernel; `grads_only` runs the second part alone (a short lease's check of the backward).
    Each check prints as it ends; the failed ones' names go into `failures`."""
    gen = torch.Generator().manual_seed(1)
    dist = reciprocal_tangent_distances(0.5, 50.0, 40, dtype=torch.float64).to(DEV)
    for cube in (False, True):
        h, w = CHECK_HW[cube]
        fwd_cases = (
            () if grads_only else ((1, "gwc", False), (2, "gwc", False), (1, "variance", False), (2, "gwc", True))
        )
        for v, fusion, per_view in fwd_cases:
            pose = random_pose(2, v, gen)
            ref64, src64 = features(cube, 2, v, 128, h, w, torch.float64, gen)
            if not per_view:
                grid = sampling_grid(cube, h, w, pose, dist)
                idx = cube_pad_index(w, DEV) if cube else None
                want = naive_cost_volume(ref64, src64, grid, len(dist), 8, fusion, idx)
            else:
                want, _ = sweep_with(ref64, src64, pose, dist, fusion=fusion, per_view=True, impl="generic")
            for dtype, tol in ((torch.float32, 1e-5), (torch.float16, 3e-3)):
                for impl in ("coop", "generic"):
                    for cl in (False, True) if impl == "coop" else (False,):
                        r, s = features(cube, 2, v, 128, h, w, dtype, torch.Generator().manual_seed(0), cl)
                        r.copy_(ref64.to(dtype))
                        s.copy_(src64.to(dtype))
                        poison()
                        vol, valid = sweep_with(r, s, pose, dist, fusion=fusion, per_view=per_view, impl=impl)
                        torch.cuda.synchronize()
                        e = rel(vol, want)
                        ok = e < tol and bool(valid.all())
                        name = (
                            f"{'cube' if cube else 'erp'} V={v} {fusion}{' per_view' if per_view else ''} "
                            f"{str(dtype)[6:]} {impl}{' channels-last' if cl else ''}"
                        )
                        print(f"check fwd {name}: rel err {e:.2e} {'ok' if ok else 'FAIL'}", flush=True)
                        if not ok:
                            failures.append(name)
        # masks, corners, gradients: against the generic kernel in float64
        for v, fusion, per_view in ((2, "gwc", False), (1, "variance", False), (2, "variance", True)):
            failures += check_masked(cube, v, fusion, per_view, gen, dist)


# A masked source's tap set flips where a projected coordinate crosses a texel centre or the cube's
# face choice flips: there float32 and float64 geometry may both be right yet see a point
# differently. Points this close to a flip (in texels, and in the face axes' lead over the point's
# norm) are left out of the masked checks; float32 geometry is off by about 1e-6 texel.
TIE_TEXELS = 1e-4
TIE_FACE = 1e-5


def stable_points(cube: bool, h: int, w: int, pose: torch.Tensor, dist: torch.Tensor, per_view: bool) -> torch.Tensor:
    """Bool mask, broadcastable to the volume, of the (pixel, hypothesis) points that no source
    sees near a flip of its taps (TIE_TEXELS, TIE_FACE)."""
    b, v = pose.shape[:2]
    q = source_points(pose, ref_rays(cube, h, w, pose.dtype, pose.device), dist)  # (B*V, D*N, 3)
    px, py, _ = source_pixels(cube, h, w, q)
    ok = ((px - px.round()).abs() > TIE_TEXELS) & ((py - py.round()).abs() > TIE_TEXELS)
    if cube:
        lead = torch.topk(q.abs(), 2, dim=-1).values  # the face is the largest |component|'s axis
        ok &= (lead[..., 0] - lead[..., 1]) / q.norm(dim=-1) > TIE_FACE
    ok = ok.reshape(b, v, dist.shape[-1], -1).all(dim=1)  # (B, D, N)
    if cube:  # the volume is (B, [V,] 6, G, D, W, W)
        ok = ok.reshape(b, -1, 6, w, w).permute(0, 2, 1, 3, 4)[:, :, None]
    else:  # (B, [V,] G, D, H, W)
        ok = ok.reshape(b, -1, h, w)[:, None]
    return ok[:, None] if per_view else ok


def check_masked(cube: bool, v: int, fusion: str, per_view: bool, gen: torch.Generator, dist, impl: str = "coop"):
    """Masked forward, valid and both gradients of `impl` in float32 and float16 against the
    generic kernel in float64, at the points away from a tap flip; prints each check and
    returns the failed ones' names."""
    h, w = CHECK_HW[cube]
    pose = random_pose(2, v, gen)
    ref64, src64 = features(cube, 2, v, 128, h, w, torch.float64, gen)
    mshape = (2, v, 6, w, w) if cube else (2, v, h, w)
    mask = torch.rand(mshape, generator=gen).to(DEV) > 0.2
    ref64.requires_grad_(True)
    src64.requires_grad_(True)
    want, want_valid = sweep_with(
        ref64, src64, pose, dist, fusion=fusion, src_valid=mask, per_view=per_view, impl="generic"
    )
    stable = stable_points(cube, h, w, pose, dist, per_view)
    seed = torch.randn(want.shape, generator=gen).to(DEV, torch.float64) * stable
    g_ref, g_src = torch.autograd.grad((want * seed).sum(), (ref64, src64))
    vstable = stable.squeeze(-4)  # valid has no group axis
    failed = []
    for dtype, tol in ((torch.float32, 1e-5), (torch.float16, 3e-3)):
        r = ref64.detach().to(dtype).requires_grad_(True)
        s = src64.detach().to(dtype).requires_grad_(True)
        poison()
        vol, valid = sweep_with(r, s, pose, dist, fusion=fusion, src_valid=mask, per_view=per_view, impl=impl)
        gr, gs = torch.autograd.grad((vol.double() * seed).sum(), (r, s))
        errs = (rel(vol * stable, want * stable), rel(gr, g_ref), rel(gs, g_src))
        same = torch.equal(valid & vstable, want_valid & vstable)
        ok = all(x < tol * 3 for x in errs) and same
        kind = f"{'cube' if cube else 'erp'} V={v} {fusion}{' per_view' if per_view else ''}"
        name = f"{kind} masked {str(dtype)[6:]}"
        print(
            f"check fwd+grad {name} {impl}: vol {errs[0]:.2e} d_ref {errs[1]:.2e} d_src {errs[2]:.2e} "
            f"valid {'equal' if same else 'DIFFER'} ({int((~stable).sum())} points by a tap flip left out) "
            f"{'ok' if ok else 'FAIL'}",
            flush=True,
        )
        if not ok:
            failed.append(name + " grad")
    return failed


# ------------------------------------------------------------------------------- timing


def kernel_ms(fn, keys: tuple[str, ...], iters: int = 6) -> dict[str, float]:
    """Mean device time per call of the kernels whose names contain each key (CUPTI, so the
    host's launch overhead is not in it)."""
    fn(0)
    torch.cuda.synchronize()
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CUDA]) as prof:
        for i in range(iters):
            fn(i % 3)
        torch.cuda.synchronize()
    out = dict.fromkeys(keys, 0.0)
    for evt in prof.key_averages():
        total = getattr(evt, "device_time_total", None)
        if total is None:
            total = evt.cuda_time_total
        for k in keys:
            if k in evt.key:
                out[k] += total / iters / 1e3
    return out


def launch_forward(kernel, ref, src, rot, trans, dview, flags, out, valid) -> None:
    """One cooperative-layout forward launch (kernels.sweep's coop or texel forward) on flat
    channels-last rows ref (B*F, P, C), src (B*V*F, P, C), outside the op."""
    sweep_ops._coop_launch(kernel, ref, src, None, rot, trans, dview, flags, [out.reshape(-1), valid])


def load_sweep_copy(source: str, name: str = "sweep_baseline"):
    """A version of kernels/sweep.py's source text (another revision: `git show REV:kernels/sweep.py`,
    or an altered copy) as a module of its own, so that its kernels can be timed against this one's
    in the same run."""
    import importlib.util
    import tempfile

    source = source.replace("from . import spherical as sph", "from fova_warp.kernels import spherical as sph")
    copy = os.path.join(tempfile.mkdtemp(), f"{name}.py")
    with open(copy, "w") as fh:
        fh.write(source)
    spec = importlib.util.spec_from_file_location(name, copy)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def study_inputs(gen: torch.Generator) -> types.SimpleNamespace:
    """The variant studies' problem (ERP 96x256, C=128, G=8, D=48, B=1, V=1, a random pose): its
    shapes, geometry in the kernels' layouts, float64 features and the float64 generic sweep's
    volume (`want`, (1, G, D, P)) and `valid`, drawn from `gen`."""
    c, g, d, h, w = 128, 8, 48, 96, 256
    dist = reciprocal_tangent_distances(0.5, 100.0, d).to(DEV)
    pose = random_pose(1, 1, gen)
    ref64, src64 = features(False, 1, 1, c, h, w, torch.float64, gen)
    want, want_valid = sweep_with(ref64, src64, pose, dist, groups=g, impl="generic")
    return types.SimpleNamespace(
        c=c,
        g=g,
        d=d,
        h=h,
        w=w,
        dist=dist,
        pose=pose,
        rot=pose[:, :, :3, :3].float().reshape(1, 3, 3).contiguous(),
        trans=pose[:, :, :3, 3].float().reshape(1, 3).contiguous(),
        dview=dist.view(1, 1, d, 1).expand(1, 1, d, h * w),
        flags=(False, w, h, g, 0, False),
        ref64=ref64,
        src64=src64,
        want=want.reshape(1, g, d, h * w),
        want_valid=want_valid.reshape(-1),
    )


def study_sets(st: types.SimpleNamespace, dtype, gen: torch.Generator) -> tuple[list, torch.Tensor, torch.Tensor]:
    """Three channels-last (ref, src) input sets of `dtype`, the first the float64 features rounded
    (the one checked), and the forward's output and `valid` buffers."""
    hw = st.h * st.w

    def rows(r, s_):
        return (
            r.permute(0, 2, 3, 1).reshape(1, hw, st.c).contiguous(),
            s_.permute(0, 1, 3, 4, 2).reshape(1, hw, st.c).contiguous(),
        )

    sets = [rows(*features(False, 1, 1, st.c, st.h, st.w, dtype, gen)) for _ in range(3)]
    sets[0] = rows(st.ref64.to(dtype), st.src64.to(dtype))
    out = torch.empty((1, st.g, st.d, hw), dtype=dtype, device=DEV)
    valid = torch.empty((1, st.d, hw), dtype=torch.uint8, device=DEV)
    return sets, out, valid


def poison_buffers(out: torch.Tensor, valid: torch.Tensor) -> None:
    """Fill a forward's buffers so that an element it leaves unwritten fails `study_error`."""
    out.fill_(float("nan"))
    valid.fill_(2)


def study_error(st: types.SimpleNamespace, out: torch.Tensor, valid: torch.Tensor) -> float:
    """Relative error of a forward's volume against the float64 one; NaN where `valid` differs."""
    torch.cuda.synchronize()
    if not torch.equal(valid.bool().reshape(-1), st.want_valid) or int(valid.max()) > 1:
        return float("nan")
    return rel(out, st.want)


def variant_study(failures: list[str], texel_only: bool = False, baseline=None) -> list[str]:
    """Kernel-only times of cooperative-kernel variants at ERP 96x256, C=128, G=8, D=48, B=1, V=1,
    each checked first against the float64 generic kernel (forward and both gradients);
    `texel_only`: the texel-correlation forwards alone; `baseline`: a `load_sweep_copy` module whose
    texel forwards (TEXEL_VARIANTS' settings) are timed and checked too, as "texel-base"."""
    lines = []
    gen = torch.Generator().manual_seed(3)
    st = study_inputs(gen)
    c, g, d, h, w = st.c, st.g, st.d, st.h, st.w
    pose, dist, rot, trans, dview, flags = st.pose, st.dist, st.rot, st.trans, st.dview, st.flags
    ref64, src64 = st.ref64, st.src64
    for dtype in (torch.float32, torch.float16):
        sets, out, valid = study_sets(st, dtype, gen)
        gout = torch.randn((1, g, d, h * w), generator=gen).to(DEV, dtype)
        r64, s64 = ref64.clone().requires_grad_(), src64.clone().requires_grad_()
        vol, _ = sweep_with(r64, s64, pose, dist, groups=g, impl="generic")
        want_gr, want_gs = torch.autograd.grad(vol, (r64, s64), gout.to(torch.float64).reshape(vol.shape))
        want_gr = want_gr.permute(0, 2, 3, 1).reshape(1, h * w, c)
        want_gs = want_gs.permute(0, 1, 3, 4, 2).reshape(1, h * w, c)
        tol = 1e-4 if dtype == torch.float32 else 2e-3
        kinds = [] if texel_only else [("coop", o) for o in VARIANTS[dtype]]
        kinds += [("texel", m) for m in TEXEL_VARIANTS]
        if baseline is not None:
            kinds += [("texel-base", m) for m in OP_TEXEL_VARIANTS]
        for kind, opts in kinds:
            if kind == "coop":
                fwd, bwd = sweep_kernels.coop_kernels(WP_DTYPE[dtype], 4, 4, *opts)
            else:  # a forward only
                mod = baseline if kind == "texel-base" else sweep_kernels
                # an earlier revision's forward may lack the last options
                fwd, bwd = mod.texel_forward(WP_DTYPE[dtype], 4, False, *opts[: 3 if kind == "texel-base" else 4]), None
            key = "coop" if kind == "coop" else "texel"

            def run_fwd(i, fwd=fwd, sets=sets, out=out, valid=valid):
                launch_forward(fwd, *sets[i], rot, trans, dview, flags, out, valid)

            def run_bwd(i, bwd=bwd, sets=sets, gout=gout):
                r, s_ = sets[i]
                gr = torch.zeros(r.shape, dtype=torch.float32, device=DEV)
                gs = torch.zeros(s_.shape, dtype=torch.float32, device=DEV)
                sweep_ops._coop_launch(
                    bwd,
                    r,
                    s_,
                    None,
                    rot,
                    trans,
                    dview,
                    flags,
                    [gr.reshape(-1), gs.reshape(-1)],
                    extra=(gout.reshape(-1),),
                )
                return gr, gs

            poison_buffers(out, valid)
            run_fwd(0)
            err = study_error(st, out, valid)
            tf = kernel_ms(run_fwd, (f"{key}_fwd",))[f"{key}_fwd"]
            line = f"variant {kind} {str(dtype)[6:]} {opts}: fwd kernel {tf * 1e3:7.1f} us"
            ok = err < tol
            if bwd is not None:
                gr64, gs64 = (x.to(torch.float64) for x in run_bwd(0))
                berr = max(rel(gr64, want_gr), rel(gs64, want_gs))
                tb = kernel_ms(run_bwd, (f"{key}_bwd",))[f"{key}_bwd"]
                line += f" bwd kernel {tb * 1e3:7.1f} us  rel err fwd {err:.1e} bwd {berr:.1e}"
                ok = ok and berr < tol
            else:
                line += f"  rel err fwd {err:.1e}"
            lines.append(line)
            if not ok:
                failures.append(f"variant {kind} {dtype} {opts}")
            print(lines[-1], flush=True)
    return lines


def median_ms(fn, sets: int, budget_ms: float = 25.0, reps: int = 5) -> float:
    for i in range(2):
        fn(i % sets)
    torch.cuda.synchronize()
    start, stop = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
    start.record()
    fn(0)
    stop.record()
    stop.synchronize()
    iters = max(3, min(200, int(budget_ms / max(start.elapsed_time(stop), 1e-3))))
    times = []
    for _ in range(reps):
        start.record()
        for i in range(iters):
            fn(i % sets)
        stop.record()
        stop.synchronize()
        times.append(start.elapsed_time(stop) / iters)
    return statistics.median(times)


def peak_extra_mb(fn) -> float:
    torch.cuda.synchronize()
    torch.cuda.reset_peak_memory_stats()
    base = torch.cuda.memory_allocated()
    out = fn(0)
    torch.cuda.synchronize()
    peak = torch.cuda.max_memory_allocated() - base
    del out
    return peak / 2**20


def graphed(fn, sets: int):
    """fn(i) for each input set i captured into a CUDA graph of its own -> a function replaying
    graph i: the op with its host path (Python, autograd, launches) out of the timing, as a
    training step under CUDA graphs runs it (fova_warp.graphs)."""
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):  # warm-up off the capture: kernels loaded, .grad buffers made
        for i in range(sets):
            fn(i)
    torch.cuda.current_stream().wait_stream(side)
    graphs = []
    for i in range(sets):
        g = torch.cuda.CUDAGraph()
        with torch.cuda.graph(g):
            fn(i)
        graphs.append(g)
    return lambda i: graphs[i].replay()


def bench_row(cube: bool, v: int, b: int, dtype, rotate: bool = True, generic: bool = True) -> dict:
    c, g, d = 128, 8, 48
    h, w = (64, 64) if cube else (96, 256)
    gen = torch.Generator().manual_seed(5)
    dist = reciprocal_tangent_distances(0.5, 100.0, d).to(DEV)
    sets = [
        (*features(cube, b, v, c, h, w, dtype, gen), *features(cube, b, v, c, h, w, dtype, gen, True)) for _ in range(3)
    ]
    pose = random_pose(b, v, gen, rotate=rotate)
    comp = torch.float32
    grid = sampling_grid(cube, h, w, pose.to(comp), dist.to(comp)).to(dtype)
    idx = cube_pad_index(w, DEV) if cube else None
    out_mb = b * g * d * (6 * w * w if cube else h * w) * torch.finfo(dtype).bits / 8 / 2**20
    row = {"rep": "cube 6x64x64" if cube else "ERP 96x256", "V": v, "B": b, "dtype": str(dtype)[6:]}
    row["rotated"] = rotate
    row["out_MB"] = out_mb

    def naive(i, proj=False):
        r, s = sets[i][:2]
        gr = sampling_grid(cube, h, w, pose.to(comp), dist.to(comp)).to(dtype) if proj else grid
        return naive_cost_volume(r, s, gr, d, g, "gwc", idx)

    def fused(i, cl=True, impl="coop"):
        r, s = sets[i][2:] if cl else sets[i][:2]
        return sweep_with(r, s, pose, dist, groups=g, impl=impl)[0]

    grads = [tuple(t.detach().clone().requires_grad_(True) for t in (s[0], s[1], s[2], s[3])) for s in sets]
    seed = torch.randn(((b, 6, g, d, w, w) if cube else (b, g, d, h, w)), generator=gen).to(DEV, dtype)

    def naive_fb(i):
        r, s = grads[i][:2]
        naive_cost_volume(r, s, grid, d, g, "gwc", idx).backward(seed)

    def fused_fb(i):
        r, s = grads[i][2:]
        sweep_with(r, s, pose, dist, groups=g, impl="coop")[0].backward(seed)

    with torch.no_grad():
        row["naive_fwd_ms"] = median_ms(naive, 3)
        row["naive_proj_fwd_ms"] = median_ms(lambda i: naive(i, True), 3)
        row["fused_fwd_ms"] = median_ms(fused, 3)
        row["fused_cf_fwd_ms"] = median_ms(lambda i: fused(i, False), 3)
        row["generic_fwd_ms"] = median_ms(lambda i: fused(i, False, "generic"), 3) if generic else float("nan")
        row["naive_mem_MB"] = peak_extra_mb(naive)
        row["fused_mem_MB"] = peak_extra_mb(fused)
        row["fused_cf_mem_MB"] = peak_extra_mb(lambda i: fused(i, False))
    row["naive_fb_ms"] = median_ms(naive_fb, 3)
    row["fused_fb_ms"] = median_ms(fused_fb, 3)
    row["fused_fb_graph_ms"] = median_ms(graphed(fused_fb, 3), 3)
    try:
        kern = kernel_ms(fused_fb, ("coop_fwd", "coop_bwd", "texel_fwd"))
    except Exception as exc:  # the profiler is optional
        print("profiler failed:", repr(exc))
        kern = dict.fromkeys(("coop_fwd", "coop_bwd", "texel_fwd"), float("nan"))
    row["fused_fwd_kernel_ms"] = kern["coop_fwd"] + kern["texel_fwd"]
    row["fused_bwd_kernel_ms"] = kern["coop_bwd"]
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-checks", action="store_true")
    ap.add_argument("--quick", action="store_true", help="only ERP 96x256 B=1 V=1 float32")
    ap.add_argument(
        "--grads-only",
        action="store_true",
        help="only the masked forward+gradient checks against float64 (a short run; no table)",
    )
    ap.add_argument("--variants", action="store_true", help="also time cooperative-kernel variants")
    ap.add_argument("--texel-only", action="store_true", help="with --variants: the texel forwards alone")
    ap.add_argument("--no-table", action="store_true", help="skip the fused-against-naive table")
    ap.add_argument(
        "--texel-baseline",
        metavar="FILE",
        help="with --variants: also time the texel forward of another kernels/sweep.py (same run)",
    )
    ap.add_argument(
        "--coop",
        choices=["default", "shuffle", "table", "quad", "table+reuse", "quad+reuse", "quad+reuse+texel"],
        default="default",
        help="cooperative kernels the op uses for the checks and the table (quad: table backward; "
        "+reuse: the backward keeping repeated taps; +texel: texel-correlation kernels for gwc, G=8)",
    )
    ap.add_argument("--texel-min-blocks", type=int, default=None, help="register cap of the op's texel forward")
    ap.add_argument("--texel-batch", type=int, default=None, help="texels per step of the op's texel forward")
    ap.add_argument("--texel-fast-math", type=int, choices=[0, 1], default=None, help="its approximate trigonometry")
    args = ap.parse_args()
    if args.grads_only and args.skip_checks:
        ap.error("--grads-only runs checks only; it cannot be combined with --skip-checks")
    if args.texel_min_blocks is not None or args.texel_batch is not None:
        sweep_ops.TEXEL_OPTIONS = {
            key: (
                opts[0] if args.texel_min_blocks is None else args.texel_min_blocks,
                opts[1] if args.texel_batch is None else args.texel_batch,
                opts[2],
            )
            for key, opts in sweep_ops.TEXEL_OPTIONS.items()
        }
    if args.texel_fast_math is not None:
        sweep_ops.TEXEL_FAST_MATH = bool(args.texel_fast_math)
    if args.coop != "default":
        sweep_ops.COOP_VARIANT.update(
            table=args.coop == "table", quad="quad" in args.coop, reuse="reuse" in args.coop, texel="texel" in args.coop
        )
    print(
        f"cooperative kernels: {sweep_ops.COOP_VARIANT}, texel forward (min_blocks, batch, loads_first) "
        f"{sweep_ops.TEXEL_OPTIONS}, fast_math {sweep_ops.TEXEL_FAST_MATH}"
    )
    import warp as wp

    props = torch.cuda.get_device_properties(0)
    now = datetime.datetime.now().isoformat(timespec="seconds")
    print(f"date {now}  card {props.name}  SMs {props.multi_processor_count}")
    print(f"torch {torch.__version__}  warp {wp.__version__}  cuda {torch.version.cuda}")
    failures: list[str] = []
    if not args.skip_checks:
        check_all(failures, args.grads_only)
    if args.grads_only:
        print("checks:", "all passed" if not failures else f"FAILED {failures}")
        return 1 if failures else 0
    variants = []
    if args.variants:
        try:
            baseline = None
            if args.texel_baseline:
                with open(args.texel_baseline) as fh:
                    baseline = load_sweep_copy(fh.read())
            variants = variant_study(failures, args.texel_only, baseline)
        except Exception as exc:  # keep the table even if a variant breaks
            import traceback

            traceback.print_exc()
            variants = [f"variant study failed: {exc!r}"]
    rows = []
    configs = [(False, 1, 1, torch.float32)]
    if not args.quick:
        configs = [
            (cube, v, b, dt)
            for cube in (False, True)
            for v in (1, 2)
            for b in (1, 4)
            for dt in (torch.float32, torch.float16)
        ]
    if args.no_table:
        configs = []
    for cube, v, b, dt in configs:
        rows.append(bench_row(cube, v, b, dt))
        print("row", json.dumps(rows[-1]), flush=True)
    if configs:
        rows.append(bench_row(False, 1, 1, torch.float32, rotate=False))
        print("row", json.dumps(rows[-1]), flush=True)
    if os.environ.get("OUT"):
        with open(os.path.join(os.environ["OUT"], "gpu_sweep.json"), "w") as fh:
            json.dump({"card": props.name, "rows": rows, "failures": failures}, fh, indent=1)
    head = (
        f"{'shape':<13}{'V':>2}{'B':>3} {'dtype':<8}{'rot':>4} | {'naive':>7} {'n+proj':>7} {'fused':>7} "
        f"{'fusedcf':>7} {'generic':>7} {'x':>5} | {'naive fb':>8} {'fused fb':>8} {'x':>5} {'graphed':>8} {'x':>5} | "
        f"{'out MB':>7} {'naive MB':>8} {'fused MB':>8} {'cf MB':>7}"
    )
    print(
        "\nforward / forward+backward in ms (median; graphed: the op's forward+backward replayed from a CUDA "
        "graph), peak extra forward memory in MiB; card",
        props.name,
    )
    print(head)
    for r in rows:
        print(
            f"{r['rep']:<13}{r['V']:>2}{r['B']:>3} {r['dtype']:<8}{'y' if r['rotated'] else 'n':>4} | "
            f"{r['naive_fwd_ms']:7.3f} {r['naive_proj_fwd_ms']:7.3f} {r['fused_fwd_ms']:7.3f} "
            f"{r['fused_cf_fwd_ms']:7.3f} {r['generic_fwd_ms']:7.3f} {r['naive_fwd_ms'] / r['fused_fwd_ms']:5.1f} | "
            f"{r['naive_fb_ms']:8.3f} {r['fused_fb_ms']:8.3f} {r['naive_fb_ms'] / r['fused_fb_ms']:5.1f} "
            f"{r['fused_fb_graph_ms']:8.3f} {r['naive_fb_ms'] / r['fused_fb_graph_ms']:5.1f} | "
            f"{r['out_MB']:7.1f} {r['naive_mem_MB']:8.1f} {r['fused_mem_MB']:8.1f} {r['fused_cf_mem_MB']:7.1f}"
        )
    print("\nkernel-only (CUPTI) fused forward / backward in us:")
    for r in rows:
        print(
            f"{r['rep']:<13}{r['V']:>2}{r['B']:>3} {r['dtype']:<8}{'y' if r['rotated'] else 'n':>4} | "
            f"fwd {r['fused_fwd_kernel_ms'] * 1e3:8.1f}  bwd {r['fused_bwd_kernel_ms'] * 1e3:8.1f}  "
            f"naive fb / kernels fb {r['naive_fb_ms'] / (r['fused_fwd_kernel_ms'] + r['fused_bwd_kernel_ms']):5.1f}"
        )
    for line in variants:
        print(line)
    if failures:
        print(f"checks: FAILED {failures}")
    else:
        print("checks:", "skipped (--skip-checks)" if args.skip_checks else "all passed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
