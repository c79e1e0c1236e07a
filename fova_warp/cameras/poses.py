"""Pose files: our 4x4/3x4 text, KITTI pose lines and COLMAP images.txt, read as cam_to_world.

`load_poses` tells the formats apart and returns float64 (4, 4) cam_to_world matrices (OpenCV
camera frame, docs/conventions.md); every rotation is checked to be orthonormal. `check_sources_in_front`
warns about the usual sign of a world_to_cam pose given as cam_to_world.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

POSE_CONVENTIONS = ("cam_to_world", "world_to_cam")
POSE_FORMATS = ("matrix", "kitti", "colmap")
# max |R^T R - I| a rotation may have; files written with 6 decimals are ~1e-6 off
ORTHONORMAL_TOL = 1e-3
# a source centre counts as behind the reference when it lies more than this far behind the
# image plane, so a sideways stereo baseline (z ~ 0) never warns
BEHIND_ANGLE_DEG = 5.0

PoseKey = str | int


class PoseError(ValueError):
    """A pose file that cannot be read; the message names the file and the line or image."""


class PoseWarning(UserWarning):
    """Poses that read fine but look wrong (sources behind the reference camera)."""


@dataclass(frozen=True, eq=False)
class ColmapImage:
    """One entry of COLMAP's images.txt: ids, name and the (4, 4) float64 cam_to_world pose."""

    image_id: int
    camera_id: int
    name: str
    cam_to_world: np.ndarray


# --------------------------------------------------------------------------- checks


def _check_pose(pose: np.ndarray, where: str) -> np.ndarray:
    """A finite rigid (4, 4) pose, else PoseError "<where>: ..."."""
    if not np.all(np.isfinite(pose)):
        raise PoseError(f"{where}: non-finite values in the pose")
    if np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
        raise PoseError(f"{where}: the last row of a 4x4 pose must be 0 0 0 1, got {pose[3].tolist()}")
    rot = pose[:3, :3]
    err = float(np.abs(rot.T @ rot - np.eye(3)).max())
    if err > ORTHONORMAL_TOL:
        raise PoseError(f"{where}: the rotation is not orthonormal (max |R^T R - I| = {err:.3g} > {ORTHONORMAL_TOL})")
    if np.linalg.det(rot) < 0:
        raise PoseError(f"{where}: the rotation has determinant < 0 (a reflection, not a rotation)")
    return pose


def _check_convention(convention: str | None) -> None:
    if convention is not None and convention not in POSE_CONVENTIONS:
        raise ValueError(f"convention must be one of {POSE_CONVENTIONS} or None, got {convention!r}")


def _to_cam_to_world(pose: np.ndarray, convention: str) -> np.ndarray:
    if convention == "cam_to_world":
        return pose
    out = np.eye(4)  # rigid inverse, exact for an orthonormal R
    out[:3, :3] = pose[:3, :3].T
    out[:3, 3] = -pose[:3, :3].T @ pose[:3, 3]
    return out


def check_sources_in_front(
    ref_to_world: np.ndarray, src_to_world: np.ndarray | Sequence[np.ndarray], *, where: str = ""
) -> bool:
    """Warn (PoseWarning) when every source camera's centre lies behind the reference camera.

    ref_to_world `(4, 4)`, src_to_world `(4, 4)` or `(V, 4, 4)` cam_to_world (numpy or CPU torch).
    A centre is behind when it lies more than BEHIND_ANGLE_DEG behind the reference's image
    plane; centres at the reference's own are ignored. This is the usual sign of world_to_cam
    poses read as cam_to_world; it means nothing for a 360-degree reference, so skip it there.
    `where` (e.g. the reference image's name) goes into the message. Returns False if it warned.
    """
    ref = np.asarray(ref_to_world, dtype=np.float64)
    src = np.asarray(src_to_world, dtype=np.float64)
    if ref.shape != (4, 4):
        raise ValueError(f"ref_to_world must have shape (4, 4), got {ref.shape}")
    src = src.reshape(-1, 4, 4) if src.shape[-2:] == (4, 4) else src
    if src.ndim != 3 or src.shape[1:] != (4, 4):
        raise ValueError(f"src_to_world must have shape (4, 4) or (V, 4, 4), got {src.shape}")
    centres = (src[:, :3, 3] - ref[:3, 3]) @ ref[:3, :3]  # source centres in the reference frame
    dist = np.linalg.norm(centres, axis=1)
    scale = max(float(dist.max(initial=0.0)), float(np.abs(ref[:3, 3]).max()), 1.0)
    seen = dist > 1e-9 * scale
    if not seen.any():
        return True
    behind = centres[seen, 2] < -math.sin(math.radians(BEHIND_ANGLE_DEG)) * dist[seen]
    if behind.all():
        label = f" ({where})" if where else ""
        warnings.warn(
            f"all {int(seen.sum())} source camera centres lie behind the reference camera{label}: "
            "this is the usual sign of world_to_cam poses read as cam_to_world; check the pose "
            "convention (convention='world_to_cam', CLI --pose-convention world_to_cam)",
            PoseWarning,
            stacklevel=2,
        )
        return False
    return True


# --------------------------------------------------------------------------- the formats


def _data_lines(path: Path) -> list[tuple[int, list[str]]]:
    """(1-based line number, tokens) of the non-empty, non-comment lines; commas count as spaces."""
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise PoseError(f"{path}: not a text file") from None
    return [
        (n, line.replace(",", " ").split())
        for n, line in enumerate(text.splitlines(), 1)
        if line.strip() and not line.lstrip().startswith("#")
    ]


def _numbers(path: Path, n: int, tokens: list[str]) -> list[float]:
    try:
        return [float(v) for v in tokens]
    except ValueError:
        raise PoseError(f"{path} line {n}: non-numeric value in {' '.join(tokens)!r}") from None


def _read_matrix(path: Path, lines: list[tuple[int, list[str]]], convention: str) -> dict[PoseKey, np.ndarray]:
    values = [v for n, tokens in lines for v in _numbers(path, n, tokens)]
    if len(values) not in (12, 16):
        raise PoseError(f"{path}: holds {len(values)} numbers; a pose file holds a 4x4 (16) or 3x4 (12) matrix")
    pose = np.eye(4)
    pose[: len(values) // 4] = np.reshape(values, (-1, 4))
    return {0: _to_cam_to_world(_check_pose(pose, str(path)), convention)}


def _read_kitti(path: Path, lines: list[tuple[int, list[str]]], convention: str) -> dict[PoseKey, np.ndarray]:
    poses: dict[PoseKey, np.ndarray] = {}
    for index, (n, tokens) in enumerate(lines):
        if len(tokens) != 12:
            raise PoseError(f"{path} line {n}: KITTI pose lines hold 12 numbers (3x4 row-major), got {len(tokens)}")
        pose = np.eye(4)
        pose[:3] = np.reshape(_numbers(path, n, tokens), (3, 4))
        poses[index] = _to_cam_to_world(_check_pose(pose, f"{path} line {n}"), convention)
    return poses


def _quaternion_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Hamilton unit quaternion (w, x, y, z) -> (3, 3) rotation, as COLMAP (Eigen) reads it."""
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def read_colmap_images(path: str | Path, *, convention: str | None = None) -> dict[str, ColmapImage]:
    """COLMAP `images.txt` -> {image name: ColmapImage} with cam_to_world poses.

    Two lines per image: `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`, then its POINTS2D (may
    be empty). COLMAP's pose is world_to_cam (x_cam = R(q) X + t); `convention=None` reads it so,
    "cam_to_world" is for tools that write the inverse into this layout. A quaternion whose norm
    is off 1 by more than 1e-3 and non-finite values raise PoseError naming the image.
    """
    path = Path(path)
    _check_convention(convention)
    convention = convention or "world_to_cam"
    try:
        raw = path.read_text().splitlines()
    except UnicodeDecodeError:
        raise PoseError(f"{path}: not a text file") from None
    images: dict[str, ColmapImage] = {}
    n = 0
    while n < len(raw):
        line, n = raw[n], n + 1
        if not line.strip() or line.lstrip().startswith("#"):
            continue  # as COLMAP's reader: blank lines only ever separate, except a POINTS2D line
        parts = line.split(maxsplit=9)
        where = f"{path} line {n}"
        try:
            image_id, camera_id = int(parts[0]), int(parts[8])
            qw, qx, qy, qz, tx, ty, tz = (float(v) for v in parts[1:8])
            name = parts[9].strip()
        except (ValueError, IndexError):
            raise PoseError(
                f"{where}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {line.strip()!r}"
            ) from None
        where = f"{path} image {name!r} (line {n})"
        points = raw[n].split() if n < len(raw) else []
        if len(points) % 3 or any(not _is_number(v) for v in points):
            raise PoseError(
                f"{path} line {n + 1}: expected the POINTS2D line (X Y POINT3D_ID triples, may be empty) "
                f"of image {name!r}; COLMAP's images.txt has two lines per image"
            )
        n += 1
        q = np.array([qw, qx, qy, qz])
        t = np.array([tx, ty, tz])
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
            raise PoseError(f"{where}: non-finite values in the pose")
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > ORTHONORMAL_TOL:
            raise PoseError(f"{where}: the quaternion (qw qx qy qz) has norm {norm:.6g}, not 1")
        pose = np.eye(4)
        pose[:3, :3] = _quaternion_matrix(*(q / norm))
        pose[:3, 3] = t
        if name in images:
            raise PoseError(f"{where}: image name {name!r} appears twice")
        images[name] = ColmapImage(image_id, camera_id, name, _to_cam_to_world(pose, convention))
    if not images:
        raise PoseError(f"{path}: no images in this COLMAP images.txt")
    return images


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _detect(path: Path, lines: list[tuple[int, list[str]]]) -> str:
    if not lines:
        raise PoseError(f"{path}: no poses in this file")
    first = lines[0][1]
    if len(first) >= 10 and not all(_is_number(v) for v in first):
        return "colmap"
    if all(len(tokens) == 12 for _, tokens in lines):
        return "kitti"  # one line of 12 is also our 3x4 file: the same matrix either way
    return "matrix"


def load_poses(path: str | Path, *, convention: str | None = None, fmt: str | None = None) -> dict[PoseKey, np.ndarray]:
    """A pose file -> {key: (4, 4) float64 cam_to_world}, the format told by content or `fmt`.

    Formats (`fmt`, POSE_FORMATS):
    - "matrix": our text file, one pose of 16 (4x4) or 12 (3x4) numbers; key 0.
    - "kitti": one pose per line, 12 numbers, a 3x4 row-major matrix (KITTI odometry's
      poses/XX.txt); keys 0, 1, ... in line order.
    - "colmap": COLMAP's images.txt (or a folder holding it); keys are the image names.

    `convention` says what the file holds: "cam_to_world" or "world_to_cam" (inverted here).
    None (the default) is the format's own: cam_to_world for "matrix" and "kitti" (KITTI's
    poses are camera-to-world), world_to_cam for "colmap" (COLMAP's definition).
    PoseError (a ValueError) names the file and the line or image of a non-finite value, a
    rotation that is not orthonormal (max |R^T R - I| > 1e-3) or has det < 0.
    """
    path = Path(path)
    _check_convention(convention)
    if fmt is not None and fmt not in POSE_FORMATS:
        raise ValueError(f"fmt must be one of {POSE_FORMATS} or None, got {fmt!r}")
    if path.is_dir():
        if not (path / "images.txt").is_file():
            raise FileNotFoundError(f"{path} is a folder without a COLMAP images.txt")
        path = path / "images.txt"
    if not path.is_file():
        raise FileNotFoundError(f"pose file {path} does not exist")
    if fmt == "colmap":
        return {name: image.cam_to_world for name, image in read_colmap_images(path, convention=convention).items()}
    lines = _data_lines(path)
    fmt = fmt or _detect(path, lines)
    if fmt == "colmap":
        return load_poses(path, convention=convention, fmt="colmap")
    reader = _read_kitti if fmt == "kitti" else _read_matrix
    return reader(path, lines, convention or "cam_to_world")


def load_pose(
    path: str | Path, key: PoseKey | None = None, *, convention: str | None = None, fmt: str | None = None
) -> np.ndarray:
    """One (4, 4) float64 cam_to_world pose from a pose file (`load_poses`' formats and arguments).

    `key` picks a pose from a file of several: a KITTI line index, or a COLMAP image name (also
    matched by a unique path suffix or file name, so an image's path finds its entry). A file of
    one pose needs no key. ValueError listing the keys if the choice is missing or unknown.
    """
    poses = load_poses(path, convention=convention, fmt=fmt)
    if key is None:
        if len(poses) == 1:
            return next(iter(poses.values()))
        raise ValueError(f"{path} holds {len(poses)} poses; pick one with key= (keys: {_preview(poses)})")
    return poses[match_key(poses, key, path)]


def match_key(keys: Iterable[PoseKey], key: PoseKey, path: str | Path) -> PoseKey:
    """The entry of `keys` that `key` names: itself (a digit string names a line index), else for
    a name the unique key that is a path suffix of it or has its file name. ValueError naming
    `path` and listing the keys otherwise."""
    keys = list(keys)
    if key in keys:
        return key
    if isinstance(key, str) and key.strip().isdigit() and int(key) in keys:
        return int(key)  # a line index typed on a command line
    if isinstance(key, str):
        text = Path(key).as_posix()
        names = [k for k in keys if isinstance(k, str)]
        for found in (
            [k for k in names if text.endswith("/" + k.lstrip("/"))],
            [k for k in names if Path(k).name == Path(text).name],
        ):
            if len(found) == 1:
                return found[0]
            if len(found) > 1:
                raise ValueError(f"{path}: {key!r} matches several entries: {sorted(found)[:6]}")
    raise ValueError(f"{path}: no entry {key!r} (entries: {_preview(keys)})")


def _preview(keys: Iterable[PoseKey], n: int = 8) -> str:
    keys = list(keys)
    shown = ", ".join(repr(k) for k in keys[:n])
    return shown + (f", ... ({len(keys)} in all)" if len(keys) > n else "")
