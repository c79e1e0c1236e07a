"""Checkpoint files: written atomically, read with `torch.load(weights_only=True)`.

A checkpoint is a dict with `format`, `run_config` (plain mapping), `model_config`, `model`
(state dict), and for training `optimizer`, `scheduler`, `scaler`, `rng` and `step`.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

FORMAT = "fova_warp/1"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read or does not fit its model; the message names the file."""


def save_checkpoint(state: dict[str, Any], path: str | Path) -> Path:
    """Write `state` to `path` through a temporary file and a rename, so a crash never leaves half a
    file at `path`. A process killed mid-write (SIGKILL) cannot remove its temporary file; the next
    save to the same path removes such leftovers."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save({"format": FORMAT, **state}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    for stale in path.parent.glob(f"{path.name}.*.tmp"):  # partial writes of killed processes
        stale.unlink(missing_ok=True)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by `save_checkpoint`; errors name the file and what is wrong."""
    path = Path(path)
    if path.is_dir():
        candidate = path / "checkpoints" / "last.pt"
        if not candidate.is_file():
            raise FileNotFoundError(f"{path} is a folder without checkpoints/last.pt")
        path = candidate
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"checkpoint {path} could not be read ({type(exc).__name__}: {exc})") from exc
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a fova_warp checkpoint (expected format {FORMAT!r})")
    return state
