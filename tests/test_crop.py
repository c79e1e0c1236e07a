"""The training-time footprint crop (fova_warp.models.crop, `FovaDepth.forward(..., crop=True)`)."""

from __future__ import annotations

import pytest
import torch

from fova_warp.models import build_model
from fova_warp.models.config import STRIDE, ModelConfig
from fova_warp.models.crop import FootprintCrop, _covering_arc


def _brute_arc(cols: list[bool]) -> int:
    """The length of the shortest circular arc holding every True column, by trying every start."""
    w = len(cols)
    best = w
    for start in range(w):
        for length in range(1, w + 1):
            if all(not cols[c] or (c - start) % w < length for c in range(w)):
                best = min(best, length)
                break
    return best


@pytest.mark.parametrize("seed", range(12))
def test_the_covering_arc_is_the_shortest_and_holds_every_column(seed):
    gen = torch.Generator().manual_seed(seed)
    w = int(torch.randint(3, 24, (1,), generator=gen))
    cols = torch.rand(w, generator=gen) < float(torch.rand(1, generator=gen)) * 0.6
    cols[int(torch.randint(0, w, (1,), generator=gen))] = True
    start, length = _covering_arc(cols)
    assert length == _brute_arc(cols.tolist())
    assert all((c - start) % w < length for c in torch.nonzero(cols).flatten().tolist())


def _footprints(gen: torch.Generator, n: int, h: int, w: int) -> torch.Tensor:
    """Random blobs: boxes anywhere (across the seam too), polar caps and one empty frame."""
    valid = torch.zeros(n, h, w, dtype=torch.bool)
    for k in range(n - 1):
        kind = k % 3
        if kind == 2:  # a cap around a pole: every longitude of the top or bottom rows
            rows = int(torch.randint(1, h // 3, (1,), generator=gen))
            valid[k, :rows] = True
            continue
        y0 = int(torch.randint(0, h - 4, (1,), generator=gen))
        hh = int(torch.randint(1, h - y0, (1,), generator=gen))
        x0 = int(torch.randint(0, w, (1,), generator=gen))
        ww = int(torch.randint(1, w // 2, (1,), generator=gen))
        cols = (torch.arange(ww) + x0) % w
        valid[k, y0 : y0 + hh][:, cols] = torch.rand(hh, ww, generator=gen) < 0.7
        valid[k, y0, cols[0]] = valid[k, y0 + hh - 1, cols[-1]] = True
    return valid


@pytest.mark.parametrize("seed", range(6))
def test_windows_hold_every_valid_pixel_on_the_stride_grid(seed):
    gen = torch.Generator().manual_seed(seed)
    h, w = 96, 192
    valid = _footprints(gen, 7, h, w)
    win = FootprintCrop.around(valid)
    hc, wc = win.rows.shape[1], win.cols.shape[1]
    assert hc % STRIDE == 0 and wc % STRIDE == 0 and hc <= h and wc <= w
    assert (win.rows[:, 0] % STRIDE == 0).all() and (win.cols[:, 0] % STRIDE == 0).all()
    assert ((win.rows[:, 1:] - win.rows[:, :-1]) == 1).all()
    assert (((win.cols[:, 1:] - win.cols[:, :-1]) % w) == 1).all()
    inside = torch.zeros_like(valid)
    for k in range(valid.shape[0]):
        inside[k, win.rows[k][:, None], win.cols[k][None, :]] = True
    assert not (valid & ~inside).any(), "a valid pixel outside its window"
    # no taller than the tallest footprint needs once its start moves back onto the stride grid
    spans = [
        int(r[-1] - r[0] + 1) for r in (torch.nonzero(valid[k].any(-1)).flatten() for k in range(len(valid))) if len(r)
    ]
    assert hc <= min(h, -(-(max(spans) + STRIDE - 1) // STRIDE) * STRIDE)


def test_take_and_place_are_inverse_and_place_fills_the_rest():
    gen = torch.Generator().manual_seed(3)
    valid = _footprints(gen, 5, 64, 128)
    win = FootprintCrop.around(valid)
    x = torch.randn(5, 3, 64, 128, generator=gen)
    part = win.take(x)
    assert part.shape == (5, 3, win.rows.shape[1], win.cols.shape[1]) and part.is_contiguous()
    back = win.place(part, float("nan"))
    kept = ~back.isnan()
    assert torch.equal(back[kept], x[kept])
    assert torch.equal(win.take(back), part)
    # every frame keeps exactly its window's pixels
    assert int(kept[:, 0].flatten(1).sum(1).unique()) == win.rows.shape[1] * win.cols.shape[1]
    coarse = win.scaled(4)
    assert torch.equal(coarse.take(x[..., ::4, ::4]), part[..., ::4, ::4])


def _model(refine: bool = True) -> torch.nn.Module:
    torch.manual_seed(0)
    cfg = ModelConfig(canonical="erp", height=64, width=128, num_hypotheses=8, d_min=0.25, d_max=20.0, refine=refine)
    return build_model(cfg)


def _inputs(valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(1)
    images = torch.rand(*valid.shape[:2], 3, *valid.shape[2:], generator=gen)
    pose = torch.eye(4).repeat(valid.shape[0], valid.shape[1], 1, 1)
    pose[:, 1:, 0, 3] = 0.3
    return images, pose


def test_a_crop_of_whole_frames_is_the_uncropped_model_to_the_bit():
    model = _model()
    valid = torch.ones(2, 2, 64, 128, dtype=torch.bool)
    images, pose = _inputs(valid)
    torch.manual_seed(5)
    plain = model(images, valid, pose)
    torch.manual_seed(5)
    cropped = model(images, valid, pose, crop=True)
    assert torch.equal(plain["coarse"], cropped["coarse"]) and torch.equal(plain["refined"], cropped["refined"])


def test_cropped_outputs_cover_the_reference_footprint_and_train():
    model = _model()
    valid = torch.zeros(2, 2, 64, 128, dtype=torch.bool)
    valid[0, 0, 8:40, 112:] = valid[0, 0, 8:40, :10] = True  # across the seam
    valid[0, 1, 20:50, 100:128] = True
    valid[1, :, 40:64, 30:90] = True  # touching the south pole
    images, pose = _inputs(valid)
    out = model(images, valid, pose, crop=True)
    coarse, refined = out["coarse"], out["refined"]
    assert coarse.shape == (2, 1, 16, 32) and refined.shape == (2, 1, 64, 128)
    assert torch.isfinite(refined[:, 0][valid[:, 0]]).all()
    assert refined.isnan().any() and coarse.isnan().any()  # outside the reference windows
    win = FootprintCrop.around(valid[:, 0])
    assert torch.isfinite(win.take(refined)).all()
    from fova_warp.losses import distance_loss

    gt = torch.where(valid[:, :1], 2.0, float("nan"))
    loss, _ = distance_loss(out, gt)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    assert model.features.backbone.conv1.weight.grad.abs().sum() > 0


def test_crop_is_refused_where_it_does_not_apply():
    cube = build_model(ModelConfig(canonical="cube", height=32, width=32, num_hypotheses=8))
    images = torch.rand(1, 2, 6, 3, 32, 32)
    valid = torch.ones(1, 2, 6, 32, 32, dtype=torch.bool)
    with pytest.raises(ValueError, match="crop: the footprint crop is for ERP models"):
        cube(images, valid, torch.eye(4).repeat(1, 2, 1, 1), crop=True)


def test_a_one_pixel_footprint_gets_a_window_two_strides_wide():
    # one stride would leave the regulariser's coarsest level one value per channel, on which
    # batch norm cannot train at one sample a process
    valid = torch.zeros(1, 4 * STRIDE, 8 * STRIDE, dtype=torch.bool)
    valid[0, STRIDE + 3, 5 * STRIDE + 1] = True
    win = FootprintCrop.around(valid)
    assert (win.rows.shape[1], win.cols.shape[1]) == (STRIDE, 2 * STRIDE)
    assert bool(valid[0][win.rows[0][:, None], win.cols[0][None, :]].any())
