"""The generic on-disk format: a folder of frames, their calibration and poses, and groups.

Users can store their own captures this way; the synthetic presets are written in it.

Layout::

    my_capture/
      dataset.yaml          format: fova-folder, version: 1, depth: distance | depth, depth_scale: 1.0
      cameras/
        front.yaml          one calibration file per camera (fova_warp.cameras.save_camera)
      frames.txt            one line per frame: <frame> <camera> <16 numbers: cam_to_world, row-major>
      groups.txt            one line per sample: <reference frame> <source frame> [<source frame> ...]
      images/<frame>.png    8-bit RGB (PNG or JPEG: .png, .jpg, .jpeg are looked up in that order)
      distance/<frame>.npy  optional (H, W) float32 map; NaN (or <= 0) = unknown

`depth: distance` means the maps hold range along each pixel's ray (what the model uses);
`depth: depth` means z-depth along the optical axis, converted to distance at load time. Stored
values times `depth_scale` are metres (e.g. 0.001 for millimetres). Poses map camera
coordinates (OpenCV axes: x right, y down, z forward) to world coordinates; each must be rigid
(finite, last row 0 0 0 1, an orthonormal rotation without reflection). Blank lines and lines
starting with `#` are ignored in the text files (error messages count every line). A PNG or
JPEG cut short is an error, not an image with filler rows. Example::

    # dataset.yaml
    format: fova-folder
    version: 1
    depth: distance
    depth_scale: 1.0

    # cameras/front.yaml
    model: pinhole
    width: 640
    height: 480
    fx: 500.0
    fy: 500.0
    cx: 319.5
    cy: 239.5

    # frames.txt
    f000 front 1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1
    f001 front 1 0 0 0.3  0 1 0 0  0 0 1 0  0 0 0 1

    # groups.txt
    f000 f001
    f001 f000

Then `FolderDataset("my_capture")[0]` is a `Sample` with view 0 = f000, view 1 = f001.
`write_folder_dataset` writes the same layout from Python.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import yaml

from fova_warp.data.sample import Sample, depth_to_distance

FORMAT_NAME = "fova-folder"
FORMAT_VERSION = 1
DEPTH_KINDS = ("distance", "depth")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
_META_KEYS = ("format", "version", "depth", "depth_scale", "name", "synth")


class DatasetFileError(ValueError):
    """A missing, unreadable or malformed dataset file; the message names the file and the sample."""


@dataclass(frozen=True)
class FolderMeta:
    depth: str = "distance"
    depth_scale: float = 1.0
    name: str = ""
    synth: dict | None = None


def read_image(path: Path, sample: str = "") -> torch.Tensor:
    """8-bit or 16-bit RGB file -> (3, H, W) float32 in [0, 1]; a truncated PNG or JPEG is an error."""
    raw = decode_image_file(path, sample)
    if raw.ndim == 2:
        raw = np.repeat(raw[..., None], 3, 2)
    if raw.shape[2] == 4:
        raw = raw[..., :3]
    scale = 65535.0 if raw.dtype == np.uint16 else 255.0
    rgb = np.ascontiguousarray(raw[..., ::-1]).astype(np.float32) / scale
    return torch.from_numpy(rgb).permute(2, 0, 1).contiguous()


def decode_image_file(path: Path, sample: str = "", flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """The file's pixels as cv2 decodes them (BGR order), after `image_truncation` passed on its bytes.

    DatasetFileError naming the file if it is missing, truncated or not an image.
    """
    if not path.is_file():
        why = "missing" if not path.exists() else "not a file"
        raise DatasetFileError(f"{_what(sample)}cannot read image {path} ({why})")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise DatasetFileError(f"{_what(sample)}cannot read image {path} ({e})") from e
    problem = image_truncation(data) if data else "empty file"
    raw = None if problem else cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if raw is None:
        raise DatasetFileError(f"{_what(sample)}cannot read image {path} ({problem or 'corrupt or not an image'})")
    return raw


def image_truncation(data: bytes) -> str | None:
    """Why a PNG or JPEG file's bytes stop before the image's end, or None if they do not.

    libjpeg fills the missing rows of a cut JPEG with grey and only warns, and libpng can accept
    a PNG cut after its pixel data, so completeness is checked on the container: a PNG's chunks
    must run whole up to IEND, a JPEG's segments and scans up to the EOI marker (bytes after it,
    which some cameras append, are fine). Other formats pass: their decoders are left to judge.
    """
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return _png_truncation(data)
    if data.startswith(b"\xff\xd8"):
        return _jpeg_truncation(data)
    return None


def _png_truncation(data: bytes) -> str | None:
    pos = 8
    while pos + 8 <= len(data):
        length = int.from_bytes(data[pos : pos + 4], "big")
        kind = data[pos + 4 : pos + 8]
        pos += 12 + length  # length, type, data, CRC
        if pos > len(data):
            return f"truncated PNG: chunk {kind.decode('latin-1')!r} runs past the end of the file"
        if kind == b"IEND":
            return None
    return "truncated PNG: no IEND chunk"


def _jpeg_truncation(data: bytes) -> str | None:
    pos, n = 2, len(data)
    while pos + 2 <= n:
        if data[pos] != 0xFF:
            return f"corrupt JPEG: expected a marker at byte {pos}"
        marker = data[pos + 1]
        if marker == 0xD9:  # EOI
            return None
        if marker == 0xFF:  # fill byte before a marker
            pos += 1
            continue
        if 0xD0 <= marker <= 0xD7 or marker == 0x01:  # markers without a length
            pos += 2
            continue
        if pos + 4 > n:
            break
        pos += 2 + int.from_bytes(data[pos + 2 : pos + 4], "big")
        if marker == 0xDA:  # start of scan: entropy-coded data up to the next marker other than RSTn
            while True:
                pos = data.find(b"\xff", pos)
                if pos < 0 or pos + 1 >= n:
                    return "truncated JPEG: the scan data stops before the end-of-image marker"
                nxt = data[pos + 1]
                if nxt == 0x00 or 0xD0 <= nxt <= 0xD7:  # a stuffed 0xFF byte or a restart marker
                    pos += 2
                    continue
                break
    return "truncated JPEG: no end-of-image marker"


def write_image(path: Path, image: torch.Tensor) -> None:
    """(3, H, W) float in [0, 1] -> 8-bit RGB file (PNG or JPEG by extension)."""
    arr = (image.detach().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255.0 + 0.5).astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(arr[..., ::-1])):
        raise OSError(f"could not write image {path}")


def load_npy(path: Path, sample: str = "", convert_to: str = "a plain numeric array", fields: bool = False) -> Any:
    """A .npy file's plain numeric array, never unpickled: a file needing pickle is an error.

    Unpickling a data file runs whatever code it names, so such a file (object arrays) is
    refused by name; `convert_to` says in the message what to convert it to. fields=True also
    takes a structured array or an .npz archive (returned as {name: array}), for formats that
    store several arrays per file.
    """
    if not path.is_file():
        raise DatasetFileError(f"{_what(sample)}missing file {path}")
    try:
        data = np.load(path, allow_pickle=False)
        if isinstance(data, np.lib.npyio.NpzFile):
            with data:
                data = {k: _npz_member(data, k, path, sample, convert_to) for k in data.files}
        if not fields and not (isinstance(data, np.ndarray) and data.dtype.kind in "biuf"):
            found = "an .npz archive" if isinstance(data, dict) else f"dtype {data.dtype}"
            raise DatasetFileError(f"{_what(sample)}{path}: expected a numeric array, found {found}")
        return data
    except DatasetFileError:
        raise
    except ValueError as e:
        if _needs_pickle(path):
            raise DatasetFileError(_pickle_refused(path, sample, convert_to)) from None
        raise DatasetFileError(f"{_what(sample)}corrupt file {path}: {e}") from e
    except Exception as e:  # numpy raises several types for truncated or foreign files
        raise DatasetFileError(f"{_what(sample)}corrupt file {path}: {e}") from e


def _npz_member(archive: Any, key: str, path: Path, sample: str, convert_to: str) -> np.ndarray:
    with archive.zip.open(f"{key}.npy") as f:
        if _header_dtype(f).hasobject:
            raise DatasetFileError(_pickle_refused(path, sample, convert_to, member=key))
    return archive[key]


def _needs_pickle(path: Path) -> bool:
    try:
        with path.open("rb") as f:
            return _header_dtype(f).hasobject
    except (OSError, ValueError):
        return False


def _header_dtype(f: Any) -> np.dtype:
    """The dtype a .npy stream's header declares (reads the header only, never the data)."""
    version = np.lib.format.read_magic(f)
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    return read(f)[2]


def _pickle_refused(path: Path, sample: str, convert_to: str, member: str = "") -> str:
    what = f"member {member!r} of {path}" if member else str(path)
    return (
        f"{_what(sample)}{what} holds Python objects that only pickle can read, and data files are "
        f"never unpickled (unpickling runs code the file names); convert it to {convert_to}"
    )


def _what(sample: str) -> str:
    return f"sample {sample!r}: " if sample else ""


def _lines(path: Path) -> list[tuple[int, list[str]]]:
    """(line number from 1, fields) of each line that is not blank or a `#` comment."""
    out = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if line and not line.startswith("#"):
            out.append((number, line.split()))
    return out


def read_meta(root: Path) -> FolderMeta:
    path = root / "dataset.yaml"
    if not path.is_file():
        raise FileNotFoundError(
            f"{root} is not a {FORMAT_NAME} dataset: expected {path} (see fova_warp.data.folder for the layout)"
        )
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise DatasetFileError(f"corrupt file {path}: {e}") from e
    if not isinstance(data, dict):
        raise DatasetFileError(f"{path}: expected a mapping")
    unknown = sorted(set(data) - set(_META_KEYS))
    if unknown:
        raise DatasetFileError(f"{path}: unknown key(s) {unknown}; valid keys: {list(_META_KEYS)}")
    if data.get("format", FORMAT_NAME) != FORMAT_NAME:
        raise DatasetFileError(f"{path}: format must be {FORMAT_NAME!r}, got {data.get('format')!r}")
    if int(data.get("version", FORMAT_VERSION)) != FORMAT_VERSION:
        raise DatasetFileError(f"{path}: version {data.get('version')!r} is not supported (expected {FORMAT_VERSION})")
    depth = data.get("depth", "distance")
    if depth not in DEPTH_KINDS:
        raise DatasetFileError(f"{path}: depth must be one of {DEPTH_KINDS}, got {depth!r}")
    scale = float(data.get("depth_scale", 1.0))
    if not (np.isfinite(scale) and scale > 0):
        raise DatasetFileError(f"{path}: depth_scale must be a positive number, got {data.get('depth_scale')!r}")
    return FolderMeta(depth=depth, depth_scale=scale, name=str(data.get("name", "")), synth=data.get("synth"))


def read_frames(path: Path) -> dict[str, tuple[str, np.ndarray]]:
    """frames.txt -> {frame: (camera name, cam_to_world (4, 4) float64)}."""
    if not path.is_file():
        raise FileNotFoundError(f"expected the frame list {path}")
    frames: dict[str, tuple[str, np.ndarray]] = {}
    for number, parts in _lines(path):
        where = f"{path}: line {number}"
        if len(parts) != 18:
            raise DatasetFileError(f"{where} has {len(parts)} fields; expected <frame> <camera> and 16 pose numbers")
        try:
            T = np.array([float(x) for x in parts[2:]], np.float64).reshape(4, 4)
        except ValueError as e:
            raise DatasetFileError(f"{where}: frame {parts[0]!r}: bad pose number ({e})") from e
        problem = pose_problem(T)
        if problem:
            raise DatasetFileError(f"{where}: frame {parts[0]!r}: {problem}")
        if parts[0] in frames:
            raise DatasetFileError(f"{where}: frame {parts[0]!r} listed twice")
        frames[parts[0]] = (parts[1], T)
    return frames


def pose_problem(T: np.ndarray, tol: float = 1e-4) -> str | None:
    """What keeps a (4, 4) cam_to_world from being a rigid pose, or None.

    tol bounds |R^T R - I|: loose enough for rotations printed with six decimals, tight
    enough to catch a scale or shear that would silently bend every warp.
    """
    if not np.all(np.isfinite(T)):
        return "pose must be finite (it holds NaN or inf)"
    if not np.allclose(T[3], [0, 0, 0, 1]):
        return f"pose must have last row 0 0 0 1, got {T[3].tolist()}"
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > tol:
        return f"pose rotation is not orthonormal (|R^T R - I| = {err:.3g} > {tol:g})"
    if np.linalg.det(R) < 0:
        return "pose rotation is a reflection (det R < 0), not a rotation"
    return None


class FolderDataset(torch.utils.data.Dataset):
    """Samples of a fova-folder dataset (layout in this module's docstring).

    root: the dataset folder. views: keep only the first `views` frames of each group (None: all).
    Item i is the `Sample` of line i of groups.txt, named by its reference frame.
    """

    def __init__(self, root: str | Path, views: int | None = None) -> None:
        if views is not None and (not isinstance(views, int) or views < 2):
            raise ValueError(f"views: expected None or an int >= 2, got {views!r}")
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"dataset root {self.root} does not exist (expected a folder with dataset.yaml)")
        self.meta = read_meta(self.root)
        self.frames = read_frames(self.root / "frames.txt")
        gpath = self.root / "groups.txt"
        if not gpath.is_file():
            raise FileNotFoundError(f"expected the group list {gpath}")
        self.groups: list[list[str]] = []
        for number, parts in _lines(gpath):
            if len(parts) < 2:
                raise DatasetFileError(f"{gpath}: line {number}: a group needs a reference and at least one source")
            missing = [f for f in parts if f not in self.frames]
            if missing:
                raise DatasetFileError(f"{gpath}: line {number}: frame(s) {missing} are not in frames.txt")
            if views is not None and len(parts) < views:
                raise ValueError(
                    f"views: {views} asked, but {gpath} line {number} has only {len(parts)} frames "
                    "(build 3-view synthetic sets with views=3)"
                )
            self.groups.append(parts if views is None else parts[:views])
        self._cameras: dict[str, Any] = {}

    def __len__(self) -> int:
        return len(self.groups)

    def camera(self, name: str, sample: str = "") -> Any:
        if name not in self._cameras:
            from fova_warp.cameras import load_camera

            path = self.root / "cameras" / f"{name}.yaml"
            if not path.is_file():
                raise DatasetFileError(f"{_what(sample)}missing calibration file {path}")
            try:
                self._cameras[name] = load_camera(path)
            except (ValueError, TypeError, KeyError, yaml.YAMLError) as e:
                raise DatasetFileError(f"{_what(sample)}bad calibration file {path}: {e}") from e
        return self._cameras[name]

    def image_path(self, frame: str) -> Path:
        for ext in IMAGE_EXTENSIONS:
            p = self.root / "images" / f"{frame}{ext}"
            if p.is_file():
                return p
        return self.root / "images" / f"{frame}.png"

    def load_frame(self, frame: str, sample: str) -> tuple[torch.Tensor, torch.Tensor | None, Any, np.ndarray]:
        cam_name, T = self.frames[frame]
        cam = self.camera(cam_name, sample)
        image = read_image(self.image_path(frame), sample)
        if tuple(image.shape[1:]) != (cam.height, cam.width):
            raise DatasetFileError(
                f"{_what(sample)}image {self.image_path(frame)} is {image.shape[2]}x{image.shape[1]} but camera "
                f"{cam_name!r} is {cam.width}x{cam.height}"
            )
        dpath = self.root / "distance" / f"{frame}.npy"
        dist = None
        if dpath.exists():
            arr = load_npy(dpath, sample)
            if arr.shape != (cam.height, cam.width):
                raise DatasetFileError(f"{_what(sample)}{dpath}: expected ({cam.height}, {cam.width}), got {arr.shape}")
            d = torch.from_numpy(np.asarray(arr, np.float32) * np.float32(self.meta.depth_scale))
            d = torch.where(torch.isfinite(d) & (d > 0), d, torch.full_like(d, float("nan")))
            if self.meta.depth == "depth":
                d = depth_to_distance(d, cam)
            dist = d[None]
        return image, dist, cam, T

    def __getitem__(self, index: int) -> Sample:
        group = self.groups[index]
        name = group[0]
        images, dists, cameras, poses = zip(*(self.load_frame(f, name) for f in group), strict=True)
        distances = None
        if any(d is not None for d in dists):  # frames without a map get an all-unknown one
            nan = float("nan")
            distances = torch.stack(
                [torch.full((1, *im.shape[1:]), nan) if d is None else d for im, d in zip(images, dists, strict=True)]
            )
        shapes = {tuple(im.shape) for im in images}
        if len(shapes) > 1:
            raise DatasetFileError(f"sample {name!r}: views have different image sizes {sorted(shapes)}")
        return Sample(
            images=torch.stack(images),
            distances=distances,
            cameras=list(cameras),
            cam_to_world=torch.from_numpy(np.stack(poses)),
            name=name,
        )


def format_pose(T: np.ndarray | torch.Tensor) -> str:
    """(4, 4) pose -> 16 numbers, row-major, with full float64 precision."""
    a = np.asarray(T.detach().cpu() if isinstance(T, torch.Tensor) else T, np.float64).reshape(-1)
    return " ".join(repr(float(x)) for x in a)


def write_meta(
    root: Path, depth: str = "distance", depth_scale: float = 1.0, name: str = "", synth: dict | None = None
) -> None:
    if depth not in DEPTH_KINDS:
        raise ValueError(f"depth: expected one of {DEPTH_KINDS}, got {depth!r}")
    data: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "depth": depth,
        "depth_scale": float(depth_scale),
    }
    if name:
        data["name"] = name
    if synth is not None:
        data["synth"] = synth
    tmp = root / "dataset.yaml.tmp"
    tmp.write_text(yaml.safe_dump(data, sort_keys=False))
    tmp.replace(root / "dataset.yaml")  # atomic: a complete dataset.yaml marks a complete dataset


def write_folder_dataset(
    root: str | Path, samples: Iterable[Sample], camera_names: Sequence[str] | None = None, name: str = ""
) -> Path:
    """Write samples in the folder format (distances as `depth: distance`); returns the root.

    Frames are named `<sample name>_v<k>` and each sample becomes one group. Cameras are
    deduplicated by their calibration; camera_names (optional) names them in order of first use.
    """
    from fova_warp.cameras import save_camera

    root = Path(root)
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "cameras").mkdir(exist_ok=True)
    cams: dict[str, str] = {}  # calibration yaml text -> camera name
    frame_lines, group_lines = [], []
    for s in samples:
        frames = []
        for k in range(s.num_views):
            frame = f"{s.name}_v{k}"
            key = yaml.safe_dump(s.cameras[k].to_dict(), sort_keys=True)
            if key not in cams:
                cname = camera_names[len(cams)] if camera_names and len(cams) < len(camera_names) else f"cam{len(cams)}"
                cams[key] = cname
                save_camera(s.cameras[k], root / "cameras" / f"{cname}.yaml")
            write_image(root / "images" / f"{frame}.png", s.images[k])
            if s.distances is not None:
                (root / "distance").mkdir(exist_ok=True)
                np.save(root / "distance" / f"{frame}.npy", s.distances[k, 0].numpy().astype(np.float32))
            frame_lines.append(f"{frame} {cams[key]} {format_pose(s.cam_to_world[k])}")
            frames.append(frame)
        group_lines.append(" ".join(frames))
    (root / "frames.txt").write_text("\n".join(frame_lines) + "\n")
    (root / "groups.txt").write_text("\n".join(group_lines) + "\n")
    write_meta(root, name=name)
    return root
