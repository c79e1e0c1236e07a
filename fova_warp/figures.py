"""Pictures of predictions: colourised distance, error maps, ERP and cube-cross panels.

Distances are drawn in inverse distance with the turbo colour map (near = red, far = blue, NaN
black); errors as AbsRel on [0, 0.5] with inferno. Panels carry a label strip so a figure reads
without a caption.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from fova_warp.cameras import Cube, Equirect
from fova_warp.ops.warping import warp_image

# Cube-cross cells (row, column) of faces +X, -X, +Y, -Y, +Z, -Z: left, front, right, back in
# the middle row, up above front and down below it. Faces are upright views, so none is flipped.
CROSS_CELLS = ((1, 2), (1, 0), (2, 1), (0, 1), (1, 1), (1, 3))


def cube_cross(cube: np.ndarray, background: float = 1.0) -> np.ndarray:
    """(6, C, W, W) cube -> (C, 3W, 4W) unfolded cross (faces as in CROSS_CELLS)."""
    _, c, w, _ = cube.shape
    out = np.full((c, 3 * w, 4 * w), background, dtype=cube.dtype)
    for face, (r, col) in enumerate(CROSS_CELLS):
        out[:, r * w : (r + 1) * w, col * w : (col + 1) * w] = cube[face]
    return out


def to_bgr(image: torch.Tensor | np.ndarray) -> np.ndarray:
    """`(3, H, W)` RGB in [0, 1] (NaN black) -> `(H, W, 3)` uint8 BGR."""
    img = image.detach().cpu().float().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
    img = np.nan_to_num(img, nan=0.0).clip(0.0, 1.0).transpose(1, 2, 0)[..., ::-1]
    return np.ascontiguousarray((img * 255.0 + 0.5).astype(np.uint8))


def colorize_distance(distance: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """`(H, W)` distances -> `(H, W, 3)` uint8 BGR, colour by inverse distance between `lo` and `hi`."""
    d = np.asarray(distance, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    if not ok.any():
        return np.zeros((*d.shape, 3), np.uint8)
    lo = float(np.percentile(d[ok], 2)) if lo is None else lo
    hi = float(np.percentile(d[ok], 98)) if hi is None else hi
    inv = np.where(ok, 1.0 / np.maximum(d, 1e-6), 0.0)
    t = (inv - 1.0 / hi) / max(1.0 / lo - 1.0 / hi, 1e-12)
    img = cv2.applyColorMap((np.clip(t, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~ok] = 0
    return img


def colorize_error(pred: np.ndarray, gt: np.ndarray, vmax: float = 0.5) -> np.ndarray:
    """AbsRel per pixel on [0, vmax] -> `(H, W, 3)` uint8 BGR; pixels without both values black."""
    ok = np.isfinite(pred) & np.isfinite(gt) & (gt > 0)
    err = np.where(ok, np.abs(pred - gt) / np.where(ok, gt, 1.0), 0.0)
    img = cv2.applyColorMap((np.clip(err / vmax, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
    img[~ok] = 0
    return img


def canonical_picture(canon: np.ndarray) -> np.ndarray:
    """A canonical single-channel map, ERP `(1, H, W)` or cube `(6, 1, W, W)`, -> a 2D picture (cube as a cross)."""
    return _picture(canon)[0]


def _labelled(img: np.ndarray, label: str) -> np.ndarray:
    strip = np.full((18, img.shape[1], 3), 255, np.uint8)
    cv2.putText(strip, label, (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([strip, img])


def panel_row(panels: list[tuple[str, np.ndarray]], height: int = 192) -> np.ndarray:
    """Label each BGR picture, scale to a common height, and place them side by side."""
    out = []
    for label, img in panels:
        scale = height / img.shape[0]
        resized = cv2.resize(img, (max(1, round(img.shape[1] * scale)), height), interpolation=cv2.INTER_NEAREST)
        out.append(_labelled(resized, label))
        out.append(np.full((height + 18, 4, 3), 255, np.uint8))
    return np.hstack(out[:-1])


def _to_layout(x: torch.Tensor, src: Equirect | Cube, dst: Equirect | Cube) -> np.ndarray:
    """A canonical `(1, C, ...)` map in `src`'s layout -> numpy in `dst`'s layout (nearest, no rotation)."""
    if type(src) is type(dst):
        return x[0].detach().cpu().float().numpy()
    warped, _ = warp_image(x.detach().float().cpu(), src, dst, mode="nearest")
    return warped[0].numpy()


def write_sample_figures(fig: dict, folder: Path, stem: str) -> list[Path]:
    """Reference-camera, ERP and cube-cross figures of one evaluated sample; returns the PNG paths."""
    folder.mkdir(parents=True, exist_ok=True)
    batch, canon, out, camera = fig["batch"], fig["canon"], fig["out"], fig["camera"]
    gt = batch.distances[0, 0, 0].numpy()
    pred = fig["refined"][0, 0].numpy()
    lo, hi = (float(np.nanpercentile(gt, q)) for q in (2, 98)) if np.isfinite(gt).any() else (None, None)
    paths = []
    row = panel_row(
        [
            ("reference image", to_bgr(batch.images[0, 0])),
            ("prediction", colorize_distance(pred, lo, hi)),
            ("ground truth", colorize_distance(gt, lo, hi)),
            ("AbsRel error [0, 0.5]", colorize_error(pred, gt)),
        ]
    )
    paths.append(folder / f"{stem}_camera.png")
    cv2.imwrite(str(paths[-1]), row)
    baseline = float(canon.baseline[0])
    if isinstance(camera, Cube):
        layouts = {"erp": Equirect(4 * camera.width, 2 * camera.width), "cube": camera}
    else:
        layouts = {"erp": camera, "cube": Cube(camera.height // 2)}
    for name, layout in layouts.items():
        image = _to_layout(canon.images[:1, 0].float(), camera, layout)
        p = _to_layout(out["refined"][:1].float() * baseline, camera, layout)
        panels = [
            ("canonical image", to_bgr(_picture(image))),
            ("canonical prediction", colorize_distance(_picture(p)[0], lo, hi)),
        ]
        if canon.gt is not None:
            g = _to_layout(canon.gt[:1].float() * baseline, camera, layout)
            panels.append(("canonical ground truth", colorize_distance(_picture(g)[0], lo, hi)))
        paths.append(folder / f"{stem}_{name}.png")
        cv2.imwrite(str(paths[-1]), panel_row(panels))
    return paths


def _picture(x: np.ndarray) -> np.ndarray:
    """ERP `(C, H, W)` or cube `(6, C, W, W)` -> `(C, H', W')` (cube as a cross)."""
    return x if x.ndim == 3 else cube_cross(x, background=np.nan)


def write_learning_curve(curve: dict, path: Path, size: tuple[int, int] = (360, 640)) -> Path:
    """A training run's learning curve as a PNG: the training loss (blue, left axis) and the
    held-out AbsRel (orange, right axis) against the step.

    curve: `{"loss": [[step, value], ...], "heldout": [[step, value], ...], "heldout_set": spec}`.
    """
    h, w = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 60, w - 60, 30, h - 45
    loss = np.asarray(curve.get("loss") or np.empty((0, 2)), dtype=np.float64).reshape(-1, 2)
    held = np.asarray(curve.get("heldout") or np.empty((0, 2)), dtype=np.float64).reshape(-1, 2)
    held = held[np.isfinite(held[:, 1])]
    last = max([1.0, *loss[:, 0], *held[:, 0]])
    font, grey = cv2.FONT_HERSHEY_SIMPLEX, (90, 90, 90)
    cv2.rectangle(img, (left, top), (right, bottom), grey, 1)
    for k in range(5):  # step ticks
        x = left + (right - left) * k // 4
        cv2.putText(img, f"{last * k / 4:.0f}", (x - 12, bottom + 18), font, 0.4, grey, 1, cv2.LINE_AA)
    cv2.putText(img, "step", ((left + right) // 2 - 14, h - 8), font, 0.45, grey, 1, cv2.LINE_AA)

    def draw(points: np.ndarray, colour: tuple[int, int, int], axis_x: int, label: str) -> None:
        if points.size == 0:
            return
        hi = float(points[:, 1].max()) * 1.05 or 1.0
        xs = left + points[:, 0] / last * (right - left)
        ys = bottom - points[:, 1] / hi * (bottom - top)
        pts = np.stack([xs, ys], 1).round().astype(np.int32)
        cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        for x, y in pts if len(pts) < 40 else ():
            cv2.circle(img, (int(x), int(y)), 3, colour, -1, cv2.LINE_AA)
        for k in range(3):
            y = bottom - (bottom - top) * k // 2
            cv2.putText(img, f"{hi * k / 2:.2f}", (axis_x, y + 4), font, 0.4, colour, 1, cv2.LINE_AA)
        width = cv2.getTextSize(label, font, 0.45, 1)[0][0]
        x = axis_x if axis_x < w // 2 else w - 8 - width
        cv2.putText(img, label, (x, 18), font, 0.45, colour, 1, cv2.LINE_AA)

    draw(loss, (180, 100, 30), 8, "training loss")
    draw(held, (0, 120, 255), right + 6, f"held-out AbsRel ({curve.get('heldout_set', 'test')})")
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), img)
    return path


def learning_curve_table(curve: dict) -> str:
    """The held-out points of a learning curve, with the training loss nearest each, as Markdown."""
    loss = curve.get("loss") or []
    lines = [f"| step | training loss | held-out AbsRel ({curve.get('heldout_set', 'test')}) |", "|---|---|---|"]
    for step, value in curve.get("heldout") or []:
        near = min(loss, key=lambda p: abs(p[0] - step))[1] if loss else float("nan")
        lines.append(f"| {int(step)} | {near:.3f} | {value:.3f} |")
    return "\n".join(lines)
