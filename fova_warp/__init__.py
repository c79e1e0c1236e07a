"""fova_warp: field-of-view-agnostic multi-view distance estimation (FoVA-Depth) on Warp kernels."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fova_warp import _warp  # noqa: F401  (initialises Warp once)

__all__ = ["build_cost_volume", "FovaDepth", "load_model"]
__version__ = "0.1.0"

if TYPE_CHECKING:
    from fova_warp.models import FovaDepth, load_model
    from fova_warp.ops.sweep import build_cost_volume


def __getattr__(name: str) -> Any:
    # Lazy so that `import fova_warp.cameras` does not build the networks.
    if name == "build_cost_volume":
        from fova_warp.ops.sweep import build_cost_volume

        return build_cost_volume
    if name in ("FovaDepth", "load_model"):
        from fova_warp import models

        return getattr(models, name)
    raise AttributeError(f"module 'fova_warp' has no attribute {name!r}")
