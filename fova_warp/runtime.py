"""Where a run executes: the device it picks, its autocast dtype (and the CPU's native bfloat16
detection behind it), and the torch.distributed process group (init under torchrun, barrier).

Training, evaluation and the command lines share these; nothing here knows about models or data.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import torch
import torch.distributed as dist

from fova_warp.schema import ConfigError


def init_distributed() -> tuple[int, int, int]:
    """(rank, world size, local rank); initialises the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, 0
    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    if backend == "nccl":
        torch.cuda.set_device(local_rank)
    dist.init_process_group(backend=backend)
    return rank, world, local_rank


def barrier(world: int) -> None:
    """Wait for every process of a `world`-process run (nothing to wait for with one)."""
    if world > 1:
        dist.barrier()


def process_rank() -> int:
    """This process's rank under torchrun (0 without it)."""
    return int(os.environ.get("RANK", "0"))


def shutdown_distributed() -> None:
    """Destroy the process group if one was initialised."""
    if dist.is_initialized():
        dist.destroy_process_group()


def pick_device(choice: str, local_rank: int = 0) -> torch.device:
    """'auto' -> CUDA when present; 'cuda' without a GPU is an error naming the option."""
    if choice == "cpu":
        return torch.device("cpu")
    if choice == "cuda" or (choice == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise ConfigError(
                "train.device is 'cuda' but torch sees no CUDA device here; use --set train.device=cpu "
                "(or auto), or --device cpu where a command has that option"
            )
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


@functools.cache
def cpu_has_native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 natively (AMX or AVX512-BF16, from /proc/cpuinfo).

    Elsewhere oneDNN emulates bfloat16 and autocast would be slower than float32.
    """
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    flags = next((line.split(":", 1)[1].split() for line in text.splitlines() if line.startswith("flags")), [])
    return "amx_bf16" in flags or "avx512_bf16" in flags


def autocast_dtype(amp: bool, device: torch.device) -> torch.dtype | None:
    """The training step's autocast dtype for `train.amp`: float16 on CUDA, bfloat16 on a CPU
    with native bfloat16 (where it beats float32, see bench/RESULTS.md), else None."""
    if not amp:
        return None
    if device.type == "cuda":
        return torch.float16
    return torch.bfloat16 if cpu_has_native_bfloat16() else None
