"""An analytic scene: the reference camera at the centre of a textured sphere of radius R.

Every reference ray meets the sphere at distance R, so with features = the rendered colours the
hypothesis at R must win (maximum correlation, minimum variance) at nearly every pixel that a
source sees. Sources sit inside the sphere, displaced and rotated; their canonical images are
rendered by intersecting their own rays with the sphere (no kernel code involved).

The colours come in (cos, sin) pairs of plane waves of the hit direction, so every pair has unit
norm and a group's correlation peaks exactly where the colours agree. Pixels whose rays point
within 20 degrees of every source's baseline (near the epipoles: no parallax, the distance
cannot be observed) are left out.
"""

from __future__ import annotations

import pytest
import torch
from test_sweep import cube_rays, erp_rays, random_rotations

from fova_warp.ops.sweep import build_cost_volume

RADIUS = 2.0
CHANNELS = 8
GROUPS = 2


def texture(points: torch.Tensor) -> torch.Tensor:
    """(N, 3) points on the sphere -> (C, N) colours: (cos, sin) of C/2 plane waves of the direction."""
    k = torch.randn(CHANNELS // 2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 3.0
    phase = (points / points.norm(dim=-1, keepdim=True)) @ k.T
    return torch.stack([torch.cos(phase), torch.sin(phase)], 2).reshape(-1, CHANNELS).T


def render(rays: torch.Tensor, rot: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """Colours seen along canonical rays (N, 3) of a camera at `centre` with world_from_cam = rot^T."""
    r = rays @ rot  # rows: rot^T ray, the rays in the world frame
    cr = r @ centre
    s = -cr + torch.sqrt(cr * cr - centre @ centre + RADIUS**2)
    return texture(centre + s[:, None] * r)


def scene(cube: bool, num_src: int, seed: int):
    h, w = (24, 24) if cube else (48, 96)
    rays = cube_rays(w) if cube else erp_rays(h, w)
    gen = torch.Generator().manual_seed(seed)
    rots = random_rotations(num_src, gen)
    centres = (torch.rand(num_src, 3, dtype=torch.float64, generator=gen) * 2 - 1) * 0.5 * RADIUS
    ref = render(rays, torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64))
    srcs = torch.stack([render(rays, rots[i], centres[i]) for i in range(num_src)])
    pose = torch.eye(4, dtype=torch.float64).repeat(1, num_src, 1, 1)
    pose[0, :, :3, :3] = rots
    pose[0, :, :3, 3] = -torch.einsum("vij,vj->vi", rots, centres)
    shape = (6, CHANNELS, w, w) if cube else (CHANNELS, h, w)

    def layout(feat):  # (C, N) with N face-major -> the canonical tensor layout
        if cube:
            return feat.reshape(CHANNELS, 6, w, w).transpose(0, 1)
        return feat.reshape(shape)

    sin_baseline = torch.stack([torch.linalg.cross(rays, c.expand_as(rays)).norm(dim=-1) / c.norm() for c in centres])
    observable = sin_baseline.max(0).values > 0.34
    return layout(ref), torch.stack([layout(s) for s in srcs]), pose, observable


@pytest.mark.parametrize("num_src", [1, 2], ids=["two-views", "three-views"])
@pytest.mark.parametrize("cube", [False, True], ids=["erp", "cube"])
def test_true_radius_wins_inside_a_textured_sphere(cube, num_src):
    ref, src, pose, observable = scene(cube, num_src, seed=num_src + 10 * cube)
    dist = RADIUS * torch.tensor([0.5, 0.7, 1.0, 1.5, 3.0], dtype=torch.float64)
    true_index = 2
    gwc, valid = build_cost_volume(ref[None], src[None], pose, dist, fusion="gwc", groups=GROUPS)
    var, valid_v = build_cost_volume(ref[None], src[None], pose, dist, fusion="variance", groups=GROUPS)
    torch.testing.assert_close(valid, valid_v)
    gdim = 2 if cube else 1  # the group axis, followed by the hypotheses
    seen = valid.all(dim=gdim)[0].reshape(-1)  # pixels seen at every hypothesis, face-major
    assert seen.float().mean() > 0.99
    keep = seen & observable
    assert keep.float().mean() > 0.85
    best_gwc = (gwc.mean(gdim).argmax(gdim) == true_index)[0].reshape(-1)
    best_var = (var.mean(gdim).argmin(gdim) == true_index)[0].reshape(-1)
    assert best_gwc[keep].float().mean() > 0.9
    assert best_var[keep].float().mean() > 0.98
