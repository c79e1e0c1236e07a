"""The authors' release's own functions where ours differ on purpose: its depth hypotheses, its ERP
sweep (torch `grid_sample`) and its cube sweep (ours on its face orientation, without masks).
`ModelConfig(release_compat=True)` uses them so that the release's checkpoints
(`fova_warp.release`) compute what they were trained to compute.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from fova_warp.ops.sweep import build_cost_volume

RELEASE_PI = 3.14159  # the release's truncated pi, in its hypotheses only
SWEEP_CHUNK = 8  # hypotheses sampled at once: bounds the (B, C, chunk, h, w) temporary


def release_hypotheses(
    d_min: float, d_max: float, num: int, *, dtype: torch.dtype = torch.float32, device="cpu"
) -> torch.Tensor:
    """(num,) the release's reciprocal-tangent hypotheses, **far to near**, computed as it does.

    d = (1/h) / tan(h x), h = 3.14159 / 2, x uniform from atan((1/h)/d_max)/h to
    atan((1/h)/d_min)/h in float32. Its 3D regulariser was trained on this order.
    """
    if not (math.isfinite(d_min) and math.isfinite(d_max) and 0 < d_min < d_max):
        raise ValueError(f"d_min and d_max must be finite with 0 < d_min < d_max, got {d_min}, {d_max}")
    if isinstance(num, bool) or not isinstance(num, int) or num < 2:
        raise ValueError(f"num must be an integer >= 2, got {num!r}")
    h = RELEASE_PI / 2
    lo = torch.atan(torch.tensor((1 / h) / d_max)) / h
    hi = torch.atan(torch.tensor((1 / h) / d_min)) / h
    x = torch.linspace(float(lo), float(hi), num)
    return ((1 / h) / torch.tan(h * x)).to(dtype=dtype, device=device)


def erp_rays(h: int, w: int, *, dtype: torch.dtype = torch.float32, device="cpu") -> torch.Tensor:
    """(h, w, 3) unit rays of an ERP's pixel centres (row 0 up, centre column +z)."""
    u = (2 * torch.arange(w, dtype=dtype, device=device) + 1) / w - 1
    v = (2 * torch.arange(h, dtype=dtype, device=device) + 1) / h - 1
    phi = (u * math.pi)[None, :]
    theta = ((v + 1) * (math.pi / 2))[:, None]
    return torch.stack(
        [torch.sin(theta) * torch.sin(phi), (-torch.cos(theta)).expand(h, w), torch.sin(theta) * torch.cos(phi)], -1
    )


def release_sweep_grid(src_from_ref: torch.Tensor, distances: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """`(B, V, D, h, w, 2)` normalised (u, v) where the release samples each source's features.

    Reference rays at the h x w pixel centres, scaled by each distance `(D,)`, moved by
    `src_from_ref (B, V, 4, 4)` and projected by the ERP projection (u = phi/pi,
    v = 2 theta/pi - 1), in float32 like the release.
    """
    rays = erp_rays(h, w, device=distances.device)
    pts = distances.float().reshape(-1, 1, 1, 1) * rays  # (D, h, w, 3)
    pose = src_from_ref.float()
    rot, trans = pose[:, :, None, :3, :3], pose[:, :, None, :3, 3]  # (B, V, 1, 3, 3), (B, V, 1, 3)
    pts = torch.einsum("bvkij,dhwj->bvdhwi", rot, pts) + trans[:, :, :, None, None, :]
    x, y, z = pts.unbind(-1)
    r = torch.linalg.vector_norm(pts, dim=-1).clamp(min=1e-6)
    phi = torch.atan2(x, z)
    theta = torch.acos((-y / r).clamp(-1.0, 1.0))
    return torch.stack([phi / math.pi, theta * (2 / math.pi) - 1], -1)


def release_erp_cost_volume(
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
    """The release's ERP sweep with `build_cost_volume`'s signature (ERP, gwc, `distances (D,)`).

    Source features are sampled with `grid_sample` (bilinear, align_corners=False) at
    `release_sweep_grid`: **zero padding, no wrap at the +-pi seam, no continuation across the
    poles, no validity mask** (`src_valid` is ignored; every point counts as seen). Returns
    `(B, G, D, H, W)` (per_view: `(B, V, G, D, H, W)`), the mean over sources, and an all-true
    valid mask of `build_cost_volume`'s shape.
    """
    if fusion != "gwc" or ref_faces is not None or ref_feat.dim() != 4 or distances.dim() != 1:
        raise ValueError("the release's sweep is ERP group-wise correlation with (D,) distances only")
    b, c, h, w = ref_feat.shape
    v = src_feats.shape[1]
    if c % groups:
        raise ValueError(f"groups must divide C={c}, got {groups}")
    grid = release_sweep_grid(src_from_ref, distances, h, w).to(ref_feat.dtype)  # (B, V, D, h, w, 2)
    d = distances.shape[0]
    ref = ref_feat.reshape(b, groups, c // groups, 1, h, w)
    views = []
    for k in range(v):
        parts = []
        for s in range(0, d, SWEEP_CHUNK):
            g = grid[:, k, s : s + SWEEP_CHUNK]  # (B, n, h, w, 2)
            n = g.shape[1]
            sampled = F.grid_sample(
                src_feats[:, k], g.reshape(b, n * h, w, 2), mode="bilinear", padding_mode="zeros", align_corners=False
            )
            parts.append((ref * sampled.reshape(b, groups, c // groups, n, h, w)).mean(2))
        views.append(torch.cat(parts, 2))  # (B, G, D, h, w)
    volume = torch.stack(views, 1) if per_view else torch.stack(views, 0).mean(0)
    lead = (b, v) if per_view else (b,)
    valid = torch.ones(*lead, d, h, w, dtype=torch.bool, device=ref_feat.device)
    return volume, valid


def release_cube_cost_volume(
    ref_feat: torch.Tensor,
    src_feats: torch.Tensor,
    src_from_ref: torch.Tensor,
    distances: torch.Tensor,
    *,
    src_valid: torch.Tensor | None = None,
    **options,
) -> tuple[torch.Tensor, torch.Tensor]:
    """`build_cost_volume` on cube faces in the release's orientation (`RELEASE_FACE_AXES`: rows
    flipped from ours), like the release: seamless bilinear and no validity mask (`src_valid` is
    ignored; culled faces hold zero features and are sampled as zeros). Same shapes and options.
    """
    volume, valid = build_cost_volume(ref_feat.flip(-2), src_feats.flip(-2), src_from_ref, distances, **options)
    return volume.flip(-2), valid.flip(-2)
