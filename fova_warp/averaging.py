"""An exponential moving average of a model's weights and batch-norm statistics (`train.ema`).

At a small budget the weights after the last step carry the noise of the last few batches (two
samples each on a CPU); their running average over the last few hundred steps is the better
model, and it costs one in-place lerp a tensor a step.
"""

from __future__ import annotations

import copy

import torch
from torch import nn


class WeightAverage:
    """`decay`-weighted average of `model`'s floating-point parameters and buffers (others, such
    as batch norm's step counters, are copied). The decay ramps up as (1 + n) / (10 + n) over the
    first updates, so the average is not held back by the initial weights of a short run.

    `average` is a copy of `model` in eval mode that holds the average; `state_dict()` /
    `load_state_dict()` save and restore it with the update count.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"decay must lie in (0, 1), got {decay!r}")
        self.decay = float(decay)
        self.updates = 0
        self.average = copy.deepcopy(model).eval().requires_grad_(False)

    def current_decay(self) -> float:
        return min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        d = self.current_decay()
        ours = self.average.state_dict()
        for name, value in model.state_dict().items():
            target = ours[name]
            if target.is_floating_point():
                target.lerp_(value.to(target.dtype), 1.0 - d)
            else:
                target.copy_(value)
        self.updates += 1

    def state_dict(self) -> dict:
        return {"weights": self.average.state_dict(), "updates": self.updates, "decay": self.decay}

    def load_state_dict(self, state: dict) -> None:
        self.average.load_state_dict(state["weights"])
        self.updates = int(state["updates"])
