"""Bad inputs as a careful user would try them (issue #32): one table row per probe.

Each row builds its inputs under a fresh folder (`setup`), runs the probe (`call`) and expects
one error type whose message names what is wrong (`names`: the file, argument, key or line).
Every row also checks that nothing on disk was lost: each file that existed before the probe
still exists with the same bytes afterwards. To add a probe, append a `Case` (`cli_case` and
`calibration_case` fill in the call and the error of those two families); a command line is
probed through `run_cli`, which turns a non-zero exit code into `CliFailed` (its message holds
the exit code and stderr).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shlex
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import torch

from fova_warp import build_cost_volume, load_model
from fova_warp.cameras import CalibrationError, load_camera, read_colmap_cameras
from fova_warp.canonical_views import load_input
from fova_warp.checkpoint import CheckpointError, save_checkpoint
from fova_warp.data.ddad import DDADDataset
from fova_warp.data.folder import DatasetFileError, FolderDataset, read_image
from fova_warp.data.synth import main as synth_main
from fova_warp.evaluate import main as evaluate_main
from fova_warp.models import build_model
from fova_warp.ops.sampling import sample_cube, sample_erp
from fova_warp.predict import main as predict_main
from fova_warp.run_config import compose, to_dict
from fova_warp.schema import ConfigError
from fova_warp.train import main as train_main
from fova_warp.viz import main as viz_main


@dataclass(frozen=True)
class Case:
    """One probe: `call(setup(folder))` must raise `error` whose message contains each of `names`."""

    name: str
    setup: Callable[[Path], Any]
    """Writes the inputs under the (empty) folder; returns what `call` takes."""
    call: Callable[[Any], Any]
    error: type[BaseException]
    names: tuple[str, ...]
    """Texts the message must contain (file names, keys, line numbers); all, in any order."""
    never_written: tuple[str, ...] = ()
    """Glob patterns (relative to the folder) that must match nothing afterwards (e.g. an exploit's marker)."""


class CliFailed(Exception):
    """A command line that exited non-zero; str() is "rc <code>: <stderr>"."""


def run_cli(main: Callable[[Sequence[str]], int], argv: Sequence[str]) -> int:
    """Run `main(argv)` in-process; CliFailed on a non-zero exit code (argparse's included)."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            rc = main([str(a) for a in argv])
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 1
    if rc:
        raise CliFailed(f"rc {rc}: {err.getvalue()}")
    return rc


def cli_case(
    name: str,
    main: Callable[[Sequence[str]], int],
    setup: Callable[[Path], Sequence[Any]],
    names: tuple[str, ...],
    never_written: tuple[str, ...] = (),
) -> Case:
    """A command line's probe: `setup` gives its arguments; `main` must exit non-zero (CliFailed)."""
    return Case(name, setup, lambda argv: run_cli(main, argv), CliFailed, names, never_written)


def calibration_case(name: str, setup: Callable[[Path], Path], names: tuple[str, ...]) -> Case:
    """A calibration file's probe: `setup` writes the file; load_camera must refuse it (CalibrationError)."""
    return Case(name, setup, load_camera, CalibrationError, names)


# --------------------------------------------------------------------------- fixtures


def write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def write_image_file(path: Path, h: int = 48, w: int = 64) -> Path:
    rng = np.random.default_rng(7)
    img = cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (5, 5), 2)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img)
    return path


def truncated(path: Path, cut: int) -> Path:
    """`path` less its last `cut` bytes (a download or copy that stopped early)."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - cut])
    return path


class RunsShell:
    """Pickles as a call to os.system: what a hostile data file would hold."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return os.system, (self.command,)


def write_ddad(root: Path, depth: Callable[[Path, int], None]) -> Path:
    """One DDAD scene (the export's layout), two frames 1 m apart; depth(stem, k) writes each depth file."""
    scene = root / "000150"
    write_text(
        scene / "calibration" / "c0.json",
        json.dumps({"names": ["CAMERA_01"], "intrinsics": [{"fx": 1000.0, "fy": 1000.0, "cx": 968.0, "cy": 608.0}]}),
    )
    data = []
    for k in range(2):
        stamp = str(1000 + k)
        pose = {"translation": {"x": 0.0, "y": 0.0, "z": float(k)}, "rotation": {"qw": 1.0, "qx": 0, "qy": 0, "qz": 0}}
        data.append(
            {
                "id": {"name": "CAMERA_01", "timestamp": stamp},
                "datum": {"image": {"filename": f"{stamp}.jpg", "pose": pose}},
            }
        )
        write_image_file(scene / "rgb" / "CAMERA_01" / f"{stamp}.jpg", 38, 60)
        (scene / "depth" / "CAMERA_01").mkdir(parents=True, exist_ok=True)
        depth(scene / "depth" / "CAMERA_01" / stamp, k)
    write_text(scene / "scene_0.json", json.dumps({"data": data}))
    return root


def ddad_with_pickled_depth(root: Path) -> Path:
    marker = root / "pwned"

    def depth(stem: Path, k: int) -> None:
        np.save(stem.with_suffix(".npy"), np.array(RunsShell(f"touch {shlex.quote(str(marker))}"), dtype=object))

    return write_ddad(root / "ddad", depth)


def ddad_with_pickled_npz_member(root: Path) -> Path:
    marker = root / "pwned"

    def depth(stem: Path, k: int) -> None:
        evil = np.array([RunsShell(f"touch {shlex.quote(str(marker))}")], dtype=object)
        np.savez(stem.with_suffix(".npz"), values=evil, xy=np.zeros((1, 2), np.uint16))

    return write_ddad(root / "ddad", depth)


def user_folder(root: Path) -> list[str]:
    out = root / "mine"
    write_text(out / "notes.txt", "a user's file, not a dataset\n")
    write_text(out / "images" / "holiday.png", "not really a png\n")
    return synth_force_argv(out)


def synth_force_argv(out: Path) -> list[str]:
    """`python -m fova_warp.data.synth` arguments for a tiny forced build into `out`."""
    return ["--preset", "erp-test", "--out", str(out), "--num", "1", "--size", "16x8", "--quiet", "--force"]


def other_folder_dataset(root: Path) -> list[str]:
    """A user's own folder dataset (no `synth` record in dataset.yaml), with files named like the tool's."""
    out = root / "capture"
    write_text(out / "dataset.yaml", "format: fova-folder\nversion: 1\n")
    write_text(out / "frames.txt", "g00000_v0 cam 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n")
    return synth_force_argv(out)


CAMERA_HEAD = "model: pinhole\nwidth: 64\nheight: 48\n"
K_ROWS = "50 0 31.5\n0 50 23.5\n0 0 1\n"
OCAM = (
    "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB).\n\n"
    "{ss}\n\n#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB).\n\n"
    '{invpol}\n\n#center: "row" and "column", starting from 0 (C convention)\n\n24.0 32.0\n\n'
    '#affine parameters "c", "d", "e"\n\n1.0 0.0 0.0\n\n#image size: "height" and "width"\n\n{size}\n'
)


def ocam_file(root: Path, ss: str = "3 -40.0 0.0 0.01", invpol: str = "2 50.0 10.0", size: str = "48 64") -> Path:
    return write_text(root / "calib_results.txt", OCAM.format(ss=ss, invpol=invpol, size=size))


def folder_with_pose(root: Path, pose: str) -> Path:
    """A folder dataset whose frames.txt line 3 (after a comment line) holds `pose`."""
    ds = root / "capture"
    write_text(ds / "dataset.yaml", "format: fova-folder\nversion: 1\n")
    write_text(ds / "cameras" / "cam.yaml", CAMERA_HEAD + "fx: 50\nfy: 50\ncx: 31.5\ncy: 23.5\n")
    write_text(ds / "frames.txt", "# frame camera pose\nf0 cam 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n" + f"f1 cam {pose}\n")
    write_text(ds / "groups.txt", "f0 f1\n")
    return ds


def folder_with_image(root: Path, ext: str, cut: int) -> Path:
    ds = folder_with_pose(root, "1 0 0 0.5 0 1 0 0 0 0 1 0 0 0 0 1")
    for f in ("f0", "f1"):
        write_image_file(ds / "images" / f"{f}{ext}")
    truncated(ds / "images" / f"f1{ext}", cut)
    return ds


def folder_with_distance(root: Path, write: Callable[[Path], Any]) -> Path:
    """A two-frame folder dataset whose frame f0's distance map is written by write(path)."""
    ds = folder_with_image(root, ".png", 0)
    (ds / "distance").mkdir()
    write(ds / "distance" / "f0.npy")
    if not (ds / "distance" / "f0.npy").exists():  # np.savez appends .npz: put it at the looked-up name
        (ds / "distance" / "f0.npz").rename(ds / "distance" / "f0.npy")
    return ds


def folder_with_distance_pickle(root: Path) -> Path:
    command = f"touch {shlex.quote(str(root / 'pwned'))}"
    return folder_with_distance(root, lambda path: np.save(path, np.array(RunsShell(command), dtype=object)))


# A model small enough to build in a moment on the CPU, with no evaluation sets.
TINY = ["model.height=32", "model.width=64", "model.num_hypotheses=8", "data.test=[]", "train.max_minutes=null"]


def train_argv(root: Path, *overrides: str) -> list[str]:
    """`python -m fova_warp.train` arguments for a tiny run whose runs_dir is root/runs."""
    argv = ["--no-eval", "--set", f"runs_dir={root / 'runs'}"]
    for text in (*TINY, *overrides):
        argv += ["--set", text]
    return argv


def write_checkpoint(path: Path, *model_overrides: str) -> Path:
    """A tiny model's checkpoint at `path`; `model_overrides` change its model_config after the
    weights were taken (a file whose config and weights disagree)."""
    cfg = compose("small", overrides=TINY)
    model = build_model(cfg.model)
    model_config = to_dict(compose("small", overrides=[*TINY, *model_overrides]).model)
    state = {"run_config": to_dict(cfg), "model_config": model_config, "model": model.state_dict(), "step": 0}
    return save_checkpoint(state, path)


def run_with_checkpoint(root: Path, cut: int) -> list[str]:
    """`--resume` arguments of a run folder whose checkpoints/last.pt lost its last `cut` bytes."""
    run = root / "runs" / "run-1"
    truncated(write_checkpoint(run / "checkpoints" / "last.pt"), cut)
    return ["--resume", str(run), "--no-eval"]


def evaluate_folder_argv(root: Path, pose: str) -> list[str]:
    ckpt = write_checkpoint(root / "lone" / "x.pt")
    ds = folder_with_pose(root, pose)
    return ["--checkpoint", str(ckpt), "--data", f"folder:{ds}", "--max-samples", "1"]


def viz_argv(root: Path, calib: str, image_size: tuple[int, int] = (48, 64)) -> list[str]:
    image = write_image_file(root / "photo.png", *image_size)
    cam = write_text(root / "cam.yaml", calib)
    return ["--image", str(image), "--calib", str(cam), "--out", str(root / "viz"), "--size", "16"]


PINHOLE = CAMERA_HEAD + "fx: 50\nfy: 50\ncx: 31.5\ncy: 23.5\n"
NAN_POSE = "1 0 0 nan 0 1 0 0 0 0 1 0 0 0 0 1"


def on_meta(*shapes: tuple[int, ...]) -> list[torch.Tensor]:
    return [torch.empty(s, device="meta") for s in shapes]


CASES = [
    # --- item 1: data files are never unpickled
    *[
        Case(
            f"ddad_depth_{what}_is_refused_unrun",
            setup,
            lambda root: DDADDataset(root, split="val")[0],
            DatasetFileError,
            names,
            never_written=("pwned",),
        )
        for what, setup, names in [
            ("npy_holding_a_pickle", ddad_with_pickled_depth, ("1000.npy", "pickle", ".npz")),
            ("npz_with_an_object_member", ddad_with_pickled_npz_member, ("1000.npz", "pickle", "values")),
        ]
    ],
    Case(
        "folder_distance_npy_holding_a_pickle_is_refused_unrun",
        lambda root: folder_with_distance_pickle(root),
        lambda ds: FolderDataset(ds)[0],
        DatasetFileError,
        ("sample 'f0'", "f0.npy", "pickle"),
        never_written=("pwned",),
    ),
    Case(
        "folder_distance_map_that_is_an_npz_archive_is_refused",
        lambda root: folder_with_distance(root, lambda path: np.savez(path.with_suffix(".npz"), d=np.ones((48, 64)))),
        lambda ds: FolderDataset(ds)[0],
        DatasetFileError,
        ("sample 'f0'", "f0.npy", "expected a numeric array", ".npz archive"),
    ),
    # --- item 2: synth --force deletes only what the tool wrote
    cli_case(
        "synth_force_refuses_a_folder_holding_a_users_files",
        synth_main,
        user_folder,
        ("rc 2", "mine", "notes.txt", "images/holiday.png"),
    ),
    cli_case(
        "synth_force_refuses_a_folder_dataset_it_did_not_build",
        synth_main,
        other_folder_dataset,
        ("rc 2", "capture", "not built by"),
    ),
    cli_case(
        "synth_force_refuses_an_out_path_that_is_a_file",
        synth_main,
        lambda root: synth_force_argv(write_text(root / "data.bin", "x")),
        ("rc 2", "data.bin", "not a folder"),
    ),
    # --- item 3: truncated images are refused by name
    Case(
        "truncated_jpeg_is_refused",
        lambda root: truncated(write_image_file(root / "photo.jpg"), 400),
        read_image,
        DatasetFileError,
        ("photo.jpg", "truncated"),
    ),
    Case(
        "truncated_png_is_refused",
        lambda root: truncated(write_image_file(root / "frame.png"), 12),
        read_image,
        DatasetFileError,
        ("frame.png", "truncated"),
    ),
    Case(
        "folder_dataset_with_a_truncated_jpeg_names_the_sample_and_file",
        lambda root: folder_with_image(root, ".jpg", 300),
        lambda ds: FolderDataset(ds)[0],
        DatasetFileError,
        ("sample 'f0'", "f1.jpg", "truncated"),
    ),
    Case(
        "image_path_that_is_a_folder_is_not_called_missing",
        lambda root: (root / "frame.png").mkdir() or root / "frame.png",
        read_image,
        DatasetFileError,
        ("frame.png", "not a file"),
    ),
    # --- item 4: calibration files
    *[
        calibration_case(
            f"calibration_yaml_{what}_is_refused",
            lambda root, text=text: write_text(root / "cam.yaml", text),
            ("cam.yaml", *names),
        )
        for what, text, names in [
            ("bool_focal", CAMERA_HEAD + "fx: true\nfy: 50\ncx: 31.5\ncy: 23.5\n", ("fx", "True")),
            ("quoted_number", CAMERA_HEAD + "fx: 50\nfy: '50'\ncx: 31.5\ncy: 23.5\n", ("fy", "'50'")),
            (
                "bool_distortion",
                "model: radtan\nwidth: 64\nheight: 48\nfx: 50\nfy: 50\ncx: 31.5\ncy: 23.5\nk1: false\n",
                ("k1",),
            ),
        ]
    ],
    Case(
        "colmap_duplicate_camera_id_is_refused",
        lambda root: write_text(
            root / "cameras.txt",
            "# header\n1 PINHOLE 64 48 50 50 32 24\n2 PINHOLE 64 48 60 60 32 24\n1 PINHOLE 64 48 70 70 32 24\n",
        ),
        read_colmap_cameras,
        CalibrationError,
        ("cameras.txt", "camera id 1", "lines 2 and 4"),
    ),
    calibration_case(
        "intrinsics_matrix_fractional_size_is_refused",
        lambda root: write_text(root / "K.txt", K_ROWS + "64.7 48.2\n"),
        ("K.txt", "line 4", "64.7"),
    ),
    calibration_case(
        "ocamcalib_ss_count_not_matching_its_coefficients_is_refused",
        lambda root: ocam_file(root, ss="4 -40.0 0.0 0.01"),
        ("calib_results.txt", "line 3", "ss", "4", "3"),
    ),
    calibration_case(
        "ocamcalib_invpol_count_not_matching_its_coefficients_is_refused",
        lambda root: ocam_file(root, invpol="1 50.0 10.0"),
        ("calib_results.txt", "line 7", "invpol"),
    ),
    calibration_case(
        "ocamcalib_fractional_image_size_is_refused",
        lambda root: ocam_file(root, size="48.5 64"),
        ("calib_results.txt", "line 19", "48.5"),
    ),
    # --- item 5: frames.txt poses
    *[
        Case(
            f"folder_frames_pose_{what}_names_file_and_line",
            lambda root, pose=pose: folder_with_pose(root, pose),
            FolderDataset,
            DatasetFileError,
            ("frames.txt", "line 3", "f1", why),
        )
        for what, pose, why in [
            ("nan", "1 0 0 nan 0 1 0 0 0 0 1 0 0 0 0 1", "finite"),
            ("inf", "1 0 0 0 0 1 0 0 0 0 1 -inf 0 0 0 1", "finite"),
            ("scaled_rotation", "2 0 0 0 0 2 0 0 0 0 2 0 0 0 0 1", "rotation"),
            ("sheared_rotation", "1 0.3 0 0 0 1 0 0 0 0 1 0 0 0 0 1", "rotation"),
            ("reflection", "-1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1", "rotation"),
            ("last_row", "1 0 0 0 0 1 0 0 0 0 1 0 0 0 1 1", "0 0 0 1"),
        ]
    ],
]


CASES += [
    # --- training config: refused by the config (the key named), before any run folder exists
    *[
        Case(
            f"config_{what}_is_refused_by_key",
            lambda root, o=override: [o],
            lambda overrides: compose("small", overrides=overrides),
            ConfigError,
            names,
        )
        for what, override, names in [
            (
                "unknown_synthetic_preset",
                "data.train=synthetic:no-such-preset",
                ("train", "no-such-preset", "erp-test"),
            ),
            ("one_view", "data.num_views=1", ("config.data", "num_views", "got 1")),
            ("more_views_than_the_preset", "data.num_views=5", ("num_views=5", "indoor-pinhole-train", "2 views")),
            ("nan_learning_rate", "optim.lr=.nan", ("config.optim", "lr", "nan")),
            ("negative_learning_rate", "optim.lr=-0.001", ("config.optim", "lr", "-0.001")),
            ("zero_learning_rate", "optim.lr=0", ("config.optim", "lr", "0.0")),
            ("negative_weight_decay", "optim.weight_decay=-1", ("config.optim", "weight_decay")),
            ("zero_gamma", "optim.gamma=0", ("config.optim", "gamma")),
            ("milestone_past_the_end", "optim.milestones=[0.5, 1.5]", ("config.optim", "milestones[1]", "1.5")),
            ("negative_workers", "data.workers=-1", ("config.data", "workers")),
            ("jitter_of_one", "data.color_jitter=1.0", ("config.data", "color_jitter")),
            ("test_spec_without_kind", "data.test=[erp-test]", ("config.data", "test[0]", "kind:where")),
            ("empty_eval_clamp", "eval.clamp=[5, 1]", ("config.eval", "clamp")),
            ("negative_figures", "eval.figures=-1", ("config.eval", "figures")),
        ]
    ],
    cli_case(
        "train_with_an_unknown_preset_exits_2_and_leaves_no_run_folder",
        train_main,
        lambda root: train_argv(root, "data.train=synthetic:no-such-preset"),
        ("rc 2", "no-such-preset", "valid presets"),
        never_written=("runs",),
    ),
    cli_case(
        "train_whose_batch_outgrows_the_dataset_leaves_no_run_folder",
        train_main,
        lambda root: train_argv(root, f"data.train=folder:{folder_with_image(root, '.png', 0)}", "train.batch_size=4"),
        ("rc 2", "train.batch_size=4", "1 samples"),
        never_written=("runs",),
    ),
    cli_case(
        "train_resume_may_not_change_the_model",
        train_main,
        lambda root: [*run_with_checkpoint(root, 0), "--set", "model.num_hypotheses=16"],
        ("rc 2", "model.num_hypotheses", "optim.lr"),
    ),
    # --- checkpoints: a truncated one, one whose config and weights disagree
    cli_case(
        "train_resume_of_a_truncated_checkpoint_exits_2_naming_it",
        train_main,
        lambda root: run_with_checkpoint(root, 2000),
        ("rc 2", "last.pt", "could not be read"),
    ),
    Case(
        "checkpoint_whose_weights_do_not_fit_its_model_config_names_file_and_keys",
        lambda root: write_checkpoint(root / "lone" / "x.pt", "model.refine=true"),
        load_model,
        CheckpointError,
        ("x.pt", "model_config", "missing", "refine"),
    ),
    cli_case(
        "evaluate_of_a_checkpoint_whose_weights_do_not_fit_exits_2_naming_it",
        evaluate_main,
        lambda root: (
            ["--checkpoint", str(write_checkpoint(root / "lone" / "x.pt", "model.refine=true")), "--data"]
            + [f"folder:{folder_with_image(root, '.png', 0)}"]
        ),
        ("rc 2", "x.pt", "missing"),
        never_written=("lone/eval*", "eval*"),
    ),
    # --- a dataset file's error through the command lines
    cli_case(
        "train_on_a_folder_with_a_nan_pose_exits_2_naming_the_file",
        train_main,
        lambda root: train_argv(root, f"data.train=folder:{folder_with_pose(root, NAN_POSE)}"),
        ("rc 2", "frames.txt", "line 3"),
        never_written=("runs",),
    ),
    cli_case(
        "evaluate_on_a_folder_with_a_nan_pose_exits_2_naming_the_file",
        evaluate_main,
        lambda root: evaluate_folder_argv(root, NAN_POSE),
        ("rc 2", "frames.txt", "line 3"),
        never_written=("lone/eval*", "eval*"),
    ),
    # --- viz: the same rules as predict
    cli_case(
        "viz_with_a_malformed_calibration_exits_2_naming_it",
        viz_main,
        lambda root: viz_argv(root, "model: pinhole\nwidth: 64\n"),
        ("rc 2", "cam.yaml"),
        never_written=("viz",),
    ),
    cli_case(
        "viz_refuses_an_image_of_another_size_than_its_calibration",
        viz_main,
        lambda root: viz_argv(root, PINHOLE, (24, 32)),
        ("rc 2", "photo.png", "24x32", "cam.yaml", "48x64"),
        never_written=("viz",),
    ),
    cli_case(
        "viz_size_beyond_the_maximum_is_refused_before_allocating",
        viz_main,
        lambda root: ["--out", str(root / "viz"), "--size", "100000"],
        ("rc 2", "--size", "2048", "100000"),
        never_written=("viz",),
    ),
    Case(
        "viz_input_that_is_not_an_image_is_a_dataset_file_error",
        lambda root: (write_text(root / "photo.png", "not an image"), write_text(root / "cam.yaml", PINHOLE)),
        lambda paths: load_input(*paths),
        DatasetFileError,
        ("photo.png", "not an image"),
    ),
    Case(
        "viz_input_truncated_image_is_refused_by_name",
        lambda root: (truncated(write_image_file(root / "photo.jpg"), 300), write_text(root / "cam.yaml", PINHOLE)),
        lambda paths: load_input(*paths),
        DatasetFileError,
        ("photo.jpg", "truncated"),
    ),
    # --- tensors the kernels cannot read
    Case(
        "cost_volume_on_the_meta_device_names_the_argument_and_the_devices",
        lambda root: [*on_meta((1, 8, 4, 8), (1, 2, 8, 4, 8), (1, 2, 4, 4)), torch.ones(2, device="meta")],
        lambda args: build_cost_volume(*args),
        ValueError,
        ("ref_feat", "meta", "cpu", "cuda"),
    ),
    Case(
        "sample_cube_on_the_meta_device_names_the_argument_and_the_devices",
        lambda root: on_meta((1, 6, 2, 4, 4), (1, 5, 3)),
        lambda args: sample_cube(*args),
        ValueError,
        ("cube", "meta", "cpu", "cuda"),
    ),
    Case(
        "sample_erp_on_the_meta_device_names_the_argument_and_the_devices",
        lambda root: on_meta((1, 2, 4, 8), (1, 5, 2)),
        lambda args: sample_erp(*args),
        ValueError,
        ("erp", "meta", "cpu", "cuda"),
    ),
]


def predict_views(root: Path, ref_image: Path | None = None) -> list[str]:
    """predict's --ref/--src arguments for two 64x48 pinhole views (the reference image may be replaced)."""
    calib = write_text(root / "cam.yaml", "model: pinhole\nwidth: 64\nheight: 48\nfx: 50\nfy: 50\ncx: 31.5\ncy: 23.5\n")
    pose = write_text(root / "pose.txt", "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    src_pose = write_text(root / "src_pose.txt", "1 0 0 0.2\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    ref = ref_image or write_image_file(root / "ref.png")
    src = write_image_file(root / "src.png")
    return ["--checkpoint", str(root / "no.pt"), "--ref", ref, calib, pose, "--src", src, calib, src_pose]


def make_folder(path: Path) -> Path:
    path.mkdir(parents=True)
    return path


def cut_jpeg(root: Path) -> Path:
    path = write_image_file(root / "ref.jpg")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


CASES += [
    # --- issue #31: predict checks its inputs and --out before the model loads
    cli_case(
        "predict_out_naming_an_existing_file_is_refused",
        predict_main,
        lambda root: [*predict_views(root), "--out", write_text(root / "taken.txt", "x")],
        ("taken.txt", "existing file"),
    ),
    cli_case(
        "predict_reference_image_that_is_a_folder_is_not_a_file",
        predict_main,
        lambda root: [*predict_views(root, ref_image=make_folder(root / "a_folder")), "--out", root / "out"],
        ("a_folder", "not a file"),
        ("out",),
    ),
    cli_case(
        "predict_truncated_jpeg_names_the_file",
        predict_main,
        lambda root: [*predict_views(root, ref_image=cut_jpeg(root)), "--out", root / "out"],
        ("ref.jpg",),
        ("out",),
    ),
    cli_case(
        "predict_canonical_size_off_the_stride_is_refused_by_option",
        predict_main,
        lambda root: [*predict_views(root), "--out", root / "out", "--canonical-size", "50", "64"],
        ("--canonical-size", "multiples of 32", "50"),
        ("out",),
    ),
    cli_case(
        "evaluate_canonical_size_off_the_stride_is_refused_by_option",
        evaluate_main,
        lambda root: ["--checkpoint", root / "no.pt", "--data", "folder:x", "--canonical-size", "64", "100"],
        ("--canonical-size", "multiples of 32", "100"),
        ("eval*",),
    ),
    cli_case(
        "predict_folder_without_dataset_yaml_is_refused_by_name",
        predict_main,
        lambda root: ["--checkpoint", root / "no.pt", "--folder", root, "--out", root / "out"],
        ("dataset.yaml",),
        ("out",),
    ),
]


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_probe_names_are_unique():
    assert len({c.name for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_bad_input_is_refused_by_name_and_loses_nothing(case: Case, tmp_path: Path) -> None:
    arg = case.setup(tmp_path)
    before = snapshot(tmp_path)
    with pytest.raises(case.error) as info:
        case.call(arg)
    message = str(info.value)
    missing = [n for n in case.names if n not in message]
    assert not missing, f"message does not name {missing}: {message}"
    after = snapshot(tmp_path)
    lost = [p for p, data in before.items() if after.get(p) != data]
    assert not lost, f"files lost or changed: {lost}"
    for p in case.never_written:  # a pattern: evaluate names its folders eval-<dataset>
        assert not list(tmp_path.glob(p)), f"{p} was written"


def test_evaluate_of_a_checkpoint_outside_a_run_folder_writes_beside_it(tmp_path, monkeypatch):
    ckpt = write_checkpoint(tmp_path / "lone" / "x.pt")
    ds = folder_with_distance(tmp_path, lambda path: np.save(path, np.full((48, 64), 2.0, np.float32)))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    with contextlib.redirect_stdout(io.StringIO()):
        run_cli(evaluate_main, ["--checkpoint", ckpt, "--data", f"folder:{ds}", "--max-samples", "1"])
    (out,) = (tmp_path / "lone").glob("eval-*")  # one folder per dataset, beside the checkpoint
    assert (out / "metrics.json").is_file()
    assert not list(work.iterdir())  # nothing in the working directory
