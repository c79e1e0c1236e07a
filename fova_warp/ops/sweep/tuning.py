"""How the CUDA sweep builds and schedules its kernels: one frozen `SweepTuning` per device, dtype
and layout, handed to the CUDA path (`cuda.py`) and part of every kernel's and launch record's
identity, so a changed option always reaches the compiled kernel.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import torch

__all__ = ["SweepTuning", "default_tuning"]


@dataclass(frozen=True)
class SweepTuning:
    """The cooperative and texel kernels' build and launch options (kernels.sweep.coop_kernels,
    kernels.sweep.texel_forward); the figures that chose the defaults are in bench/RESULTS.md."""

    quad: bool = True
    """The `quad` forward where it applies (C=128 in groups of 16, the model's features), else the
    shuffle forward: the quad one walks four hypotheses a warp step."""
    texel: bool = True
    """The texel-correlation forward for gwc with G = 8 (the backward stays the cooperative one)."""
    texel_min_blocks: int = 0
    """The texel forward's register cap in blocks per multiprocessor (0: none)."""
    texel_batch: int = 4
    """Distinct texels the texel forward loads per step (4 or 8)."""
    texel_loads_first: bool = False
    """The texel forward issues a step's loads before its first correlations."""
    texel_fast_math: bool = True
    """The texel forward built with the GPU's approximate float32 division and transcendentals;
    its projection is float64 (kernels.sweep.geometry), which they leave alone."""
    texel_balance: bool = True
    """The blocks of the texel forward's last wave sweep fewer pixels (`schedule.texel_schedule`),
    so the last wave ends sooner; the volume is the same bit for bit."""
    texel_tail_quads: int = 2
    """The last wave's blocks' size in quads of 4 pixels (1 to 3)."""

    def __post_init__(self) -> None:
        if self.texel_batch not in (4, 8):
            raise ValueError(f"SweepTuning: texel_batch must be 4 or 8, got {self.texel_batch!r}")
        if self.texel_tail_quads not in (1, 2, 3):
            raise ValueError(f"SweepTuning: texel_tail_quads must be 1, 2 or 3, got {self.texel_tail_quads!r}")
        if isinstance(self.texel_min_blocks, bool) or not isinstance(self.texel_min_blocks, int):
            raise ValueError(f"SweepTuning: texel_min_blocks must be an integer >= 0, got {self.texel_min_blocks!r}")
        if self.texel_min_blocks < 0:
            raise ValueError(f"SweepTuning: texel_min_blocks must be an integer >= 0, got {self.texel_min_blocks!r}")

    def replace(self, **changes) -> SweepTuning:
        """A copy with `changes` (SweepTuning is frozen)."""
        return dataclasses.replace(self, **changes)

    def as_ints(self) -> list[int]:
        """The fields in order as ints: how the tuning crosses a custom op's schema."""
        return list(_as_ints(self))

    @classmethod
    def from_ints(cls, values: list[int]) -> SweepTuning:
        """The inverse of `as_ints`."""
        return _from_ints(tuple(values))


# Both conversions run on every CUDA sweep call: cached, so the host path stays as short as it was.
@functools.lru_cache(maxsize=64)
def _as_ints(tuning: SweepTuning) -> tuple[int, ...]:
    return tuple(int(getattr(tuning, f.name)) for f in dataclasses.fields(tuning))


@functools.lru_cache(maxsize=64)
def _from_ints(values: tuple[int, ...]) -> SweepTuning:
    fields = dataclasses.fields(SweepTuning)
    if len(values) != len(fields):
        raise ValueError(f"SweepTuning.from_ints: expected {len(fields)} values, got {len(values)}")
    kinds = {f.name: f.type in ("bool", bool) for f in fields}
    return SweepTuning(**{f.name: (bool(x) if kinds[f.name] else int(x)) for f, x in zip(fields, values, strict=True)})


# The texel forward's (min_blocks, batch, loads_first) by (dtype, cube): the ERP's were timed in
# both dtypes, the cube's in one setting only (bench/RESULTS.md).
_TEXEL_DEFAULTS: dict[tuple[torch.dtype, bool], tuple[int, int, bool]] = {
    (torch.float32, False): (5, 8, True),
    (torch.float16, False): (0, 8, False),
    (torch.float32, True): (0, 4, False),
    (torch.float16, True): (0, 4, False),
}


@functools.lru_cache(maxsize=64)
def default_tuning(dtype: torch.dtype, cube: bool, device: torch.device | None = None) -> SweepTuning:
    """The tuning the op uses for features of `dtype` in the ERP (cube=False) or cube layout on
    `device`; every CUDA device takes the same today. float64 and bfloat16 never reach the CUDA
    kernels (the cooperative ones load float16/32), so they get float32's."""
    del device  # one table for every CUDA device so far
    key = (dtype if dtype in (torch.float16, torch.float32) else torch.float32, bool(cube))
    min_blocks, batch, loads_first = _TEXEL_DEFAULTS[key]
    return SweepTuning(texel_min_blocks=min_blocks, texel_batch=batch, texel_loads_first=loads_first)
