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

    `average` is a copy of `model` in eval mode that holds the average; `update` takes a model of
    the same structure (the one it was built from); `state_dict()` / `load_state_dict()` save and
    restore it with the update count.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"decay must lie in (0, 1), got {decay!r}")
        self.decay = float(decay)
        self.updates = 0
        self.average = copy.deepcopy(model).eval().requires_grad_(False)
        # the average's tensors, fixed once: load_state_dict copies into them in place
        entries = list(self.average.state_dict().values())
        self._floating = [t.is_floating_point() for t in entries]
        self._targets, self._copied = self._split(entries)

    def _split(self, tensors: list[torch.Tensor]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """`tensors` in state_dict order -> (the floating-point ones, the others)."""
        if len(tensors) != len(self._floating):
            raise ValueError(f"model has {len(tensors)} state entries, the average {len(self._floating)}")
        pairs = list(zip(tensors, self._floating, strict=True))
        return [t for t, f in pairs if f], [t for t, f in pairs if not f]

    def current_decay(self) -> float:
        return min(self.decay, (1.0 + self.updates) / (10.0 + self.updates))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        floating, copied = self._split(list(model.state_dict().values()))
        torch._foreach_lerp_(self._targets, floating, 1.0 - self.current_decay())
        for target, value in zip(self._copied, copied, strict=True):
            target.copy_(value)
        self.updates += 1

    def state_dict(self) -> dict:
        return {"weights": self.average.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        self.average.load_state_dict(state["weights"])
        self.updates = int(state["updates"])
