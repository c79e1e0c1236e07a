"""`build_cost_volume`, the sphere-sweep cost volume's public call: it checks its inputs once,
flattens them into the kernels' layouts (views, no copies of the feature maps) and picks the
kernels: the cooperative CUDA ones (`cuda.py`, tuned by a `SweepTuning`) or the generic and pixel
ones (`generic.py`, the CPU's), each a custom op run eagerly through `eager.dispatch`.
"""

from __future__ import annotations

import weakref

import torch

from fova_warp._warp import WP_DTYPE, launch_stream, launch_tensors, wp_device
from fova_warp.checks import check_device, check_floating, check_mask
from fova_warp.kernels import sweep as _k

from .common import FUSIONS, GEOMETRY_DTYPE
from .cuda import coop_config, sweep_coop_grad, sweep_coop_impl, sweep_coop_op, sweep_coop_setup
from .eager import dispatch
from .generic import sweep_grad, sweep_impl, sweep_op, sweep_setup
from .tuning import SweepTuning, default_tuning

__all__ = ["build_cost_volume", "sweep_with"]

_FLOATS = (torch.float16, torch.float32, torch.float64)
_MAX_ELEMENTS = 2**31 - 1  # Warp's array shapes and strides are int32
_IMPLS = ("auto", "generic", "pixel", "coop")


def build_cost_volume(
    ref_feat: torch.Tensor,
    src_feats: torch.Tensor,
    src_from_ref: torch.Tensor,
    distances: torch.Tensor,
    *,
    fusion: str = "gwc",
    groups: int = 8,
    src_valid: torch.Tensor | None = None,
    per_view: bool = False,
    ref_faces: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sphere-sweep cost volume between a reference and V source feature maps (paper Eq. 2-3).

    ref_feat: ERP (B, C, H, W) (W even) or cube (B, 6, C, W, W), float16/32/64; float16 is
        accumulated in float32. bfloat16 (bfloat16 autocast) is swept as float32, and the
        volume is returned in bfloat16.
    src_feats: (B, V, C, H, W) or (B, V, 6, C, W, W), V >= 1, ref_feat's dtype and device.
    src_from_ref: (B, V, 4, 4) floating; X_src = R X_ref + t maps the reference's canonical frame
        into each source's canonical frame (only the top 3x4 is used).
    distances: hypotheses along the reference rays, > 0: (D,), (B, D) or per pixel
        (B, D, H, W) / (B, 6, D, W, W). No gradient flows to them or to the poses.
    fusion: "gwc" (mean over each group's C/G channels of ref * source, averaged over the
        sources that see the point) or "variance" (per-channel variance over the reference and
        the sources that see it, averaged within each group).
    groups: G, dividing C.
    src_valid: optional (B, V, H, W) / (B, V, 6, W, W) bool, the source pixels holding data.
    per_view: keep the source axis instead of averaging over sources.
    ref_faces: cube only, optional (B, 6) bool, the reference faces to sweep (face culling: a
        face with no valid pixel need not be computed); the others come back zero and unseen,
        with no gradient.

    A source sees a point when the point is not at its centre and all of its bilinear taps land
    on pixels marked valid. Returns (volume, valid), volume of ref_feat's dtype:
      ERP  (B, G, D, H, W) and (B, D, H, W) bool; with per_view (B, V, G, D, H, W), (B, V, D, H, W);
      cube (B, 6, G, D, W, W) and (B, 6, D, W, W); with per_view (B, V, 6, G, D, W, W), (B, V, 6, D, W, W).
    `valid` is where at least one source (per_view: that source) saw the point; the volume is 0
    elsewhere. Differentiable w.r.t. ref_feat and src_feats; the warped (B, V, C, D, ...) volume
    is never formed.
    """
    return sweep_with(
        ref_feat,
        src_feats,
        src_from_ref,
        distances,
        fusion=fusion,
        groups=groups,
        src_valid=src_valid,
        per_view=per_view,
        ref_faces=ref_faces,
        impl="auto",
    )


def sweep_with(
    ref_feat: torch.Tensor,
    src_feats: torch.Tensor,
    src_from_ref: torch.Tensor,
    distances: torch.Tensor,
    *,
    fusion: str = "gwc",
    groups: int = 8,
    src_valid: torch.Tensor | None = None,
    per_view: bool = False,
    ref_faces: torch.Tensor | None = None,
    impl: str = "auto",
    tuning: SweepTuning | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """`build_cost_volume` with a choice of kernels (tests and benchmarks pin one):
    "generic" (thread per hypothesis and pixel, channels-first; CPU and CUDA, any shape and
    dtype), "pixel" (gwc with G <= 16: thread per pixel looping over the hypotheses, a channel
    loop per distinct source texel; CPU and CUDA, fastest on the CPU), "coop" (CUDA,
    float16/32, C/32 in {1, 2, 4} channels per lane, gwc or variance with one source or per
    view; channels-last features are used in place, others are transposed into a copy) or
    "auto" (coop where it applies on CUDA, pixel where it applies on the CPU, else generic).
    `tuning`: how the cooperative kernels are built and scheduled (default_tuning(dtype, layout)
    when None); the other kernels have no options."""
    if impl not in _IMPLS:
        raise ValueError(f"impl must be one of {_IMPLS}, got {impl!r}")
    if tuning is not None and not isinstance(tuning, SweepTuning):
        raise TypeError(f"tuning must be a SweepTuning or None, got {type(tuning).__name__}")
    # the kernels load float16/32/64 only; bfloat16 has float32's range, so it is swept in float32
    bf16 = isinstance(ref_feat, torch.Tensor) and ref_feat.dtype == torch.bfloat16
    if bf16:
        if not isinstance(src_feats, torch.Tensor) or src_feats.dtype != torch.bfloat16:
            got = src_feats.dtype if isinstance(src_feats, torch.Tensor) else type(src_feats).__name__
            raise TypeError(f"src_feats must have ref_feat's dtype torch.bfloat16, got {got}")
        ref_feat, src_feats = ref_feat.float(), src_feats.float()
    cube, b, v, c, h, w = _check_features(ref_feat, src_feats)
    device = ref_feat.device
    if fusion not in FUSIONS:
        raise ValueError(f"fusion must be one of {sorted(FUSIONS)}, got {fusion!r}")
    if isinstance(groups, bool) or not isinstance(groups, int) or groups < 1 or c % groups:
        raise ValueError(f"groups must be a positive integer dividing C={c}, got {groups!r}")
    check_floating("src_from_ref", src_from_ref, device)
    if src_from_ref.shape != (b, v, 4, 4):
        raise ValueError(f"src_from_ref must be (B, V, 4, 4) = ({b}, {v}, 4, 4), got {tuple(src_from_ref.shape)}")
    check_floating("distances", distances, device)
    if distances.numel() == 0:
        raise ValueError(f"distances must hold at least one hypothesis, got {tuple(distances.shape)}")
    dist_geo = distances.detach().to(GEOMETRY_DTYPE)  # converted once, for the views and the checks
    dist = _distance_view(dist_geo, cube, b, h, w)
    # Warp arrays and the kernels' flat offsets are 32-bit: a larger tensor would wrap silently.
    volume = b * (v if per_view else 1) * dist.shape[1] * groups * dist.shape[2] * dist.shape[3]
    largest = max(volume, src_feats.numel(), distances.numel())
    if largest > _MAX_ELEMENTS:
        raise ValueError(
            f"build_cost_volume: this call's volume or inputs hold {largest} elements, more than the "
            f"kernels' 32-bit indices reach ({_MAX_ELEMENTS}); sweep fewer hypotheses, views or samples at a time"
        )
    rot, trans, bad = _prepare_geometry(src_from_ref, dist_geo)
    pending = None
    # Reading the verdict needs the host to see it, which CUDA-graph capture forbids: a captured
    # call (fova_warp.graphs) checks its inputs on the host before every replay instead.
    capturing = ref_feat.is_cuda and torch.cuda.is_current_stream_capturing()
    if not capturing and not (ref_feat.is_cuda and _already_checked(src_from_ref, distances)):
        if ref_feat.is_cuda:
            # The verdict travels to pinned memory behind the inputs and is read once the sweep is
            # queued, so the host waits for the inputs, not for the sweep, and the GPU does not idle
            # through the rest of this call. Queuing first is safe: the kernels clamp non-finite
            # projections to valid texels and count them unseen; a bad call's volume is dropped.
            verdict = torch.empty(2, dtype=torch.int32, pin_memory=True)
            verdict.copy_(bad, non_blocking=True)
            ready = torch.cuda.Event()
            ready.record(torch.cuda.current_stream(device))
            pending = (verdict, ready)
        else:
            _raise_on_bad_values(bad.tolist())
    f = 6 if cube else 1
    valid_rows = None
    if src_valid is not None:
        check_mask("src_valid", src_valid, (b, v, 6, w, w) if cube else (b, v, h, w), device)
        valid_rows = src_valid.contiguous().view(torch.uint8).reshape(b * v * f, -1)
    if ref_faces is not None:
        if not cube:
            raise ValueError("ref_faces applies to cube maps only (an ERP has no faces to cull)")
        check_mask("ref_faces", ref_faces, (b, 6), device)
    npix = dist.shape[-1]
    coop_ok = (
        ref_feat.is_cuda
        and coop_config(c, groups, ref_feat.dtype) is not None
        and (fusion == "gwc" or per_view or v == 1)
    )
    if impl == "coop" and not coop_ok:
        raise ValueError(f"impl='coop' does not cover this call (device, dtype, C={c}, groups={groups}, fusion)")
    pixel_ok = fusion == "gwc" and groups <= _k.PIX_MAX_GROUPS
    if impl == "pixel" and not pixel_ok:
        raise ValueError(f"impl='pixel' covers gwc with groups <= {_k.PIX_MAX_GROUPS}, got {fusion!r}, groups={groups}")
    use_coop = impl in ("auto", "coop") and coop_ok
    by_pixel = impl == "pixel" or (impl == "auto" and not ref_feat.is_cuda and pixel_ok)
    # the arguments every sweep op starts with (after the features): mask, geometry, layout
    shared = (valid_rows, rot, trans, dist, cube, w, h, groups, FUSIONS[fusion], per_view)
    if use_coop:
        ref_in, src_in = _channels_last(ref_feat, src_feats, cube, b, v, c, npix)
        # 16-byte vector loads need aligned rows (a view into a larger tensor may not be).
        ref_in, src_in = (t if t.data_ptr() % 16 == 0 else t.clone() for t in (ref_in, src_in))
        tuned = (tuning or default_tuning(ref_feat.dtype, cube, device)).as_ints()
        args = (ref_in, src_in, *shared, tuned)
        out, valid = dispatch(sweep_coop_op, sweep_coop_impl, sweep_coop_setup, sweep_coop_grad, *args)
    else:
        if by_pixel:
            ref_in, src_in = _channels_last(ref_feat, src_feats, cube, b, v, c, npix)
        else:
            ref_in = ref_feat.contiguous().reshape(b * f, c, npix)
            src_in = src_feats.contiguous().reshape(b * v * f, c, npix)
        faces = None if ref_faces is None else ref_faces.contiguous().view(torch.uint8).reshape(-1)
        args = (ref_in, src_in, *shared, by_pixel, faces)
        out, valid = dispatch(sweep_op, sweep_impl, sweep_setup, sweep_grad, *args)
    if pending is not None:
        verdict, ready = pending
        ready.synchronize()
        _raise_on_bad_values(verdict.tolist())
        _remember_checked(src_from_ref, distances)
    d = dist.shape[2]
    lead = (b, v) if per_view else (b,)
    spatial = (6, groups, d, w, w) if cube else (groups, d, h, w)
    vspatial = (6, d, w, w) if cube else (d, h, w)
    out = out.reshape(*lead, *spatial)
    valid = valid.view(torch.bool).reshape(*lead, *vspatial)
    if ref_faces is not None and use_coop:
        # the cooperative kernels sweep every face: mask the culled ones afterwards
        keep = ref_faces.view(b, *(1,) * (len(lead) - 1), 6, 1, 1, 1, 1)
        out = torch.where(keep, out, 0.0)
        valid = valid & keep[..., 0]
    return (out.to(torch.bfloat16) if bf16 else out), valid


def _channels_last(ref_feat, src_feats, cube: bool, b: int, v: int, c: int, npix: int):
    """(B*F, Pf, C) and (B*V*F, Pf, C) channels-last features: free when they already are in memory."""
    f = 6 if cube else 1
    last = (0, 2, 3, 1) if not cube else (0, 1, 3, 4, 2)
    ref_in = ref_feat.permute(*last).contiguous().reshape(b * f, npix, c)
    src_in = src_feats.permute(0, 1, *[a + 1 for a in last[1:]]).contiguous().reshape(b * v * f, npix, c)
    return ref_in, src_in


def _check_features(ref_feat: object, src_feats: object) -> tuple[bool, int, int, int, int, int]:
    """-> (cube, B, V, C, height, width) after checking both feature maps."""
    if not isinstance(ref_feat, torch.Tensor):
        raise TypeError(f"ref_feat must be a torch.Tensor, got {type(ref_feat).__name__}")
    if not isinstance(src_feats, torch.Tensor):
        raise TypeError(f"src_feats must be a torch.Tensor, got {type(src_feats).__name__}")
    check_device("ref_feat", ref_feat)
    if ref_feat.dtype not in _FLOATS:
        raise TypeError(f"ref_feat must be float16, float32 or float64, got {ref_feat.dtype}")
    if src_feats.dtype != ref_feat.dtype:
        raise TypeError(f"src_feats must have ref_feat's dtype {ref_feat.dtype}, got {src_feats.dtype}")
    if src_feats.device != ref_feat.device:
        raise ValueError(f"src_feats must be on ref_feat's device {ref_feat.device}, got {src_feats.device}")
    if ref_feat.ndim == 4:
        cube = False
        b, c, h, w = ref_feat.shape
        if w % 2:
            raise ValueError(f"ref_feat: an ERP needs an even width (pole crossing), got {tuple(ref_feat.shape)}")
    elif ref_feat.ndim == 5 and ref_feat.shape[1] == 6 and ref_feat.shape[3] == ref_feat.shape[4]:
        cube = True
        b, _, c, h, w = ref_feat.shape
    else:
        raise ValueError(f"ref_feat must be an ERP (B, C, H, W) or a cube (B, 6, C, W, W), got {tuple(ref_feat.shape)}")
    if src_feats.ndim != ref_feat.ndim + 1 or src_feats.shape[0] != b or src_feats.shape[2:] != ref_feat.shape[1:]:
        want = "(B, V, 6, C, W, W)" if cube else "(B, V, C, H, W)"
        raise ValueError(
            f"src_feats must be {want} matching ref_feat {tuple(ref_feat.shape)}, got {tuple(src_feats.shape)}"
        )
    if c == 0:
        raise ValueError(f"ref_feat must have at least one channel, got {tuple(ref_feat.shape)}")
    v = src_feats.shape[1]
    if v < 1:
        raise ValueError(f"src_feats must hold at least one source view, got {tuple(src_feats.shape)}")
    return cube, b, v, c, h, w


def _prepare_geometry(
    src_from_ref: torch.Tensor, distances: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """distances in GEOMETRY_DTYPE -> rotations (B*V, 3, 3) and translations (B*V, 3) in
    GEOMETRY_DTYPE, and the value checks' verdict (2,) int32 (see kernels.sweep.geometry_kernel),
    from one launch."""
    b, v = src_from_ref.shape[:2]
    pose = src_from_ref.detach().reshape(b * v, 4, 4)
    if pose.dtype not in (torch.float32, torch.float64):
        pose = pose.float()
    pose = pose.contiguous()
    flat = distances.reshape(-1)
    device = pose.device
    rot = torch.empty((b * v, 3, 3), dtype=GEOMETRY_DTYPE, device=device)
    trans = torch.empty((b * v, 3), dtype=GEOMETRY_DTYPE, device=device)
    bad = torch.zeros(2, dtype=torch.int32, device=device)
    launch_tensors(
        _k.geometry_kernel(WP_DTYPE[pose.dtype]),
        max(b * v, flat.numel()),
        [pose, flat, rot, trans, bad],
        wp_device(pose),
        launch_stream(pose),
    )
    return rot, trans, bad


# The CUDA inputs whose values the last call checked: (pose, pose version, distances, distances
# version), the tensors held weakly. Reading a verdict back waits for everything queued before it
# on the stream (the previous step's backward, say), so a caller looping over the same poses and
# hypotheses would wait every call; a tensor's version counter moves with every in-place change
# torch makes to it, so while both are the same objects at the same versions their check stands.
_CHECKED: list[tuple] = []


def _already_checked(src_from_ref: torch.Tensor, distances: torch.Tensor) -> bool:
    if not _CHECKED or src_from_ref.is_inference() or distances.is_inference():
        return False
    pose_ref, pose_version, dist_ref, dist_version = _CHECKED[0]
    return (
        pose_ref() is src_from_ref
        and dist_ref() is distances
        and src_from_ref._version == pose_version
        and distances._version == dist_version
    )


def _remember_checked(src_from_ref: torch.Tensor, distances: torch.Tensor) -> None:
    _CHECKED.clear()
    if not (src_from_ref.is_inference() or distances.is_inference()):
        _CHECKED.append((weakref.ref(src_from_ref), src_from_ref._version, weakref.ref(distances), distances._version))


def _raise_on_bad_values(bad: list[bool]) -> None:
    """bad: [src_from_ref not all finite, distances not all finite and > 0]."""
    if bad[0]:
        raise ValueError("src_from_ref must be finite")
    if bad[1]:
        raise ValueError("distances must be finite and > 0")


def _distance_view(dist: torch.Tensor, cube: bool, b: int, h: int, w: int):
    """(D,), (B, D) or per pixel -> (B, F, D, Pf) (broadcast, not copied)."""
    f, npix = (6, w * w) if cube else (1, h * w)
    per_pixel = (b, 6, None, w, w) if cube else (b, None, h, w)
    if dist.ndim == 1:
        return dist.view(1, 1, -1, 1).expand(b, f, dist.shape[0], npix)
    if dist.ndim == 2 and dist.shape[0] == b:
        return dist.view(b, 1, -1, 1).expand(b, f, dist.shape[1], npix)
    if dist.ndim == len(per_pixel) and all(s is None or s == n for s, n in zip(per_pixel, dist.shape, strict=True)):
        if cube:
            return dist.reshape(b, 6, dist.shape[2], npix)
        return dist.reshape(b, 1, dist.shape[1], npix)
    want = "(B, 6, D, W, W)" if cube else "(B, D, H, W)"
    raise ValueError(f"distances must be (D,), (B, D) or {want} with B={b}, got {tuple(dist.shape)}")
