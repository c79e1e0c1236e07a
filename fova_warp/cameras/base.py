"""The camera protocol shared by every image camera, and the launch of the Warp dispatch.

A camera holds its intrinsics as a float64 numpy row of normalised parameters
(`kernels.cameras` documents the layout per model); `project`/`unproject` run the real Warp
kernels on the input's device and dtype. Subclasses only validate their arguments, build the
row and say how to rebuild themselves at another size.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import torch
import warp as wp

from fova_warp._warp import launch_stream, launch_tensors, wp_device
from fova_warp.checks import check_last_axis as check_tensor  # noqa: F401 (cameras import it from here)
from fova_warp.kernels import cameras as K

_FLOAT_DTYPES = (torch.float32, torch.float64)
_VEC = {torch.float32: (wp.vec2f, wp.vec3f), torch.float64: (wp.vec2d, wp.vec3d)}


# --------------------------------------------------------------------------- argument checks


def check_finite(name: str, value: Any) -> float:
    """`value` as a float; ValueError naming `name` unless it is a finite real number."""
    # float() would take True as 1.0 and "500" as 500.0: a calibration's `fx: true` is a mistake
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return x


def check_finite_all(**values: Any) -> tuple[float, ...]:
    """check_finite on each keyword argument, in order."""
    return tuple(check_finite(name, v) for name, v in values.items())


def check_positive(name: str, value: Any) -> float:
    x = check_finite(name, value)
    if x <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return x


def check_size(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def check_max_angle(value: Any) -> float:
    """Optional cap on the angle from the optical axis (radians); None means no cap."""
    if value is None:
        return math.pi
    x = check_positive("max_angle", value)
    if x > math.pi:
        raise ValueError(f"max_angle must be in (0, pi], got {value!r}")
    return x


def check_keys(model: str, data: dict[str, Any], required, optional) -> dict[str, Any]:
    """`data` less its "model" key; ValueError on a missing or unknown key, listing the valid ones."""
    keys = {k: v for k, v in data.items() if k != "model"}
    valid = [*required, *optional]
    unknown = sorted(set(keys) - set(valid), key=str)
    if unknown:
        raise ValueError(f"unknown key(s) {unknown} for model {model!r}; valid keys: {valid}")
    missing = [k for k in required if k not in keys]
    if missing:
        raise ValueError(f"missing key(s) {missing} for model {model!r}; valid keys: {valid}")
    return keys


def pixel_centres(n: int, dtype: torch.dtype, device: Any) -> torch.Tensor:
    """(n,) normalised centres -1 + 1/n ... 1 - 1/n (grid_sample, align_corners=False)."""
    return (2.0 * torch.arange(n, dtype=torch.float64) + 1.0).div(n).sub(1.0).to(dtype=dtype, device=device)


# --------------------------------------------------------------------------- Warp launches


def _launch_camera(kernel, model_id: int, prm: torch.Tensor, points_per_camera: int, x: torch.Tensor, vectors: list):
    """Launch a camera kernel over the N rows of x with `vectors` (tensors of x's dtype, each with
    the length of its Warp vectors, 2 or 3, or 0 for scalars) between the arguments every camera
    kernel starts and ends with -> (valid (N,) bool, Newton iterations (N,) int32)."""
    n = x.shape[0]
    valid = torch.empty(n, dtype=torch.bool, device=x.device)
    iterations = torch.empty(n, dtype=torch.int32, device=x.device)
    if n:
        typed = [(t, _VEC[x.dtype][length - 2]) if length else t for t, length in vectors]
        inputs = [model_id, prm, points_per_camera, *typed, valid, iterations]
        launch_tensors(kernel, n, inputs, wp_device(x), launch_stream(x))
    return valid, iterations


def launch_project(model_id: int, prm: torch.Tensor, points: torch.Tensor, points_per_camera: int):
    """points (N, 3) contiguous, prm (B, NUM_PARAMS) same dtype/device, N = B * points_per_camera.

    -> (pixels (N, 2), distance (N,), valid (N,) bool, Newton iterations (N,) int32).
    """
    n = points.shape[0]
    pixels = torch.empty(n, 2, dtype=points.dtype, device=points.device)
    distance = torch.empty(n, dtype=points.dtype, device=points.device)
    vectors = [(points, 3), (pixels, 2), (distance, 0)]  # (distance, 0): a scalar per row
    valid, iterations = _launch_camera(K.project_kernel, model_id, prm, points_per_camera, points, vectors)
    return pixels, distance, valid, iterations


def launch_unproject(model_id: int, prm: torch.Tensor, pixels: torch.Tensor, points_per_camera: int):
    """pixels (N, 2) contiguous -> (dirs (N, 3), valid (N,), Newton iterations (N,) int32)."""
    dirs = torch.empty(pixels.shape[0], 3, dtype=pixels.dtype, device=pixels.device)
    vectors = [(pixels, 2), (dirs, 3)]
    valid, iterations = _launch_camera(K.unproject_kernel, model_id, prm, points_per_camera, pixels, vectors)
    return dirs, valid, iterations


# --------------------------------------------------------------------------- the protocol


class Camera:
    """Base of the image cameras in the kernel dispatch.

    Subclasses set `name` (the calibration file's `model:`), `model_id`, `fields` (constructor
    arguments that `to_dict` writes, besides width and height), implement `_row()` and
    `resized()`. Intrinsics are normalised, so `resized` keeps the same rays per pixel.
    """

    name: ClassVar[str]
    model_id: ClassVar[int]
    fields: ClassVar[tuple[str, ...]] = ()
    optional: ClassVar[dict[str, Any]] = {}

    def __init__(self, width: int, height: int) -> None:
        self.width = check_size("width", width)
        self.height = check_size("height", height)

    # --- what a subclass provides
    def _row(self) -> np.ndarray:
        raise NotImplementedError

    def resized(self, width: int, height: int) -> Camera:
        raise NotImplementedError

    # --- shared behaviour
    def params(self, dtype: torch.dtype = torch.float32, device: Any = "cpu") -> torch.Tensor:
        """(NUM_PARAMS,) normalised parameters for the kernels, in `dtype` on `device`."""
        return torch.as_tensor(self._row(), dtype=dtype, device=device)

    def project(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """points (..., 3) float32/float64 -> (pixels (..., 2) normalised, distance (...), valid (...) bool).

        Invalid points (outside the field of view, or not finite) have NaN pixels. Runs the
        Warp kernel on the input's device in its dtype; no gradient flows through it.
        """
        check_tensor("points", points, 3)
        flat = points.detach().reshape(-1, 3).contiguous()
        prm = self.params(points.dtype, points.device).reshape(1, -1)
        pix, dist, valid, _ = launch_project(self.model_id, prm, flat, max(flat.shape[0], 1))
        lead = points.shape[:-1]
        return pix.reshape(*lead, 2), dist.reshape(lead), valid.reshape(lead)

    def unproject(self, pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """pixels (..., 2) normalised float32/float64 -> (unit directions (..., 3), valid (...) bool).

        Invalid pixels (outside the field of view, or not finite) have NaN directions; no
        gradient flows through it.
        """
        check_tensor("pixels", pixels, 2)
        flat = pixels.detach().reshape(-1, 2).contiguous()
        prm = self.params(pixels.dtype, pixels.device).reshape(1, -1)
        dirs, valid, _ = launch_unproject(self.model_id, prm, flat, max(flat.shape[0], 1))
        lead = pixels.shape[:-1]
        return dirs.reshape(*lead, 3), valid.reshape(lead)

    def pixel_grid(self, dtype: torch.dtype = torch.float32, device: Any = "cpu") -> torch.Tensor:
        """(H, W, 2) normalised pixel centres (u along columns, v along rows)."""
        v, u = torch.meshgrid(
            pixel_centres(self.height, dtype, device), pixel_centres(self.width, dtype, device), indexing="ij"
        )
        return torch.stack([u, v], dim=-1)

    def to_dict(self) -> dict[str, Any]:
        """The calibration-file mapping: {"model": name, "width", "height", *fields}."""
        out: dict[str, Any] = {"model": self.name, "width": self.width, "height": self.height}
        for key in self.fields:
            value = getattr(self, key)
            if value is None and key in self.optional:
                continue
            out[key] = [float(x) for x in value] if isinstance(value, (tuple, list)) else value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Camera:
        """Inverse of `to_dict`; ValueError naming a missing or unknown key (listing the valid ones)."""
        required = [k for k in ("width", "height", *cls.fields) if k not in cls.optional]
        return cls(**check_keys(cls.name, data, required, tuple(cls.optional)))

    def __repr__(self) -> str:
        items = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items() if k != "model")
        return f"{type(self).__name__}({items})"


# --------------------------------------------------------------------------- pixel <-> normalised


def norm_focal(f: float, size: int) -> float:
    return 2.0 * f / size


def norm_centre(c: float, size: int) -> float:
    """OpenCV pixel coordinate (top-left centre 0) -> normalised."""
    return (2.0 * c + 1.0) / size - 1.0


def pixel_focal(fn: float, size: int) -> float:
    return fn * size / 2.0


def pixel_centre(cn: float, size: int) -> float:
    return ((cn + 1.0) * size - 1.0) / 2.0


class AffineCamera(Camera):
    """A camera whose last step is pixel = (fx x + cx, fy y + cy); stores fx..cy normalised."""

    def __init__(self, fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> None:
        super().__init__(width, height)
        check_positive("fx", fx)
        check_positive("fy", fy)
        check_finite("cx", cx)
        check_finite("cy", cy)
        self._k = (
            norm_focal(float(fx), self.width),
            norm_focal(float(fy), self.height),
            norm_centre(float(cx), self.width),
            norm_centre(float(cy), self.height),
        )

    def _pixel_intrinsics(self, width: int, height: int) -> dict[str, float]:
        """fx, fy, cx, cy in pixels (OpenCV's convention) of this normalised camera at width x height."""
        fxn, fyn, cxn, cyn = self._k
        return {
            "fx": pixel_focal(fxn, width),
            "fy": pixel_focal(fyn, height),
            "cx": pixel_centre(cxn, width),
            "cy": pixel_centre(cyn, height),
        }

    # read back from the normalised row, which is what the kernels see and `resized` keeps
    fx = property(lambda self: self._pixel_intrinsics(self.width, self.height)["fx"], doc="Focal length in x (pixels).")
    fy = property(lambda self: self._pixel_intrinsics(self.width, self.height)["fy"], doc="Focal length in y (pixels).")
    cx = property(lambda self: self._pixel_intrinsics(self.width, self.height)["cx"], doc="Principal point column.")
    cy = property(lambda self: self._pixel_intrinsics(self.width, self.height)["cy"], doc="Principal point row.")

    def _scaled_intrinsics(self, width: int, height: int) -> dict[str, float]:
        """Pixel intrinsics of the same normalised camera at another size."""
        width, height = check_size("width", width), check_size("height", height)
        return {**self._pixel_intrinsics(width, height), "width": width, "height": height}

    def resized(self, width: int, height: int) -> AffineCamera:
        kwargs = {k: getattr(self, k) for k in self.fields}
        kwargs.update(self._scaled_intrinsics(width, height))
        return type(self)(**kwargs)

    def _affine_row(self) -> np.ndarray:
        row = np.zeros(K.NUM_PARAMS)
        row[:4] = self._k
        return row


# --------------------------------------------------------------------------- field-of-view bounds

UNBOUNDED = 1e30  # stands for "no bound" in a parameter row (finite in float32 too)
# Bound on the undistorted image-plane radius of the radial-tangential models (89.4 degrees for
# a pinhole): the polynomials are never calibrated out there, and the undistortion's bracket
# must be finite.
RADIUS_CAP = 100.0


def smallest_positive_root(coeffs: list[float]) -> float:
    """Smallest real root > 0 of sum coeffs[k] x^k (ascending), or inf if there is none."""
    c = np.trim_zeros(np.asarray(coeffs, dtype=np.float64), "b")
    if len(c) < 2:
        return math.inf
    roots = np.polynomial.polynomial.polyroots(c)
    real = roots.real[(np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots.real))) & (roots.real > 0)]
    return float(real.min()) if real.size else math.inf


def radial_fold(k: list[float]) -> float:
    """Radius where r (1 + k[0] r^2 + k[1] r^4 + ...) stops increasing (inf if never)."""
    s = smallest_positive_root([1.0] + [(2 * i + 3) * ki for i, ki in enumerate(k)])  # in s = r^2
    return math.sqrt(s)


def radtan_fold(k1: float, k2: float, k3: float, p1: float, p2: float, r_cap: float) -> float:
    """Radius (<= r_cap) where OpenCV's radial-tangential map first folds in some direction.

    The map is one-to-one while its Jacobian determinant stays positive; with p1 = p2 = 0 this
    is `radial_fold`. Found on a grid of 256 directions x 4000 radii, then bisected.
    """
    if p1 == 0.0 and p2 == 0.0:
        return min(radial_fold([k1, k2, k3]), r_cap)
    phi = np.linspace(0.0, 2.0 * np.pi, 256, endpoint=False)

    def det(r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        x, y = r * np.cos(phi), r * np.sin(phi)
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        g = 2 * (k1 + r2 * (2 * k2 + 3 * r2 * k3))
        jxx = radial + g * x * x + 2 * p1 * y + 6 * p2 * x
        jxy = g * x * y + 2 * p1 * x + 2 * p2 * y
        jyy = radial + g * y * y + 6 * p1 * y + 2 * p2 * x
        return jxx * jyy - jxy * jxy

    r = np.linspace(0.0, r_cap, 4001)
    bad = det(r[None, :], phi[:, None]) <= 0
    rows = bad.any(axis=1)
    if not rows.any():
        return r_cap
    first = bad[rows].argmax(axis=1)
    lo, hi, phi = r[first - 1], r[first], phi[rows]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        folded = det(mid, phi) <= 0
        lo, hi = np.where(folded, lo, mid), np.where(folded, mid, hi)
    return float(lo.min())
