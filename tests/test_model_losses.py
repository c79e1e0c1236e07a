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
