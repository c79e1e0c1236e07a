"""The whole geometric pipeline on rendered data: to_canonical (with and without ERA), the model's
relative poses and the sweep agree with the renderer's ground truth."""

from __future__ import annotations

import pytest
import torch

from fova_warp.data.folder import FolderDataset
from fova_warp.data.prerender import build_preset
from fova_warp.data.sample import collate_samples
from fova_warp.models import relative_pose
from fova_warp.ops.sweep import build_cost_volume, reciprocal_tangent_distances
from fova_warp.pipeline import canonical_camera, to_canonical


@pytest.fixture(scope="module")
def pinhole_pairs(tmp_path_factory):
    root = tmp_path_factory.mktemp("pairs")
    return FolderDataset(build_preset("indoor-pinhole-train", root / "d", num=3, width=96, height=72, progress=False))


def _photo_consistent_fraction(canon, invert_pose: bool = False) -> float:
    """Fraction of reference pixels whose min-variance hypothesis (raw colours) is within 15 % of the truth."""
    img = torch.nan_to_num(canon.images.double(), 0.0) - 0.5
    poses = relative_pose(canon.canon_to_world.double()).double()
    if invert_pose:
        poses = torch.linalg.inv(poses)
    d = reciprocal_tangent_distances(0.1, 1000.0, 64, dtype=torch.float64)
    vol, seen = build_cost_volume(
        img[:, 0], img[:, 1:], poses, d, fusion="variance", groups=3, src_valid=canon.valid[:, 1:]
    )
    score = vol[0].mean(0).masked_fill(~seen[0], float("inf"))
    best = d[score.argmin(0)]
    gt = canon.gt[0, 0].double()
    ok = torch.isfinite(gt) & canon.valid[0, 0] & seen[0].any(0)
    return float((((best - gt).abs() / gt)[ok] < 0.15).float().mean())


@pytest.mark.parametrize(("era", "shared"), [(False, False), (True, False), (True, True)])
def test_true_distance_is_photo_consistent_through_the_canonical_pipeline(pinhole_pairs, era, shared):
    camera = canonical_camera("erp", 64, 128)
    good, wrong = [], []
    for i in range(len(pinhole_pairs)):
        batch = collate_samples([pinhole_pairs[i]])
        gen = torch.Generator().manual_seed(i)
        canon = to_canonical(batch, camera, era=era, era_shared=shared, generator=gen, normalise=True)
        good.append(_photo_consistent_fraction(canon))
        wrong.append(_photo_consistent_fraction(canon, invert_pose=True))
    # Raw pixel colours match ambiguously (texture-less walls), so only a fraction of pixels is
    # right; the reversed pose convention must do clearly worse.
    print(f"era={era}: within 15 %: {good} with the right poses, {wrong} with inverted ones")
    assert sum(good) / len(good) > 0.15
    assert sum(good) > 2 * sum(wrong)


def test_shared_era_turns_each_sample_as_a_whole(pinhole_pairs):
    # one rotation per sample, relative to every view's camera: the views' canonical frames keep
    # the cameras' relative orientation; per view (the authors' ERA) they do not
    batch = collate_samples([pinhole_pairs[0], pinhole_pairs[1]])
    cam = batch.cam_to_world[..., :3, :3].double()
    camera = canonical_camera("erp", 16, 32)
    for shared in (True, False):
        canon = to_canonical(batch, camera, era=True, era_shared=shared, generator=torch.Generator().manual_seed(3))
        turn = cam.transpose(-1, -2) @ canon.canon_to_world[..., :3, :3].double()  # (B, V, 3, 3)
        same_in_sample = torch.allclose(turn[:, 0], turn[:, 1], atol=1e-6)
        assert same_in_sample == shared
        assert not torch.allclose(turn[0, 0], turn[1, 0], atol=1e-3)  # samples turn differently
        assert not torch.allclose(turn[0, 0], torch.eye(3, dtype=torch.float64), atol=1e-3)
