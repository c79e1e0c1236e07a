"""The input checks of the library's public boundaries, in one place.

Each raises TypeError (wrong type or dtype) or ValueError (wrong shape, device or value) naming the
argument and what was expected; the ops, the cameras and the sweep share them so that their
messages agree.
"""

from __future__ import annotations

from typing import Any

import torch

FLOATS = (torch.float16, torch.float32, torch.float64)
GEOMETRY_FLOATS = (torch.float32, torch.float64)
# Where the Warp kernels run: a tensor elsewhere (meta, mps, ...) has no memory they can read.
KERNEL_DEVICES = ("cpu", "cuda")


def check_device(name: str, t: torch.Tensor) -> torch.Tensor:
    """Check `t` lives on a device the kernels run on (`KERNEL_DEVICES`)."""
    if t.device.type not in KERNEL_DEVICES:
        raise ValueError(
            f"{name} must be on a {' or '.join(KERNEL_DEVICES)} device (the kernels run there), got {t.device}"
        )
    return t


def check_tensor(
    name: str, t: object, shape: tuple, dtypes: tuple = FLOATS, device: torch.device | None = None
) -> torch.Tensor:
    """Check `t` is a tensor of rank len(shape) with the given sizes (None = any), dtype, device."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
    if t.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, t.shape, strict=True)):
        raise ValueError(f"{name} must have shape {want}, got {tuple(t.shape)}")
    if t.dtype not in dtypes:
        raise TypeError(f"{name} must have dtype in {[str(d) for d in dtypes]}, got {t.dtype}")
    check_device(name, t)
    if device is not None and t.device != device:
        raise ValueError(f"{name} must be on {device} like the other inputs, got {t.device}")
    return t


def check_last_axis(name: str, t: Any, last: int) -> None:
    """Check `t` is a float32/float64 tensor of shape (..., last): points (3) or pixels (2)."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.dtype not in GEOMETRY_FLOATS:
        raise TypeError(f"{name} must be float32 or float64, got {t.dtype}")
    if t.ndim == 0 or t.shape[-1] != last:
        raise ValueError(f"{name} must have shape (..., {last}), got {tuple(t.shape)}")


def check_floating(name: str, t: object, device: torch.device, device_of: str = "ref_feat") -> torch.Tensor:
    """Check `t` is a floating tensor on `device`, the device of the argument `device_of`."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if not t.is_floating_point():
        raise TypeError(f"{name} must be floating point, got {t.dtype}")
    if t.device != device:
        raise ValueError(f"{name} must be on {device_of}'s device {device}, got {t.device}")
    return t


def check_mask(name: str, t: object, shape: tuple, device: torch.device, device_of: str = "ref_feat") -> torch.Tensor:
    """Check `t` is a bool tensor of exactly `shape` on `device`, the device of `device_of`."""
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor or None, got {type(t).__name__}")
    if t.dtype != torch.bool:
        raise TypeError(f"{name} must be bool, got {t.dtype}")
    if tuple(t.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(t.shape)}")
    if t.device != device:
        raise ValueError(f"{name} must be on {device_of}'s device {device}, got {t.device}")
    return t


def check_counts(fn: str, **counts: int) -> None:
    """Check each of `counts` is a positive int (not a bool): `fn: name must be a positive integer`."""
    for name, n in counts.items():
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"{fn}: {name} must be a positive integer, got {n!r}")
