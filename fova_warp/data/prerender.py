"""Render a synthetic preset once into the folder format (`build_preset`), with its contact sheet.

The command line over it is `python -m fova_warp.data.synth`. Resumable: a group whose files
are all there is not rendered again, so an interrupted build continues where it stopped.
`dataset.yaml` is written last; its presence (with matching settings) marks a complete
dataset, which `build_preset` then reuses as is. A contact sheet (`contact_sheet.png`:
reference, sources, colourised reference distance) is written per build.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import re
import shutil
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import yaml
from tqdm import tqdm

from fova_warp.cameras import save_camera
from fova_warp.data.folder import FolderDataset, format_pose, read_image, read_meta, write_image, write_meta
from fova_warp.data.presets import PRESETS
from fova_warp.data.synthetic import SyntheticDataset

PARTS = ".parts"  # per-group index fragments of an unfinished build
CONTACT_SHEET = "contact_sheet.png"
# every path (relative to the root, "/"-separated) a build writes; force=True deletes only these
_BUILD_DIRS = ("images", "distance", "cameras", PARTS)
_BUILD_FILE = re.compile(
    r"dataset\.yaml(\.tmp)?|frames\.txt|groups\.txt|" + re.escape(CONTACT_SHEET) + r"|images/g\d{5}_v\d+\.png"
    r"|distance/g\d{5}_v\d+(\.tmp)?\.npy|cameras/g\d{5}\.yaml|" + re.escape(PARTS) + r"/(g\d{5}\.(txt|tmp)|job\.yaml)"
)


@contextlib.contextmanager
def _single_threaded_torch() -> Iterator[None]:
    # Rendering launches serial Warp CPU kernels between small torch ops; torch's thread pool
    # only adds barrier waits there, which dominate on a machine with few, busy cores.
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _group_files(root: Path, index: int, views: int) -> list[Path]:
    frames = [f"g{index:05d}_v{k}" for k in range(views)]
    return (
        [root / PARTS / f"g{index:05d}.txt", root / "cameras" / f"g{index:05d}.yaml"]
        + [root / "images" / f"{f}.png" for f in frames]
        + [root / "distance" / f"{f}.npy" for f in frames]
    )


def _group_done(root: Path, index: int, views: int) -> bool:
    return all(p.is_file() for p in _group_files(root, index, views))


def _write_group(root: Path, ds: SyntheticDataset, index: int) -> None:
    s = ds[index]
    cam = f"g{index:05d}"
    frames = [f"{s.name}_v{k}" for k in range(s.num_views)]
    for k, f in enumerate(frames):
        write_image(root / "images" / f"{f}.png", s.images[k])
        tmp = root / "distance" / f"{f}.tmp.npy"
        np.save(tmp, s.distances[k, 0].numpy().astype(np.float32))
        tmp.replace(root / "distance" / f"{f}.npy")
    save_camera(s.cameras[0], root / "cameras" / f"{cam}.yaml")
    lines = [f"{f} {cam} {format_pose(s.cam_to_world[k])}" for k, f in enumerate(frames)]
    lines.append("group " + " ".join(frames))
    tmp = root / PARTS / f"{cam}.tmp"
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(root / PARTS / f"{cam}.txt")  # the fragment last: it marks the group finished


def _worker(args: tuple[dict[str, Any], str, list[int]]) -> int:
    kw, root, indices = args
    ds = SyntheticDataset(**kw)
    with _single_threaded_torch():
        for i in indices:
            _write_group(Path(root), ds, i)
    return len(indices)


def build_preset(
    name: str,
    out_dir: str | Path,
    num: int | None = None,
    seed: int = 0,
    views: int | None = None,
    width: int | None = None,
    height: int | None = None,
    workers: int = 1,
    progress: bool = True,
    force: bool = False,
    device: str = "cpu",
    say: Callable[[str], None] = print,
) -> Path:
    """Render preset `name` into `out_dir` (the folder format) and return `out_dir`.

    num, views, width, height override the preset's group count, views per group and image
    size. A complete build with the same settings is reused without rendering; an incomplete
    one is resumed; a complete one with other settings raises unless force=True, which first
    deletes the files an earlier build wrote (see `build_files`) and nothing else: a folder
    this tool did not build, or one holding other files, is refused (FileExistsError naming
    them). `say` reports what force=True removes. workers > 1 renders scenes in that many
    processes; device is the Warp device that renders ("cuda:0" for large presets; the files
    are the same up to float rounding).
    """
    if name not in PRESETS:
        raise ValueError(f"name: unknown preset {name!r}; valid presets: {sorted(PRESETS)}")
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected a positive int, got {workers!r}")
    root = Path(out_dir)
    kw = {"preset": name, "num": num, "seed": seed, "views": views, "width": width, "height": height, "device": device}
    ds = SyntheticDataset(**kw)
    wanted = ds.describe()
    if (root / "dataset.yaml").is_file():
        meta = read_meta(root)
        if meta.synth == wanted and _complete(root, len(ds), ds.config.num_views):
            return root
        if not force:
            raise FileExistsError(
                f"{root} holds a different dataset ({meta.synth}); pass force=True (--force) to replace it"
            )
    if force and root.exists():
        _remove_build(root, build_files(root), say)
    for sub in ("images", "distance", "cameras", PARTS):
        (root / sub).mkdir(parents=True, exist_ok=True)
    (root / "dataset.yaml").unlink(missing_ok=True)
    # remember what this folder is being built as, so a resume with other settings is refused
    job = root / PARTS / "job.yaml"
    if job.is_file() and yaml.safe_load(job.read_text()) != wanted and not force:
        raise FileExistsError(f"{root} holds an unfinished build with other settings; pass force=True to replace it")
    job.write_text(yaml.safe_dump(wanted))

    n, v = len(ds), ds.config.num_views
    todo = [i for i in range(n) if not _group_done(root, i, v)]
    bar = tqdm(total=n, initial=n - len(todo), desc=name, unit="group", disable=not progress, file=sys.stderr)
    if workers == 1 or len(todo) < 2:
        with _single_threaded_torch():
            for i in todo:
                _write_group(root, ds, i)
                bar.update(1)
    else:
        # whole scenes per task, so each world is built once
        by_scene: dict[int, list[int]] = {}
        for i in todo:
            by_scene.setdefault(ds.scene_index(i), []).append(i)
        tasks = [(kw, str(root), idx) for idx in by_scene.values()]
        with mp.get_context("spawn").Pool(workers) as pool:
            for done in pool.imap_unordered(_worker, tasks):
                bar.update(done)
    bar.close()
    _write_index(root, n)
    write_contact_sheet(root, root / CONTACT_SHEET)
    write_meta(root, depth="distance", name=name, synth=wanted)
    shutil.rmtree(root / PARTS)
    return root


def build_files(root: Path) -> list[Path]:
    """The files an earlier `build_preset` wrote in `root` (sorted), which force=True may delete.

    FileExistsError naming the folder unless `root` is empty or was built by this tool (its
    dataset.yaml has a synth record, or an unfinished build's job file is there) and holds
    nothing but the build's own layout; the message lists the files that are not the tool's.
    """
    if not root.is_dir():
        raise FileExistsError(f"{root} is not a folder; force=True (--force) deletes only a dataset this tool built")
    files, foreign = [], []
    for folder, dirs, names in os.walk(root):  # symlinked folders are listed, never entered
        here = Path(folder)
        for name in names:
            p = here / name
            mine = _BUILD_FILE.fullmatch(p.relative_to(root).as_posix()) and not p.is_symlink()
            (files if mine else foreign).append(p)
        keep = [d for d in dirs if here == root and d in _BUILD_DIRS and not (here / d).is_symlink()]
        foreign.extend(here / d for d in dirs if d not in keep)  # a build writes no other folders
        dirs[:] = keep
    if foreign:
        listed = ", ".join(p.relative_to(root).as_posix() for p in sorted(foreign)[:10])
        more = f" and {len(foreign) - 10} more" if len(foreign) > 10 else ""
        raise FileExistsError(
            f"{root} holds files this tool did not write ({listed}{more}); force=True (--force) deletes only "
            "a dataset it built, so nothing was removed: move those files or pick another output folder"
        )
    if files and not _built_here(root):
        raise FileExistsError(
            f"{root} is not built by fova_warp.data.synth (its dataset.yaml has no synth record and no unfinished "
            "build is there); force=True (--force) deletes only a dataset it built, so nothing was removed"
        )
    return sorted(files)


def _built_here(root: Path) -> bool:
    if (root / PARTS / "job.yaml").is_file():
        return True
    try:
        return read_meta(root).synth is not None
    except (OSError, ValueError):
        return False


def _remove_build(root: Path, files: list[Path], say: Callable[[str], None]) -> None:
    if not files:
        return
    counts: dict[str, int] = {}
    for p in files:
        top = p.relative_to(root).parts[0]
        counts[top] = counts.get(top, 0) + 1
    parts = [f"{top}/ ({n} files)" if (root / top).is_dir() else top for top, n in sorted(counts.items())]
    say(f"--force: removing the earlier build in {root}: {', '.join(parts)}")
    for p in files:
        p.unlink()
    for d in _BUILD_DIRS:
        with contextlib.suppress(FileNotFoundError):
            (root / d).rmdir()


def _complete(root: Path, n: int, views: int) -> bool:
    try:
        ds = FolderDataset(root)
    except (OSError, ValueError):
        return False
    if len(ds) != n:
        return False
    return all(all((root / p).exists() for p in (f"images/{f}.png" for f in g)) for g in ds.groups)


def _write_index(root: Path, n: int) -> None:
    frames, groups = [], []
    for i in range(n):
        for line in (root / PARTS / f"g{i:05d}.txt").read_text().splitlines():
            if line.startswith("group "):
                groups.append(line[len("group ") :])
            elif line.strip():
                frames.append(line)
    (root / "frames.txt").write_text("\n".join(frames) + "\n")
    (root / "groups.txt").write_text("\n".join(groups) + "\n")


def colourise_distance(distance: np.ndarray, d_min: float | None = None, d_max: float | None = None) -> np.ndarray:
    """(H, W) metres (NaN unknown) -> (H, W, 3) uint8 RGB, turbo colour map on log distance; unknown black."""
    finite = np.isfinite(distance) & (distance > 0)
    if not finite.any():
        return np.zeros((*distance.shape, 3), np.uint8)
    lo = float(np.percentile(distance[finite], 1)) if d_min is None else d_min
    hi = float(np.percentile(distance[finite], 99)) if d_max is None else d_max
    lo, hi = max(lo, 1e-3), max(hi, lo * 1.01)
    x = (np.log(np.where(finite, distance, lo)) - np.log(lo)) / (np.log(hi) - np.log(lo))
    bgr = cv2.applyColorMap((np.clip(x, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    bgr[~finite] = 0
    return bgr[..., ::-1].copy()


def write_contact_sheet(root: str | Path, path: str | Path, rows: int = 6) -> Path:
    """PNG grid of `rows` groups spread over a folder dataset: its views, then the reference distance.

    Reads groups.txt, images/ and distance/ only, so it works before dataset.yaml exists.
    """
    root = Path(root)
    groups = [line.split() for line in (root / "groups.txt").read_text().splitlines() if line.strip()]
    # spread over the dataset, so the rows show different worlds
    picks = sorted({round(i * (len(groups) - 1) / max(rows - 1, 1)) for i in range(rows)}) if groups else []
    tiles = []
    for group in (groups[i] for i in picks):
        row = [
            np.ascontiguousarray(
                (read_image(root / "images" / f"{f}.png").permute(1, 2, 0).numpy() * 255).round()
            ).astype(np.uint8)
            for f in group
        ]
        labels = ["reference"] + [f"source {k}" for k in range(1, len(group))]
        dpath = root / "distance" / f"{group[0]}.npy"
        if dpath.is_file():
            row.append(colourise_distance(np.load(dpath)))
            labels.append("distance (ref)")
        for img, text in zip(row, labels, strict=True):
            cv2.putText(img, text, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(np.concatenate(row, 1))
    if not tiles:
        raise ValueError(f"root: {root / 'groups.txt'} lists no groups")
    width = max(t.shape[1] for t in tiles)
    sheet = np.concatenate([np.pad(t, ((0, 2), (0, width - t.shape[1]), (0, 0))) for t in tiles], 0)
    path = Path(path)
    write_image(path, torch.from_numpy(sheet).permute(2, 0, 1).float() / 255.0)
    return path
