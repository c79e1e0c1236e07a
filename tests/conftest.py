"""Shared test set-up: CPU Warp, deterministic torch, small shapes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import fova_warp  # noqa: F401  (initialises Warp)

torch.set_num_threads(2)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(autouse=True)
def _seed_torch() -> None:
    torch.manual_seed(0)
