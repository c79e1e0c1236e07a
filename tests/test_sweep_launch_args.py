"""The cooperative and texel kernels' launch arguments, checked by name on the CPU (the kernels
themselves run on CUDA only): every array the op passes sits at the parameter of its role, with
the parameter's dtype and the role's size."""

from __future__ import annotations

import pytest
import torch
import warp as wp

from fova_warp.ops import sweep as sweep_ops

_TORCH = {wp.float32: torch.float32, wp.float16: torch.float16, wp.uint8: torch.uint8}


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
    rot = torch.eye(3).repeat(b * v, 1, 1)
    trans = torch.zeros((b * v, 3))
    dist = torch.linspace(1.0, 3.0, d).reshape(1, 1, d, 1).expand(b, f, d, npix)
    flags = (cube, width, height, groups, 0, False)
    launches = []
    monkeypatch.setattr(sweep_ops, "launch_tensors", lambda kernel, dim, args, *rest: launches.append((kernel, args)))
    out, valid = sweep_ops._sweep_coop_impl(ref, src, None, rot, trans, dist, *flags)
    grad_out = torch.randn(out.shape).to(dtype)
    sweep_ops._sweep_coop_backward_impl(grad_out, ref, src, None, rot, trans, dist, *flags)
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
