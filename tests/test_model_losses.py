"""The log-L1 distance loss and the depth metrics against hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch

from fova_warp.losses import distance_loss, downsample_nearest, log_l1
from fova_warp.metrics import METRIC_KEYS, depth_metrics

NAN = float("nan")


def test_log_l1_masks_nan_zero_and_negative_gt_and_averages_per_sample_first():
    pred = torch.tensor([[[[1.0, 2.0], [4.0, 8.0]]], [[[1.0, 1.0], [1.0, NAN]]]])
    gt = torch.tensor([[[[2.0, 2.0], [0.0, -1.0]]], [[[math.e, 1.0], [NAN, NAN]]]])
    # sample 0: valid (1 vs 2), (2 vs 2) -> (log 2 + 0) / 2; sample 1: (1 vs e), (1 vs 1) -> 1 / 2;
    # the NaN prediction sits on unknown GT
    expected = 0.5 * (0.5 * math.log(2.0) + 0.5)
    got = log_l1(pred, gt)
    torch.testing.assert_close(got, torch.tensor(expected))


def test_log_l1_leaves_out_samples_without_gt_and_keeps_gradients_finite():
    pred = torch.tensor([[[[2.0, NAN]]], [[[3.0, 3.0]]]], requires_grad=True)
    gt = torch.tensor([[[[1.0, NAN]]], [[[NAN, 0.0]]]])
    loss = log_l1(pred, gt)
    torch.testing.assert_close(loss, torch.tensor(math.log(2.0)))
    loss.backward()
    assert torch.isfinite(pred.grad).all()
    torch.testing.assert_close(pred.grad, torch.tensor([[[[0.5, 0.0]]], [[[0.0, 0.0]]]]))
    empty = log_l1(pred, torch.full_like(gt, NAN))
    assert float(empty.detach()) == 0.0 and empty.requires_grad


def test_distance_loss_sums_coarse_and_refined_with_gt_sampled_at_block_centres():
    gt = torch.arange(1.0, 65.0).reshape(1, 1, 8, 8)
    coarse = torch.tensor([[[[gt[0, 0, 2, 2], gt[0, 0, 2, 6]], [gt[0, 0, 6, 2], 2 * gt[0, 0, 6, 6]]]]])
    refined = gt * 2.0
    loss, parts = distance_loss({"coarse": coarse, "refined": refined}, gt)
    torch.testing.assert_close(parts["coarse"], torch.tensor(math.log(2.0) / 4))
    torch.testing.assert_close(parts["refined"], torch.tensor(math.log(2.0)))
    torch.testing.assert_close(loss, parts["coarse"] + parts["refined"])
    loss_c, parts_c = distance_loss({"coarse": coarse, "refined": None}, gt)
    assert set(parts_c) == {"coarse"} and torch.equal(loss_c, parts["coarse"])
    assert torch.equal(downsample_nearest(gt, 4), gt[..., 2::4, 2::4])


def test_distance_loss_on_cube_layout_and_shape_checks():
    gt = torch.full((2, 6, 1, 8, 8), 2.0)
    gt[0, 4] = NAN
    out = {"coarse": torch.full((2, 6, 1, 2, 2), 2.0), "refined": torch.full((2, 6, 1, 8, 8), 2.0 * math.e)}
    out["coarse"][0, 4] = NAN  # a culled face
    loss, parts = distance_loss(out, gt)
    torch.testing.assert_close(parts["refined"], torch.tensor(1.0))
    torch.testing.assert_close(parts["coarse"], torch.tensor(0.0))
    with pytest.raises(ValueError, match="integer multiple"):
        distance_loss({"coarse": torch.ones(2, 6, 1, 3, 3)}, gt)
    with pytest.raises(ValueError, match="must agree"):
        distance_loss({"coarse": torch.ones(2, 1, 2, 2)}, gt)


def test_depth_metrics_match_hand_computed_values_per_image_then_mean():
    pred = torch.tensor([[1.0, 2.0, 4.5, 9.0], [2.0, 2.0, 2.0, 2.0]])
    gt = torch.tensor([[1.0, 1.0, 5.0, NAN], [1.0, 0.0, 2.0, 4.0]])
    # image 0 over 3 pixels: |d|/g = 0, 1, 0.1; d^2/g = 0, 1, 0.05; d^2 = 0, 1, 0.25; ratios 1, 2, 1.11
    # image 1 over 3 pixels (zero GT masked): (2 vs 1), (2 vs 2), (2 vs 4)
    lg = math.log
    img0 = {
        "abs_rel": 1.1 / 3,
        "sq_rel": 1.05 / 3,
        "rmse": math.sqrt(1.25 / 3),
        "log_rmse": math.sqrt((lg(2) ** 2 + lg(0.9) ** 2) / 3),
        "delta1": 2 / 3,
        "delta2": 2 / 3,
        "delta3": 2 / 3,
    }
    img1 = {
        "abs_rel": (1 + 0 + 0.5) / 3,
        "sq_rel": (1 + 0 + 1) / 3,
        "rmse": math.sqrt((1 + 0 + 4) / 3),
        "log_rmse": math.sqrt(2 * lg(2) ** 2 / 3),
        "delta1": 1 / 3,
        "delta2": 1 / 3,
        "delta3": 1 / 3,
    }
    per = depth_metrics(pred, gt, reduction="none")
    mean = depth_metrics(pred, gt)
    assert set(mean) == set(METRIC_KEYS)
    for k in METRIC_KEYS:
        torch.testing.assert_close(per[k], torch.tensor([img0[k], img1[k]], dtype=torch.float64))
        torch.testing.assert_close(mean[k], torch.tensor((img0[k] + img1[k]) / 2, dtype=torch.float64))


def test_depth_metrics_clamp_both_maps_and_skip_images_without_gt():
    pred = torch.tensor([[0.1, 20.0], [1.0, 1.0]])
    gt = torch.tensor([[0.2, 30.0], [NAN, NAN]])
    m = depth_metrics(pred, gt, clamp=(0.2, 10.0))
    assert float(m["abs_rel"]) < 1e-7 and float(m["delta1"]) == 1.0  # both clamp to (0.2, 10)
    unclamped = depth_metrics(pred, gt)
    torch.testing.assert_close(unclamped["abs_rel"], torch.tensor((0.5 + 1 / 3) / 2, dtype=torch.float64))
    assert math.isnan(float(depth_metrics(pred, gt, reduction="none")["rmse"][1]))
    with pytest.raises(ValueError, match="clamp"):
        depth_metrics(pred, gt, clamp=(10.0, 0.2))


def test_log_l1_pulls_up_predictions_below_its_floor():
    pred = torch.tensor([[[[1e-5]]]], requires_grad=True)
    loss = log_l1(pred, torch.tensor([[[[1.0]]]]))
    torch.testing.assert_close(loss.detach(), torch.tensor(-math.log(1e-3)))
    loss.backward()
    assert float(pred.grad) < 0  # descending the loss raises the prediction


def _ce_reference(logits, distances, gt) -> float:
    """hypothesis_cross_entropy in float64 by loops: per pixel, the bracketing pair by a linear
    scan, the split in log distance, log-softmax by hand; mean per sample, then over samples."""
    lg, d, g = logits.double(), distances.double(), gt.double()
    log_d = [math.log(x) for x in d.tolist()]
    per_sample = []
    for b in range(lg.shape[0]):
        total, count = 0.0, 0
        flat_l = lg[b].reshape(-1, *lg.shape[-3:])  # (S, D, h, w)
        flat_g = g[b].reshape(-1, *g.shape[-2:])  # (S, h, w)
        for s in range(flat_l.shape[0]):
            for i in range(flat_l.shape[-2]):
                for j in range(flat_l.shape[-1]):
                    col, x = flat_l[s, :, i, j].tolist(), flat_g[s, i, j].item()
                    if not (math.isfinite(x) and x > 0) or not all(math.isfinite(c) for c in col):
                        continue
                    lx = min(max(math.log(x), log_d[0]), log_d[-1])
                    k = next(k for k in range(1, len(log_d)) if lx <= log_d[k])
                    f = (lx - log_d[k - 1]) / (log_d[k] - log_d[k - 1])
                    top = max(col)
                    lse = top + math.log(sum(math.exp(c - top) for c in col))
                    total -= (1 - f) * (col[k - 1] - lse) + f * (col[k] - lse)
                    count += 1
        if count:
            per_sample.append(total / count)
    return sum(per_sample) / len(per_sample) if per_sample else 0.0


def test_hypothesis_cross_entropy_matches_a_float64_reference_with_masks_and_out_of_range_gt():
    from fova_warp.losses import hypothesis_cross_entropy
    from fova_warp.ops.sweep.hypotheses import reciprocal_tangent_distances

    g = torch.Generator().manual_seed(3)
    d = reciprocal_tangent_distances(0.25, 20.0, 8)
    logits = 3.0 * torch.randn(3, 8, 4, 5, generator=g)
    gt = torch.exp(torch.empty(3, 1, 4, 5).uniform_(math.log(0.1), math.log(40.0), generator=g))
    gt[0, 0, 0, 0], gt[0, 0, 0, 1], gt[0, 0, 0, 2] = d[3], 0.1, 40.0  # on a hypothesis, below, above
    gt[0, 0, 1, :2] = float("nan")
    gt[1, 0, 2, 3] = -1.0
    logits[1, :, 0, :] = float("nan")  # outside a training window
    gt[2] = float("nan")  # a sample without GT leaves the mean
    logits.requires_grad_(True)
    ce = hypothesis_cross_entropy(logits, d, gt)
    assert ce.dtype == torch.float32
    assert ce.item() == pytest.approx(_ce_reference(logits.detach(), d, gt), rel=1e-5)
    ce.backward()
    assert torch.isfinite(logits.grad).all() and logits.grad[2].abs().max() == 0
    assert logits.grad[1, :, 0, :].abs().max() == 0

    # cube layout (B, 6, D, w, w), and at its optimum the volume's geometric mean is the GT
    cube = torch.randn(1, 6, 8, 2, 2, generator=g)
    cube_gt = torch.exp(torch.empty(1, 6, 1, 2, 2).uniform_(math.log(0.3), math.log(15.0), generator=g))
    assert hypothesis_cross_entropy(cube, d, cube_gt).item() == pytest.approx(_ce_reference(cube, d, cube_gt), rel=1e-5)
    target = torch.zeros_like(cube)
    lo = torch.searchsorted(torch.log(d), torch.log(cube_gt)).clamp(1, 7) - 1
    f = (torch.log(cube_gt) - torch.log(d)[lo]) / (torch.log(d)[lo + 1] - torch.log(d)[lo])
    target.scatter_(2, lo, 1 - f).scatter_(2, lo + 1, f)
    torch.testing.assert_close(torch.exp((target * torch.log(d).view(1, 1, 8, 1, 1)).sum(2, keepdim=True)), cube_gt)


def test_hypothesis_cross_entropy_checks_shapes_and_joins_distance_loss_weighted():
    from fova_warp.losses import hypothesis_cross_entropy

    d = torch.linspace(1.0, 8.0, 8)
    with pytest.raises(ValueError, match=r"logits \(2, 8, 4, 4\) and gt \(2, 1, 8, 8\)"):
        hypothesis_cross_entropy(torch.zeros(2, 8, 4, 4), d, torch.ones(2, 1, 8, 8))
    with pytest.raises(ValueError, match=r"distances \(7,\) must be \(8,\)"):
        hypothesis_cross_entropy(torch.zeros(2, 8, 4, 4), d[:7], torch.ones(2, 1, 4, 4))
    coarse = torch.full((2, 1, 4, 4), 2.0)
    logits = torch.randn(2, 8, 4, 4)
    gt = torch.full((2, 1, 16, 16), 3.0)
    out = {"coarse": coarse, "refined": None, "distances": d, "logits": logits}
    plain, parts = distance_loss(out, gt)
    assert set(parts) == {"coarse"}
    both, parts = distance_loss(out, gt, hypothesis_ce=0.25)
    ce = hypothesis_cross_entropy(logits, d, downsample_nearest(gt, 4))
    assert parts["hypothesis_ce"].item() == pytest.approx(0.25 * ce.item())
    assert both.item() == pytest.approx(plain.item() + 0.25 * ce.item())
    with pytest.raises(ValueError, match="hypothesis_ce needs the volume's logits"):
        distance_loss({"coarse": coarse, "refined": None}, gt, hypothesis_ce=0.25)
