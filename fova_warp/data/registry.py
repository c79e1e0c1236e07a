"""Dataset specs of the run config (`kind:where`) -> datasets of `fova_warp.data.Sample`.

`synthetic:PRESET` builds the embedded synthetic preset into `data.cache` once (rank 0, the
other ranks wait) and reads it back in the folder format; `folder:PATH` is a user's folder;
`scannet:ROOT`, `ddad:ROOT`, `matterport360:ROOT` and `kitti360:ROOT` read the real datasets.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING

import torch

from fova_warp.schema import ConfigError

if TYPE_CHECKING:
    from fova_warp.run_config import DataConfig

# kind -> (module, class); each class takes (root, split=..., views=...)
_LOADERS = {
    "scannet": ("fova_warp.data.scannet", "ScanNetDataset"),
    "ddad": ("fova_warp.data.ddad", "DDADDataset"),
    "matterport360": ("fova_warp.data.matterport360", "Matterport360Dataset"),
    "kitti360": ("fova_warp.data.kitti360", "Kitti360Dataset"),
}
KINDS = ("synthetic", "folder", *_LOADERS)


def open_dataset(spec: str, cfg: DataConfig, *, split: str, rank: int = 0, world: int = 1) -> torch.utils.data.Dataset:
    """The dataset named by `spec` (see the module docstring), with `cfg.num_views` views per sample."""
    kind, sep, where = spec.partition(":")
    if not sep or not where:
        raise ConfigError(f"dataset {spec!r} must look like kind:where with kind one of {list(KINDS)}")
    if kind == "synthetic":
        from fova_warp.data.folder import FolderDataset
        from fova_warp.data.prerender import build_preset

        size = cfg.train_size if split == "train" else cfg.test_size
        out = Path(cfg.cache) / (where if size is None else f"{where}-n{size}")
        if rank == 0:
            build_preset(where, out, num=size)
        if world > 1:
            torch.distributed.barrier()
        return FolderDataset(out, views=cfg.num_views)
    if kind == "folder":
        from fova_warp.data.folder import FolderDataset

        if not Path(where).is_dir():
            raise FileNotFoundError(f"dataset {spec!r}: folder {where} does not exist")
        return FolderDataset(where, views=cfg.num_views)
    if kind not in _LOADERS:
        raise ConfigError(f"dataset {spec!r}: unknown kind {kind!r}; kinds: {list(KINDS)}")
    module, name = _LOADERS[kind]
    cls = getattr(importlib.import_module(module), name)
    return cls(where, split=split, views=cfg.num_views)
