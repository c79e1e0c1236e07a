"""Fused sphere-sweep cost-volume kernels (paper Sec. 3.3-3.4): forward and hand-written backward.

A thread (or warp) lifts a reference pixel to each hypothesis, projects the point into every
source's canonical grid (ERP or cube map, the direction math of `spherical.py`), samples the
source features bilinearly and seamlessly, and fuses them with the reference feature in
registers. The warped (B, V, C, D, ...) volume never exists; the output is the only large write.

Layouts (the torch glue in fova_warp/ops/sweep/ flattens into these, F = 1 for ERP, 6 for cube,
Pf = pixels per face, row-major (y, x)):
  ref (B*F, C, Pf), src (B*V*F, C, Pf), src_valid (B*V*F, Pf) uint8, rot (B*V,) mat33,
  trans (B*V,) vec3, distances (B, F, D, Pf) (any strides), out (B*Vout*F, G, D, Pf),
  valid (B*Vout*F, D, Pf) uint8, with Vout = V when per_view else 1.
Features may be float16, float32 or float64; geometry and accumulation run in float32 (float64
for float64 features, so the tests can gradcheck the real kernels).

The modules: `geometry` (shared projection and tap funcs, the per-call geometry kernel),
`generic` (a thread per hypothesis and pixel, CPU and CUDA, any shape), `pixel` (gwc, a thread
per pixel; the CPU's choice), and for CUDA `native` (shuffles, shared memory and vector loads as
native snippets), `coop` (a warp per pixel, channels-last) and `texel` (the texel-correlation
forward, gwc with G = 8); fova_warp/ops/sweep/ picks among them.
"""

from .coop import coop_kernels
from .generic import sweep_gwc_bwd, sweep_gwc_fwd, sweep_variance_bwd, sweep_variance_fwd
from .geometry import MIN_SOURCE_RANGE, geometry_kernel, vec8i, view_taps
from .native import COOP_BLOCK, COOP_MAX_CHUNK, COOP_SMEM_COUNTS, COOP_SMEM_FLOATS, COOP_TILE, COOP_WARPS
from .pixel import PIX_MAX_GROUPS, PIX_SLOTS, PIX_WIDTHS, pixel_kernels, pixel_width
from .texel import (
    TEX_GROUPS,
    TEX_MAX_D,
    TEX_MAX_KEYS,
    TEX_ROUND,
    TEX_TILE,
    erp_view_taps_lean,
    texel_block,
    texel_forward,
    tile_pixels,
)

__all__ = [
    "COOP_BLOCK",
    "COOP_MAX_CHUNK",
    "COOP_SMEM_COUNTS",
    "COOP_SMEM_FLOATS",
    "COOP_TILE",
    "COOP_WARPS",
    "MIN_SOURCE_RANGE",
    "PIX_MAX_GROUPS",
    "PIX_SLOTS",
    "PIX_WIDTHS",
    "TEX_GROUPS",
    "TEX_MAX_D",
    "TEX_MAX_KEYS",
    "TEX_ROUND",
    "TEX_TILE",
    "coop_kernels",
    "erp_view_taps_lean",
    "geometry_kernel",
    "pixel_kernels",
    "pixel_width",
    "sweep_gwc_bwd",
    "sweep_gwc_fwd",
    "sweep_variance_bwd",
    "sweep_variance_fwd",
    "texel_block",
    "texel_forward",
    "tile_pixels",
    "vec8i",
    "view_taps",
]
