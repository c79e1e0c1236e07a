"""Float64-able twins of the sweep that the tests and the benchmarks share (bench/ imports these):
the naive torch sphere sweep and its projection, and the masked checks of a sweep against the
generic kernel in float64.

The naive sweep: grid_sample into the full warped (B, V, C, D, ...) volume, multiply by the
reference, then the group mean (what the authors' code does), with the projection done in torch
too. Seamless like the fused op: the ERP is padded by one texel (longitude wrap, pole crossing),
the cube by one texel from its neighbours (corners: the mean of the two texels next to them) and
sampled with a 3-D grid_sample whose depth axis picks the face. It ignores src_valid (every
point it samples counts as seen).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from factories import face_axes


def _axes(dtype, device) -> torch.Tensor:
    return face_axes(dtype, device)


def ref_rays(cube: bool, h: int, w: int, dtype=torch.float64, device="cpu") -> torch.Tensor:
    """(N, 3) unit rays through the reference texel centres (cube: face-major)."""
    if cube:
        ax = _axes(dtype, device)
        f, y, x = torch.meshgrid(*(torch.arange(n, device=device) for n in (6, w, w)), indexing="ij")
        a = (2 * x.to(dtype) + 1) / w - 1
        b = (2 * y.to(dtype) + 1) / w - 1
        p = a[..., None] * ax[f, 0] + b[..., None] * ax[f, 1] + ax[f, 2]
        return (p / p.norm(dim=-1, keepdim=True)).reshape(-1, 3)
    y, x = torch.meshgrid(torch.arange(h, device=device), torch.arange(w, device=device), indexing="ij")
    lon = ((2 * x.to(dtype) + 1) / w - 1) * math.pi
    theta = (2 * y.to(dtype) + 1) / h * math.pi / 2
    d = torch.stack([torch.sin(theta) * torch.sin(lon), -torch.cos(theta), torch.sin(theta) * torch.cos(lon)], -1)
    return d.reshape(-1, 3)


def source_points(src_from_ref: torch.Tensor, rays: torch.Tensor, distances: torch.Tensor) -> torch.Tensor:
    """Every reference ray (N, 3) at every distance ((D,) or (B, D)), in each source's frame:
    (B*V, D*N, 3)."""
    b, v = src_from_ref.shape[:2]
    dist = distances.to(src_from_ref.dtype).expand(b, -1)  # (B, D)
    pts = dist[:, :, None, None] * rays  # (B, D, N, 3)
    rot, t = src_from_ref[..., :3, :3], src_from_ref[..., :3, 3]
    q = torch.einsum("bvij,bdnj->bvdni", rot, pts) + t[:, :, None, None]
    return q.reshape(b * v, -1, 3)


def source_pixels(cube: bool, h: int, w: int, q: torch.Tensor):
    """Points (..., 3) -> (px, py, face) in a source's grid, texel centres at integers (ERP: face
    None, so that the timed naive projection does no more work than it needs)."""
    if cube:
        ax = _axes(q.dtype, q.device)
        face = torch.argmax(q @ ax[:, 2].T, dim=-1)
        fa = ax[face]
        z = (q * fa[..., 2, :]).sum(-1)
        px = ((q * fa[..., 0, :]).sum(-1) / z + 1) * w / 2 - 0.5
        py = ((q * fa[..., 1, :]).sum(-1) / z + 1) * w / 2 - 0.5
        return px, py, face
    lon = torch.atan2(q[..., 0], q[..., 2])
    theta = torch.acos((-q[..., 1] / q.norm(dim=-1)).clamp(-1, 1))
    px = (lon / math.pi + 1) * w / 2 - 0.5
    py = theta / math.pi * h - 0.5
    return px, py, None


def sampling_grid(cube: bool, h: int, w: int, src_from_ref: torch.Tensor, distances: torch.Tensor) -> torch.Tensor:
    """grid_sample coordinates into the padded sources: (B*V, D*N, 1, 3) cube (x, y, face) or
    (B*V, D*N, 1, 2) ERP, align_corners=True; distances (D,) or (B, D)."""
    rays = ref_rays(cube, h, w, src_from_ref.dtype, src_from_ref.device)
    px, py, face = source_pixels(cube, h, w, source_points(src_from_ref, rays, distances))
    if cube:
        size = w + 1  # padded width - 1
        g = torch.stack([2 * (px + 1) / size - 1, 2 * (py + 1) / size - 1, 2 * face.to(px.dtype) / 5 - 1], -1)
    else:
        g = torch.stack([2 * (px + 1) / (w + 1) - 1, 2 * (py + 1) / (h + 1) - 1], -1)
    return g[:, :, None, :]


def pad_erp(x: torch.Tensor) -> torch.Tensor:
    """(..., H, W) -> (..., H+2, W+2): rows across the poles (half a turn), then longitude wrap."""
    w = x.shape[-1]
    top = torch.roll(x[..., :1, :], w // 2, dims=-1)
    bottom = torch.roll(x[..., -1:, :], w // 2, dims=-1)
    x = torch.cat([top, x, bottom], -2)
    return torch.cat([x[..., -1:], x, x[..., :1]], -1)


def cube_pad_index(w: int, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """Two (6, W+2, W+2) flat texel indices (face*W*W + y*W + x) whose mean fills each padded texel."""
    ax = _axes(torch.float64, "cpu")
    f, y, x = torch.meshgrid(torch.arange(6), torch.arange(-1, w + 1), torch.arange(-1, w + 1), indexing="ij")

    def nearest(ff, xx, yy):
        a = (2 * xx.double() + 1) / w - 1
        b = (2 * yy.double() + 1) / w - 1
        p = a[..., None] * ax[ff, 0] + b[..., None] * ax[ff, 1] + ax[ff, 2]
        nf = torch.argmax(p @ ax[:, 2].T, dim=-1)
        na = ax[nf]
        z = (p * na[..., 2, :]).sum(-1)
        nx = torch.clamp(torch.floor(((p * na[..., 0, :]).sum(-1) / z + 1) * w / 2), 0, w - 1).long()
        ny = torch.clamp(torch.floor(((p * na[..., 1, :]).sum(-1) / z + 1) * w / 2), 0, w - 1).long()
        off = (xx < 0) | (xx >= w) | (yy < 0) | (yy >= w)
        return torch.where(off, nf * w * w + ny * w + nx, ff * w * w + yy.clamp(0, w - 1) * w + xx.clamp(0, w - 1))

    corner = ((x < 0) | (x >= w)) & ((y < 0) | (y >= w))
    i1 = nearest(f, torch.where(corner, x.clamp(0, w - 1), x), y)
    i2 = nearest(f, x, torch.where(corner, y.clamp(0, w - 1), y))
    return i1.to(device), torch.where(corner, i2, i1).to(device)


def pad_cube(x: torch.Tensor, index: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """(..., 6, C, W, W) -> (..., C, 6, W+2, W+2) for a 3-D grid_sample."""
    *lead, _, c, w, _ = x.shape
    flat = x.movedim(-3, -4).reshape(*lead, c, 6 * w * w)
    i1, i2 = (i.reshape(-1) for i in index)
    return (0.5 * (flat[..., i1] + flat[..., i2])).reshape(*lead, c, 6, w + 2, w + 2)


def naive_cost_volume(
    ref: torch.Tensor,
    src: torch.Tensor,
    grid: torch.Tensor,
    num_d: int,
    groups: int,
    fusion: str = "gwc",
    cube_index: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """Mean over sources of the fused volume: ERP (B, G, D, H, W), cube (B, 6, G, D, W, W).

    ref (B, C, H, W) / (B, 6, C, W, W); src (B, V, ...); grid from `sampling_grid`.
    """
    cube = ref.ndim == 5
    b, v = src.shape[:2]
    if cube:
        c, w = ref.shape[2], ref.shape[-1]
        n = 6 * w * w
        padded = pad_cube(src.reshape(b * v, 6, c, w, w), cube_index)
        warped = F.grid_sample(padded, grid[:, :, :, None].to(src.dtype), align_corners=True)
        refn = ref.movedim(2, 1).reshape(b, 1, c, 1, n)
    else:
        c, h, w = ref.shape[1:]
        n = h * w
        padded = pad_erp(src.reshape(b * v, c, h, w))
        warped = F.grid_sample(padded, grid.to(src.dtype), align_corners=True)
        refn = ref.reshape(b, 1, c, 1, n)
    warped = warped.reshape(b, v, c, num_d, n)  # the materialised warped volume
    if fusion == "gwc":
        vol = (warped * refn).reshape(b, v, groups, c // groups, num_d, n).mean(3).mean(1)
    else:
        x = torch.cat([refn.expand(b, 1, c, num_d, n), warped], 1)
        vol = x.var(1, unbiased=False).reshape(b, groups, c // groups, num_d, n).mean(2)
    if cube:
        return vol.reshape(b, groups, num_d, 6, w, w).movedim(3, 1)
    return vol.reshape(b, groups, num_d, h, w)


# ------------------------------------------------------------------ masked checks


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    """||a - b|| / ||b|| in float64 (NaN where a is not finite)."""
    a, b = a.detach().double(), b.detach().double()
    if not torch.isfinite(a).all():
        return float("nan")
    return float((a - b).norm() / b.norm().clamp(min=1e-300))


def check_masked(
    cube: bool,
    fusion: str,
    per_view: bool,
    gen: torch.Generator,
    dist: torch.Tensor,
    case: tuple,
    sweep: Callable,
    impl: str = "coop",
    poison: Callable[[], None] = lambda: None,
) -> list[str]:
    """Masked forward, valid and both gradients of `sweep(..., impl=impl)` (ops.sweep.sweep_with
    or a stand-in) in float32 and float16 against the generic kernel in float64, at every point:
    the sweep's geometry is float64 in every dtype, so a source mask's taps are the reference's
    even where a point lies a rounding error from a texel centre; `case`: factories.masked_case's
    (pose, ref64, src64, mask), on the sweep's device; `poison` runs before each checked call.
    Prints each check and returns the failed ones' names."""
    pose, ref64, src64, mask = case
    v = pose.shape[1]
    device = ref64.device
    ref64.requires_grad_(True)
    src64.requires_grad_(True)
    want, want_valid = sweep(ref64, src64, pose, dist, fusion=fusion, src_valid=mask, per_view=per_view, impl="generic")
    seed = torch.randn(want.shape, generator=gen).to(device, torch.float64)
    g_ref, g_src = torch.autograd.grad((want * seed).sum(), (ref64, src64))
    failed = []
    for dtype, tol in ((torch.float32, 1e-5), (torch.float16, 3e-3)):
        r = ref64.detach().to(dtype).requires_grad_(True)
        s = src64.detach().to(dtype).requires_grad_(True)
        poison()
        vol, valid = sweep(r, s, pose, dist, fusion=fusion, src_valid=mask, per_view=per_view, impl=impl)
        gr, gs = torch.autograd.grad((vol.double() * seed).sum(), (r, s))
        errs = (rel(vol, want), rel(gr, g_ref), rel(gs, g_src))
        same = torch.equal(valid, want_valid)
        ok = all(x < tol * 3 for x in errs) and same
        kind = f"{'cube' if cube else 'erp'} V={v} {fusion}{' per_view' if per_view else ''}"
        name = f"{kind} masked {str(dtype)[6:]}"
        print(
            f"check fwd+grad {name} {impl}: vol {errs[0]:.2e} d_ref {errs[1]:.2e} d_src {errs[2]:.2e} "
            f"valid {'equal' if same else 'DIFFER'} "
            f"{'ok' if ok else 'FAIL'}",
            flush=True,
        )
        if not ok:
            failed.append(name + " grad")
    return failed
