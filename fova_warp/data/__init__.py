"""Data: the `Sample`/`Batch` structure, the folder format, synthetic worlds and real datasets.

- `sample`: `Sample`, `Batch`, `collate_samples`, `depth_to_distance`.
- `folder`: the generic on-disk format (`FolderDataset`, `write_folder_dataset`).
- `scenes` (what a world is, `SceneBuilder`), `rooms` and `street` (the indoor and outdoor
  worlds), `textures`, `render`: procedural worlds and the Warp ray caster's torch side.
- `presets`: the synthetic datasets' recipes (`PRESETS`); `synthetic`: `SyntheticDataset`, which
  renders a preset on demand; `prerender`: `build_preset`, which writes one to the folder
  format; `synth`: its command line, `python -m fova_warp.data.synth`.
- `scannet`, `ddad`, `matterport360`, `kitti360`: loaders for the real datasets, sharing
  `loading`; `pairs`: view selection.
"""

from __future__ import annotations

from typing import Any

from fova_warp.data.sample import Batch, Sample, collate_samples, depth_to_distance

__all__ = [
    "Batch",
    "FolderDataset",
    "PRESETS",
    "Sample",
    "SyntheticDataset",
    "build_preset",
    "collate_samples",
    "depth_to_distance",
    "write_folder_dataset",
]

_LAZY = {
    "FolderDataset": "fova_warp.data.folder",
    "write_folder_dataset": "fova_warp.data.folder",
    "PRESETS": "fova_warp.data.presets",
    "SyntheticDataset": "fova_warp.data.synthetic",
    "build_preset": "fova_warp.data.prerender",
}


def __getattr__(name: str) -> Any:
    # Lazy: importing the Sample type must not compile the renderer's kernels.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'fova_warp.data' has no attribute {name!r}")
