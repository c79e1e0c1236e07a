"""The cooperative and texel kernels' launch arguments, checked by name on the CPU (the kernels
themselves run on CUDA only): every array the op passes sits at the parameter of its role, with
the parameter's dtype and the role's size."""

from __future__ import annotations

import pytest
import torch
import warp as wp

from fova_warp.ops.sweep import SweepTuning, default_tuning
from fova_warp.ops.sweep import cuda as sweep_cuda

_TORCH = {wp.float64: torch.float64, wp.float32: torch.float32, wp.float16: torch.float16, wp.uint8: torch.uint8}


def _check(kernel, args: list, sizes: dict[str, int], scalars: dict[str, int]) -> None:
    params = kernel.adj.args
    assert len(args) == len(params), (kernel.key, len(args), len(params))
    for p, a in zip(params, args, strict=True):
        if isinstance(a, tuple):  # (tensor, Warp dtype)
            a = a[0]
        if isinstance(a, torch.Tensor):
            assert wp.types.is_array(p.type), p.label
            dtype = p.type.dtype
            width = 1
            for n in getattr(dtype, "_shape_", ()):
                width *= n
            scalar = getattr(dtype, "_wp_scalar_type_", dtype)
            assert a.dtype == _TORCH[scalar], (p.label, a.dtype, dtype)
            if p.label in sizes:
                assert a.numel() == sizes[p.label] * width, (p.label, a.numel(), sizes[p.label])
        else:
            assert not wp.types.is_array(p.type), p.label
            if p.label in scalars:
                assert a == scalars[p.label], (p.label, a, scalars[p.label])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float16])
@pytest.mark.parametrize("cube", [False, True])
@pytest.mark.parametrize("groups", [8, 4])  # the texel forward, and the cooperative one
def test_cooperative_launches_put_each_tensor_at_its_parameter(monkeypatch, dtype, cube, groups):
    b, v, c, d = 1, 1, 128, 6
    f, npix, height, width = (6, 16, 4, 4) if cube else (1, 32, 4, 8)
    ref = torch.randn((b * f, npix, c)).to(dtype)
    src = torch.randn((b * v * f, npix, c)).to(dtype)
    # the geometry is float64 whatever the features' dtype (ops.sweep.common.GEOMETRY_DTYPE)
    rot = torch.eye(3, dtype=torch.float64).repeat(b * v, 1, 1)
    trans = torch.zeros((b * v, 3), dtype=torch.float64)
    dist = torch.linspace(1.0, 3.0, d, dtype=torch.float64).reshape(1, 1, d, 1).expand(b, f, d, npix)
    flags = (cube, width, height, groups, 0, False)
    launches = []
    monkeypatch.setattr(sweep_cuda, "launch_tensors", lambda kernel, dim, args, *rest: launches.append((kernel, args)))
    tuning = default_tuning(dtype, cube).as_ints()
    out, valid = sweep_cuda.sweep_coop_impl(ref, src, None, rot, trans, dist, *flags, tuning)
    grad_out = torch.randn(out.shape).to(dtype)
    sweep_cuda.sweep_coop_backward_impl(grad_out, ref, src, None, rot, trans, dist, *flags, tuning)
    assert len(launches) == 2
    rows = b * f
    sizes = {
        "ref": ref.numel() // 1,
        "src": src.numel(),
        "src_valid": 1,  # the absent mask's stand-in
        "rot": b * v,
        "trans": b * v,
        "distances": dist.numel(),
        "out": rows * groups * d * npix,
        "valid": rows * d * npix,
        "grad_out": rows * groups * d * npix,
        "grad_ref": ref.numel(),
        "grad_src": src.numel(),
    }
    scalars = {"cube": int(cube), "width": width, "height": height, "num_views": v, "groups": groups, "fusion": 0}
    for kernel, args in launches:
        _check(kernel, args, sizes, scalars)
    texel = launches[0][0]
    assert getattr(texel, "balanced", False) == (groups == 8)  # the texel forward takes the schedule


def _texel_launch(monkeypatch, tuning: SweepTuning) -> tuple:
    """(kernel, args) of the texel forward the CUDA op launches under `tuning` (float32 ERP)."""
    c, d, npix, height, width = 128, 6, 32, 4, 8
    ref = torch.randn((1, npix, c))
    src = torch.randn((1, npix, c))
    dist = torch.linspace(1.0, 3.0, d, dtype=torch.float64).reshape(1, 1, d, 1).expand(1, 1, d, npix)
    launches = []
    monkeypatch.setattr(sweep_cuda, "launch_tensors", lambda kernel, dim, args, *rest: launches.append((kernel, args)))
    flags = (False, width, height, 8, 0, False)
    rot, trans = torch.eye(3, dtype=torch.float64)[None], torch.zeros((1, 3), dtype=torch.float64)
    sweep_cuda.sweep_coop_impl(ref, src, None, rot, trans, dist, *flags, tuning.as_ints())
    (launch,) = launches
    return launch


@pytest.mark.parametrize(
    "change",
    [{"texel_fast_math": False}, {"texel_batch": 4}, {"texel_min_blocks": 0}, {"texel_loads_first": False}],
    ids=lambda c: next(iter(c)),
)
def test_a_changed_tuning_reaches_the_compiled_kernel_and_its_launch_record(monkeypatch, change):
    # The kernel object is part of every launch record's key (fova_warp._warp.launch_tensors) and
    # its module's options are what Warp compiles with: a tuning that differs in any texel option
    # must give another kernel, whose module carries that tuning's fast_math; the default's
    # kernel keeps its own options after the other one was built.
    base = default_tuning(torch.float32, False)
    other = base.replace(**change)
    assert other != base
    kernel, _ = _texel_launch(monkeypatch, base)
    other_kernel, _ = _texel_launch(monkeypatch, other)
    assert other_kernel is not kernel
    assert other_kernel.module is not kernel.module
    assert kernel.module.options["fast_math"] is base.texel_fast_math
    assert other_kernel.module.options["fast_math"] is other.texel_fast_math
    assert _texel_launch(monkeypatch, base)[0] is kernel  # the same tuning, the same kernel


def test_tuning_without_the_texel_or_quad_forward_launches_the_cooperative_kernels(monkeypatch):
    base = default_tuning(torch.float32, False)
    texel, _ = _texel_launch(monkeypatch, base)
    quad, _ = _texel_launch(monkeypatch, base.replace(texel=False))
    shuffle, _ = _texel_launch(monkeypatch, base.replace(texel=False, quad=False))
    assert getattr(texel, "balanced", False) and not getattr(quad, "balanced", False)
    assert len({texel, quad, shuffle}) == 3


def test_tuning_round_trips_through_the_custom_ops_schema_and_checks_its_values():
    for dtype in (torch.float16, torch.float32):
        for cube in (False, True):
            t = default_tuning(dtype, cube)
            assert SweepTuning.from_ints(t.as_ints()) == t
    assert default_tuning(torch.float32, False).texel_batch == 8
    with pytest.raises(ValueError, match="texel_batch must be 4 or 8"):
        SweepTuning(texel_batch=5)
    with pytest.raises(ValueError, match="texel_tail_quads must be 1, 2 or 3"):
        SweepTuning(texel_tail_quads=4)
    with pytest.raises(ValueError, match="texel_min_blocks"):
        SweepTuning(texel_min_blocks=-1)
    with pytest.raises(AttributeError):
        default_tuning(torch.float32, False).texel_batch = 4  # frozen
