"""The sphere-sweep cost volume as a torch op over kernels/sweep, and its distance hypotheses.

`api` holds the public call and its checks, `generic` the CPU's custom ops (generic and pixel
kernels), `cuda` the cooperative CUDA ones, `tuning` their frozen options, `schedule` the texel
forward's block schedule, `eager` the plain autograd path, `hypotheses` the distance hypotheses.
"""

from .api import build_cost_volume, sweep_with
from .hypotheses import inverse_distances, normalise_baseline, reciprocal_tangent_distances
from .schedule import texel_schedule, texel_small_blocks
from .tuning import SweepTuning, default_tuning

__all__ = [
    "build_cost_volume",
    "sweep_with",
    "reciprocal_tangent_distances",
    "inverse_distances",
    "normalise_baseline",
    "texel_schedule",
    "texel_small_blocks",
    "SweepTuning",
    "default_tuning",
]
