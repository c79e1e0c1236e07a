"""build_cost_volume's input checks, and the hypothesis generators and baseline normalisation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import warp as wp

from fova_warp.kernels import sweep as sk
from fova_warp.ops import sweep as sweep_ops
from fova_warp.ops.sweep import api as sweep_api
from fova_warp.ops.sweep import (
    build_cost_volume,
    inverse_distances,
    normalise_baseline,
    reciprocal_tangent_distances,
)

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def _erp_inputs(b=1, v=2, c=8, h=4, w=8):
    pose = torch.eye(4, dtype=torch.float64).repeat(b, v, 1, 1)
    pose[:, :, 0, 3] = 0.2
    return torch.randn(b, c, h, w), torch.randn(b, v, c, h, w), pose, torch.tensor([1.0, 2.0])


def _call(**over):
    ref, src, pose, dist = _erp_inputs()
    args = {"ref_feat": ref, "src_feats": src, "src_from_ref": pose, "distances": dist}
    kwargs = {k: over.pop(k) for k in ("fusion", "groups", "src_valid", "per_view", "ref_faces") if k in over}
    args.update(over)
    return build_cost_volume(args["ref_feat"], args["src_feats"], args["src_from_ref"], args["distances"], **kwargs)


def test_valid_call_runs():
    vol, valid = _call(groups=4)
    assert vol.shape == (1, 4, 2, 4, 8) and valid.shape == (1, 2, 4, 8) and valid.dtype == torch.bool


@pytest.mark.parametrize(
    "over, name",
    [
        ({"src_feats": torch.randn(1, 2, 8, 4, 6)}, "src_feats"),
        ({"src_feats": torch.randn(2, 2, 8, 4, 8)}, "src_feats"),
        ({"src_feats": torch.randn(1, 0, 8, 4, 8)}, "src_feats"),
        ({"ref_feat": torch.randn(1, 8, 4, 7), "src_feats": torch.randn(1, 2, 8, 4, 7)}, "ref_feat"),
        ({"ref_feat": torch.randn(1, 5, 8, 4, 4), "src_feats": torch.randn(1, 2, 5, 8, 4, 4)}, "ref_feat"),
        ({"src_from_ref": torch.eye(4).repeat(1, 3, 1, 1)}, "src_from_ref"),
        ({"src_from_ref": torch.eye(4).repeat(1, 2, 1, 1)[..., :3, :]}, "src_from_ref"),
        ({"distances": torch.ones(3, 2)}, "distances"),
        ({"distances": torch.ones(1, 2, 4, 6)}, "distances"),
        ({"distances": torch.ones(0)}, "distances"),
        ({"src_valid": torch.ones(1, 2, 4, 6, dtype=torch.bool)}, "src_valid"),
        ({"groups": 3}, "groups"),
        ({"groups": 0}, "groups"),
        ({"ref_faces": torch.ones(1, 6, dtype=torch.bool)}, "ref_faces"),  # an ERP has no faces
        (
            {
                "ref_feat": torch.randn(1, 6, 8, 4, 4),
                "src_feats": torch.randn(1, 2, 6, 8, 4, 4),
                "ref_faces": torch.ones(1, 5, dtype=torch.bool),
            },
            "ref_faces",
        ),
        ({"fusion": "sum"}, "fusion"),
    ],
)
def test_mismatched_shapes_and_options_raise_value_error_naming_the_argument(over, name):
    with pytest.raises(ValueError, match=name):
        _call(**over)


def test_non_finite_poses_and_bad_distances_raise_value_error():
    ref, src, pose, dist = _erp_inputs()
    bad = pose.clone()
    bad[0, 1, 0, 3] = float("nan")
    with pytest.raises(ValueError, match="src_from_ref"):
        build_cost_volume(ref, src, bad, dist)
    for d in (torch.tensor([1.0, float("inf")]), torch.tensor([1.0, float("nan")]), torch.tensor([0.0, 1.0])):
        with pytest.raises(ValueError, match="distances"):
            build_cost_volume(ref, src, pose, d)


def test_a_volume_past_32_bit_indices_is_refused_before_any_work():
    ref, src = torch.randn(1, 8, 64, 128), torch.randn(1, 1, 8, 64, 128)
    pose = torch.eye(4).repeat(1, 1, 1, 1)
    dist = torch.linspace(1.0, 2.0, 2**31 // (8 * 64 * 128) + 1)  # 8 groups x 8192 pixels x D > 2**31 - 1
    with pytest.raises(ValueError, match="32-bit"):
        build_cost_volume(ref, src, pose, dist)


def test_a_checked_input_pair_stands_only_while_both_tensors_are_unchanged():
    # (the CUDA op skips reading its verdict back for the pair it checked last)
    _, _, pose, dist = _erp_inputs()
    other = dist.clone()
    sweep_api._remember_checked(pose, dist)
    assert sweep_api._already_checked(pose, dist)
    assert not sweep_api._already_checked(pose, other)  # another tensor with the same values
    assert not sweep_api._already_checked(pose.clone(), dist)
    pose[0, 0, 0, 3] = 0.5  # an in-place change moves the version counter
    assert not sweep_api._already_checked(pose, dist)
    sweep_api._remember_checked(pose, dist)
    dist.mul_(2.0)
    assert not sweep_api._already_checked(pose, dist)
    sweep_api._remember_checked(pose, other)
    del pose  # held weakly: a freed tensor's address may come back as another tensor
    assert not sweep_api._CHECKED[0][0]() and not sweep_api._already_checked(torch.eye(4).repeat(1, 2, 1, 1), other)
    with torch.inference_mode():
        frozen = torch.ones(2)
    sweep_api._remember_checked(frozen, frozen)  # no version counter: never remembered
    assert not sweep_api._CHECKED and not sweep_api._already_checked(frozen, frozen)


@cuda
def test_cuda_poses_made_non_finite_in_place_after_a_good_call_still_raise():
    ref, src, pose, dist = (t.cuda() for t in _erp_inputs())
    build_cost_volume(ref, src, pose, dist)
    build_cost_volume(ref, src, pose, dist)  # the pair is remembered as checked
    pose[0, 1, 0, 3] = float("nan")
    with pytest.raises(ValueError, match="src_from_ref"):
        build_cost_volume(ref, src, pose, dist)
    good = pose.clone()
    good[0, 1, 0, 3] = 0.2
    build_cost_volume(ref, src, good, dist)
    dist[1] = -1.0
    with pytest.raises(ValueError, match="distances"):
        build_cost_volume(ref, src, good, dist)


@cuda
@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_cuda_generic_pixel_and_cooperative_kernels_agree_with_the_cpu(cube):
    """Every CUDA path of gwc (the cooperative default, the generic and the pixel kernels) gives
    the CPU's volume and gradients: one op, whatever the kernels."""
    from fova_warp.ops.sweep import sweep_with

    gen = torch.Generator().manual_seed(3)
    shape = (2, 6, 32, 8, 8) if cube else (2, 32, 8, 16)
    ref = torch.randn(shape, generator=gen)
    src = torch.randn((2, 2, *shape[1:]), generator=gen)
    pose = torch.eye(4).repeat(2, 2, 1, 1)
    q, _ = torch.linalg.qr(torch.randn(4, 3, 3, generator=gen))
    pose[:, :, :3, :3] = (q * torch.det(q)[:, None, None]).reshape(2, 2, 3, 3)
    pose[:, :, :3, 3] = 0.3 * torch.randn(2, 2, 3, generator=gen)
    dist = torch.linspace(0.5, 4.0, 12)
    for per_view in (False, True):
        shape = (2, 6, 8, 12, 8, 8) if cube else (2, 8, 12, 8, 16)
        seed = torch.randn((2, *shape) if per_view else shape, generator=gen)
        results = {}
        for device, impl in (("cpu", "auto"), ("cuda", "auto"), ("cuda", "generic"), ("cuda", "pixel")):
            r = ref.to(device).requires_grad_(True)
            s = src.to(device).requires_grad_(True)
            vol, valid = sweep_with(r, s, pose.to(device), dist.to(device), groups=8, per_view=per_view, impl=impl)
            grads = torch.autograd.grad((vol * seed.to(device)).sum(), (r, s))
            results[device, impl] = [t.cpu() for t in (vol, valid, *grads)]
        want = results["cpu", "auto"]
        assert want[1].float().mean() > 0.2
        for key, got in results.items():
            torch.testing.assert_close(got[1], want[1], msg=str((per_view, *key)))
            for a, e in zip(got[:1] + got[2:], want[:1] + want[2:], strict=True):
                torch.testing.assert_close(a, e, rtol=1e-4, atol=1e-4, msg=str((per_view, *key)))


def test_dtype_and_device_mix_are_rejected_naming_the_argument():
    ref, src, pose, dist = _erp_inputs()
    with pytest.raises(TypeError, match="src_feats"):
        build_cost_volume(ref, src.double(), pose, dist)
    with pytest.raises(TypeError, match="ref_feat"):
        build_cost_volume(ref.int(), src.int(), pose, dist)
    with pytest.raises(TypeError, match="src_valid"):
        build_cost_volume(ref, src, pose, dist, src_valid=torch.ones(1, 2, 4, 8))
    cube_ref, cube_src = torch.randn(1, 6, 8, 4, 4), torch.randn(1, 2, 6, 8, 4, 4)
    with pytest.raises(TypeError, match="ref_faces"):
        build_cost_volume(cube_ref, cube_src, pose, dist, ref_faces=torch.ones(1, 6, dtype=torch.uint8))
    with pytest.raises(TypeError, match="src_from_ref"):
        build_cost_volume(ref, src, pose.long(), dist)
    with pytest.raises(TypeError, match="distances"):
        build_cost_volume(ref, src, pose, [1.0, 2.0])
    meta = torch.device("meta")
    with pytest.raises(ValueError, match="src_feats"):
        build_cost_volume(ref, src.to(meta), pose, dist)
    with pytest.raises(ValueError, match="src_from_ref"):
        build_cost_volume(ref, src, pose.to(meta), dist)
    with pytest.raises(ValueError, match="distances"):
        build_cost_volume(ref, src, pose, dist.to(meta))
    with pytest.raises(ValueError, match="src_valid"):
        build_cost_volume(ref, src, pose, dist, src_valid=torch.ones(1, 2, 4, 8, dtype=torch.bool, device=meta))


def test_bfloat16_features_are_swept_as_float32_and_keep_their_gradients():
    ref, src, pose, dist = _erp_inputs()
    ref16 = ref.bfloat16().requires_grad_()
    src16 = src.bfloat16().requires_grad_()
    vol, valid = build_cost_volume(ref16, src16, pose, dist, groups=4)
    want, want_valid = build_cost_volume(ref16.detach().float(), src16.detach().float(), pose, dist, groups=4)
    assert vol.dtype == torch.bfloat16 and torch.equal(valid, want_valid)
    torch.testing.assert_close(vol.float(), want, rtol=1e-2, atol=1e-2)
    vol.float().sum().backward()
    assert ref16.grad.dtype == torch.bfloat16 and ref16.grad.abs().sum() > 0 and src16.grad.abs().sum() > 0
    with pytest.raises(TypeError, match="src_feats"):
        build_cost_volume(ref16, src, pose, dist)


def test_volume_is_zero_and_invalid_where_no_source_sees():
    ref, src, pose, dist = _erp_inputs()
    src_valid = torch.zeros(1, 2, 4, 8, dtype=torch.bool)
    for fusion in ("gwc", "variance"):
        vol, valid = build_cost_volume(ref, src, pose, dist, fusion=fusion, groups=2, src_valid=src_valid)
        assert not valid.any() and (vol == 0).all()


def test_reciprocal_tangent_hypotheses_follow_the_formula():
    d = reciprocal_tangent_distances(0.1, 1000.0, 48, dtype=torch.float64)
    assert d.shape == (48,) and (d[1:] > d[:-1]).all()
    assert d[0] == 0.1 and d[-1] == 1000.0
    x = 2 / math.pi * torch.atan(2 / (math.pi * d))  # f^-1: equally spaced
    torch.testing.assert_close(x[1:] - x[:-1], (x[1] - x[0]).expand(47), rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(2 / (math.pi * torch.tan(math.pi * x / 2)), d, rtol=1e-12, atol=0)
    assert reciprocal_tangent_distances(0.5, 10.0, 8).dtype == torch.float32


def test_inverse_distance_hypotheses_are_uniform_in_inverse_distance():
    d = inverse_distances(0.5, 20.0, 16, dtype=torch.float64)
    assert (d[1:] > d[:-1]).all() and d[0] == 0.5 and d[-1] == 20.0
    inv = 1 / d
    torch.testing.assert_close(inv[:-1] - inv[1:], (inv[0] - inv[1]).expand(15), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("args", [(0.0, 1.0, 4), (2.0, 1.0, 4), (0.1, float("inf"), 4), (0.1, 1.0, 1)])
def test_hypothesis_generators_reject_bad_ranges(args):
    for fn in (reciprocal_tangent_distances, inverse_distances):
        with pytest.raises(ValueError):
            fn(*args)


def test_normalise_baseline_scales_translations_to_unit_baseline(rng):
    c2w = torch.eye(4, dtype=torch.float64).repeat(2, 3, 1, 1)
    c2w[:, :, :3, 3] = torch.from_numpy(rng.normal(size=(2, 3, 3)))
    scaled, baseline = normalise_baseline(c2w)
    torch.testing.assert_close(baseline, (c2w[:, 1, :3, 3] - c2w[:, 0, :3, 3]).norm(dim=-1))
    unit = (scaled[:, 1, :3, 3] - scaled[:, 0, :3, 3]).norm(dim=-1)
    torch.testing.assert_close(unit, torch.ones(2, dtype=torch.float64))
    torch.testing.assert_close(scaled[:, :, :3, 3] * baseline[:, None, None], c2w[:, :, :3, 3])
    torch.testing.assert_close(scaled[:, :, :3, :3], c2w[:, :, :3, :3])
    with pytest.raises(ValueError, match="cam_to_world"):
        normalise_baseline(c2w[:, :1])
    same = c2w.clone()
    same[:, 1] = same[:, 0]
    with pytest.raises(ValueError, match="cam_to_world"):
        normalise_baseline(same)


def test_kernel_choice_is_checked():
    from fova_warp.ops.sweep import sweep_with

    ref, src, pose, dist = _erp_inputs()
    with pytest.raises(ValueError, match="impl"):
        sweep_with(ref, src, pose, dist, impl="fast")
    with pytest.raises(ValueError, match="coop"):  # the cooperative kernels are CUDA-only
        sweep_with(ref, src, pose, dist, groups=4, impl="coop")
    with pytest.raises(ValueError, match="pixel"):  # the pixel kernels are gwc's only
        sweep_with(ref, src, pose, dist, groups=4, fusion="variance", impl="pixel")
    wide_ref, wide_src, _, _ = _erp_inputs(c=32)
    with pytest.raises(ValueError, match="pixel"):
        sweep_with(wide_ref, wide_src, pose, dist, groups=32, impl="pixel")
    from fova_warp.kernels import sweep as sweep_kernels
    from fova_warp.ops.sweep import generic as sweep_generic

    with pytest.raises(ValueError, match="groups"):
        sweep_kernels.pixel_width(17)
    with pytest.raises(ValueError, match="gwc only"):  # the custom op itself refuses variance by pixel
        sweep_generic.sweep_impl(*[None] * 6, False, 8, 4, 4, 1, False, True, None)
    with pytest.raises(ValueError, match="gwc only"):
        sweep_generic.sweep_backward_impl(*[None] * 7, False, 8, 4, 4, 1, False, True, None)
    # on the CPU, "auto" is the pixel kernels for gwc and the generic ones for variance
    a, _ = sweep_with(ref, src, pose, dist, groups=4, impl="pixel")
    b, _ = build_cost_volume(ref, src, pose, dist, groups=4)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    a, _ = sweep_with(ref, src, pose, dist, groups=4, fusion="variance", impl="generic")
    b, _ = build_cost_volume(ref, src, pose, dist, groups=4, fusion="variance")
    torch.testing.assert_close(a, b, rtol=0, atol=0)


@pytest.mark.parametrize("per_view", [False, True])
@pytest.mark.parametrize("culled", [False, True], ids=["erp", "cube-culled"])
def test_sweep_custom_op_passes_torch_library_opcheck(monkeypatch, per_view, culled):
    # Captures the op's real arguments from a build_cost_volume call, then lets torch check the
    # fake (meta) registration, schema and autograd against the real kernel.
    from fova_warp.ops.sweep import generic as sweep_generic

    captured = {}
    impl = sweep_generic.sweep_impl

    def spy(*args):
        captured["args"] = args
        return impl(*args)

    # eager calls run the custom op's implementation directly (ops.sweep.eager.dispatch)
    monkeypatch.setattr(sweep_api, "sweep_impl", spy)
    shape = (6, 8, 3, 3) if culled else (8, 4, 8)
    ref = torch.randn(1, *shape, dtype=torch.float64)
    src = torch.randn(1, 2, *shape, dtype=torch.float64)
    poses = torch.eye(4, dtype=torch.float64).repeat(1, 2, 1, 1)
    poses[:, :, 0, 3] = torch.tensor([0.3, -0.2], dtype=torch.float64)
    d = sweep_ops.reciprocal_tangent_distances(0.5, 10.0, 4, dtype=torch.float64)
    faces = torch.tensor([[1, 0, 0, 1, 1, 0]], dtype=torch.bool) if culled else None
    sweep_ops.build_cost_volume(ref, src, poses, d, groups=2, per_view=per_view, ref_faces=faces)
    args = list(captured["args"])
    args[0] = args[0].clone().requires_grad_(True)
    args[1] = args[1].clone().requires_grad_(True)
    torch.library.opcheck(sweep_generic.sweep_op, tuple(args))


@wp.struct
class Taps:
    """One projection's answer: seen (0 or 1), the bilinear taps' faces and texels, their weights."""

    seen: wp.int32
    faces: sk.vec8i
    texels: sk.vec8i
    weights: wp.vec4f


@wp.kernel(enable_backward=False)
def project_both(
    rot: wp.array(dtype=wp.mat33d),
    trans_point: wp.array2d(dtype=wp.vec3d),
    grid: wp.vec4i,
    valid: wp.array2d(dtype=wp.uint8),
    # outputs: [i, 0] by view_taps; [i, 1] by erp_view_taps_lean, for an ERP source only
    taps: wp.array2d(dtype=Taps),
):
    i = wp.tid()
    cube, width, height, has_valid = grid[0], grid[1], grid[2], grid[3]
    trans, point = trans_point[i, 0], trans_point[i, 1]
    s0, f0, t0, w0, c0 = sk.view_taps(cube, rot[i], trans, point, width, height, valid, 0, has_valid, wp.float32(0.0))
    taps[i, 0] = Taps(wp.where(s0, 1, 0), f0, t0, w0)
    if cube == 0:
        s1, f1, t1, w1, c1 = sk.erp_view_taps_lean(rot[i], trans, point, width, height, valid, 0, has_valid)
        taps[i, 1] = Taps(wp.where(s1, 1, 0), f1, t1, w1)


def project(rots, trans, points, cube: int, width: int, height: int, valid: np.ndarray, has_valid: int):
    """`project_both` on the CPU over (n, 3, 3) rotations and (n, 3) translations and points
    (float64, the sweep's geometry dtype); -> an (n, 2) structured array with Taps' fields."""
    taps = wp.zeros((len(rots), 2), dtype=Taps, device="cpu")
    wp.launch(
        project_both,
        dim=len(rots),
        inputs=[
            wp.array(np.asarray(rots, np.float64), dtype=wp.mat33d, device="cpu"),
            wp.array(np.stack([trans, points], axis=1).astype(np.float64), dtype=wp.vec3d, device="cpu"),
            wp.vec4i(cube, width, height, has_valid),
            wp.array(valid, dtype=wp.uint8, device="cpu"),
        ],
        outputs=[taps],
        device="cpu",
    )
    return taps.numpy()


def test_projection_of_non_finite_values_stays_on_valid_texels():
    """The CUDA op queues its kernels before it reads the verdict on the poses and distances, so
    a non-finite pose or distance must still project to texels inside the grid."""
    bad = (float("nan"), float("inf"), -float("inf"), 1.0e300)  # the last one's square overflows
    rng = np.random.default_rng(0)
    rots, transs, points = [], [], []
    for x in bad:
        for slot in range(3):
            for where in ("rot", "trans", "point"):
                r, t, p = np.eye(3), rng.normal(size=3), rng.normal(size=3)
                if where == "rot":
                    r[slot, (slot + 1) % 3] = x
                elif where == "trans":
                    t[slot] = x
                else:
                    p[slot] = x
                rots.append(r)
                transs.append(t)
                points.append(p)
    for cube, width, height in ((0, 8, 4), (1, 4, 4)):
        rows = 6 if cube else 1
        taps = project(rots, transs, points, cube, width, height, np.ones((rows, width * height), np.uint8), 1)
        f, t = taps["faces"][:, 0], taps["texels"][:, 0]
        assert f.min() >= 0 and f.max() < rows, (cube, f)
        assert t.min() >= 0 and t.max() < width * height, (cube, t)


def test_texel_forward_rejects_settings_it_has_no_kernel_for():
    with pytest.raises(ValueError, match="batch must be 4 or 8"):
        sk.texel_forward(wp.float32, 4, False, batch=5)
    with pytest.raises(ValueError, match="channels_per_lane 1, 2 or 4"):
        sk.texel_forward(wp.float32, 3, False)
    with pytest.raises(ValueError, match="feat_dtype"):
        sk.texel_forward(wp.float64, 4, False)
    assert sk.tile_pixels(sk.texel_forward(wp.float32, 4, False)) == sk.TEX_TILE
    assert sk.tile_pixels(sk.coop_kernels(wp.float32, 4, 4)[0]) == sk.COOP_TILE


def test_lean_erp_projection_matches_view_taps():
    """The texel forward's ERP projection (`erp_view_taps_lean`, the coordinates as multiply-adds)
    against `view_taps`: both in float64, so the same texels and `seen` under a source mask and
    the same float32 weights to their rounding; random points plus points on the seam, at the
    poles, at the source centre and non-finite ones."""
    rng = np.random.default_rng(1)
    n = 4000
    rots = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(n)])
    trans = rng.normal(size=(n, 3)) * 0.3
    points = rng.normal(size=(n, 3)) * rng.uniform(0.1, 20.0, size=(n, 1))
    # exact directions after the pose: the seam (x = 0, z < 0), the poles (+-y), the centre
    special = [(0.0, 0.3, -1.0), (0.0, -2.0, -0.5), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0), (1e-9, 5.0, 1e-9)]
    # unseen: the centre, a NaN, a range whose square overflows float64
    special += [(0.0, 0.0, 0.0), (float("nan"), 0.0, 1.0), (1.0e200, 0.0, 0.0)]
    for k, q in enumerate(special):
        rots[k] = np.eye(3)
        trans[k] = 0.0
        points[k] = q
    for width, height in ((16, 8), (64, 32), (256, 96)):
        for has_valid in (0, 1):
            mask = (rng.random((1, width * height)) > 0.1).astype(np.uint8)
            taps = project(rots, trans, points, 0, width, height, mask, has_valid)
            s, t, w = taps["seen"], taps["texels"], taps["weights"]
            np.testing.assert_array_equal(s[:, 1], s[:, 0], err_msg=f"seen, {width}x{height}, mask {has_valid}")
            on = s[:, 0] == 1
            good, bad = len(special) - 3, len(special)
            assert not s[good:bad].any() and (has_valid or on[:good].all())
            assert t.min() >= 0 and t.max() < width * height
            np.testing.assert_array_equal(t[on, 1, :4], t[on, 0, :4])
            np.testing.assert_allclose(w[on, 1], w[on, 0], rtol=0, atol=1e-6)


@pytest.mark.parametrize("per_view", [False, True])
@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_an_empty_batch_gives_empty_outputs_and_gradients(cube, per_view):
    # B = 0 once divided by zero (the views per sample are rot.shape[0] // B)
    shape = (6, 8, 4, 4) if cube else (8, 4, 8)
    ref = torch.randn(0, *shape, requires_grad=True)
    src = torch.randn(0, 2, *shape, requires_grad=True)
    pose = torch.eye(4).repeat(0, 2, 1, 1)
    vol, valid = build_cost_volume(ref, src, pose, torch.tensor([1.0, 2.0, 3.0]), groups=4, per_view=per_view)
    lead = (0, 2) if per_view else (0,)
    spatial = ((6, 4, 3, 4, 4), (6, 3, 4, 4)) if cube else ((4, 3, 4, 8), (3, 4, 8))
    assert vol.shape == (*lead, *spatial[0]) and vol.dtype == ref.dtype
    assert valid.shape == (*lead, *spatial[1]) and valid.dtype == torch.bool
    vol.sum().backward()
    assert ref.grad.shape == ref.shape and src.grad.shape == src.shape


def test_features_without_channels_are_refused_naming_ref_feat():
    # C = 0 once swept an all-NaN volume marked valid (0 % groups passes the groups check)
    ref, src = torch.randn(1, 0, 4, 8), torch.randn(1, 2, 0, 4, 8)
    with pytest.raises(ValueError, match="ref_feat must have at least one channel"):
        build_cost_volume(ref, src, torch.eye(4).repeat(1, 2, 1, 1), torch.tensor([1.0, 2.0]), groups=1)
