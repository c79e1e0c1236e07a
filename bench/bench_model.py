"""CPU benchmarks of FovaDepth at the `small` presets: one training step (forward, loss, backward,
AdamW) and one inference forward, two views. `pytest bench/ --benchmark-only -k model`
(bench/conftest.py collects bench_*.py and fixes torch's thread count, BENCH_THREADS).

The scene is the tests' analytic box room (tests/test_model.py), so the numbers come from real
geometry rather than noise. GPU timings at the paper's sizes: bench/gpu_model.py.
"""

from __future__ import annotations

import math
import os
import sys

import pytest
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))

from test_model import all_valid, box_room  # noqa: E402

from fova_warp.losses import distance_loss  # noqa: E402
from fova_warp.models import FovaDepth, model_preset  # noqa: E402

PRESETS = ("small", "small-cube")


def setup(preset: str, views: int = 2):
    torch.manual_seed(0)
    cfg = model_preset(preset)
    images, poses, gt = box_room(cfg.canonical, cfg.width, views=views)
    return FovaDepth(cfg), images, all_valid(images), poses, gt


@pytest.mark.parametrize("preset", PRESETS)
def test_train_step(benchmark, threads, preset):
    model, images, valid, poses, gt = setup(preset)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=1e-4)

    def step() -> float:
        loss, _ = distance_loss(model(images, valid, poses), gt)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return loss.item()

    step()  # warm-up: Warp kernels load, cube pad maps build
    loss = benchmark.pedantic(step, rounds=5, iterations=1)
    assert math.isfinite(loss)


@pytest.mark.parametrize("preset", PRESETS)
def test_inference(benchmark, threads, preset):
    model, images, valid, poses, _ = setup(preset)
    model.eval()

    def infer() -> torch.Tensor:
        with torch.inference_mode():
            return model(images, valid, poses)["refined"]

    infer()
    out = benchmark.pedantic(infer, rounds=5, iterations=1)
    assert torch.isfinite(out).all()
