"""From a batch of camera images to the model's canonical inputs, and back.

Owns the steps between `fova_warp.data` and `FovaDepth`: baseline normalisation, extrinsic
rotation augmentation (ERA), the warp of every view (and the reference ground truth) into the
canonical ERP or cube, and the warp of canonical predictions back to the reference camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fova_warp.cameras import Cube, Equirect
from fova_warp.data.sample import Batch
from fova_warp.ops.sweep import normalise_baseline
from fova_warp.ops.warping import era_rotations, warp_from_canonical, warp_to_canonical


@dataclass
class CanonicalBatch:
    """Model inputs in the canonical representation (ERP shapes; cube adds a face axis of 6).

    images `(B, V, 3, H, W)` / `(B, V, 6, 3, W, W)`, NaN where no source pixel; valid
    `(B, V, H, W)` / `(B, V, 6, W, W)`; canon_to_world `(B, V, 4, 4)` float32 after baseline
    normalisation; gt `(B, 1, H, W)` / `(B, 6, 1, W, W)` reference distance (baseline units,
    NaN unknown) or None; baseline `(B,)` metres per unit.
    """

    images: torch.Tensor
    valid: torch.Tensor
    canon_to_world: torch.Tensor
    gt: torch.Tensor | None
    baseline: torch.Tensor


def canonical_camera(canonical: str, height: int, width: int) -> Equirect | Cube:
    """The canonical camera of a model: ERP `height x width`, or a cube of face `width`."""
    if canonical == "erp":
        return Equirect(width, height)
    if canonical == "cube":
        return Cube(width)
    raise ValueError(f"canonical must be 'erp' or 'cube', got {canonical!r}")


def to_canonical(
    batch: Batch,
    camera: Equirect | Cube,
    *,
    era: bool,
    era_shared: bool = False,
    generator: torch.Generator | None = None,
    normalise: bool = True,
    device: torch.device | str = "cpu",
) -> CanonicalBatch:
    """Warp every view of `batch` into `camera`, with one Haar-random rotation per view if `era`
    (with `era_shared`, one per sample applied to each view relative to its camera: the rig
    turned as a whole).

    Without ERA each canonical frame is aligned with its camera (the release's evaluation mode).
    With `normalise`, translations and distances are divided by the reference-to-first-source
    baseline so that one hypothesis range serves indoor and outdoor scenes.
    """
    device = torch.device(device)
    bsz, nviews = batch.images.shape[:2]
    cam_to_world = batch.cam_to_world.to(device=device, dtype=torch.float64)
    if normalise:
        cam_to_world, baseline = normalise_baseline(cam_to_world)
    else:
        baseline = torch.ones(bsz, dtype=torch.float64, device=device)
    rotations = None
    if era and era_shared:
        turn = era_rotations(bsz, generator=generator, dtype=torch.float64).to(device)
        rotations = cam_to_world[:, :, :3, :3] @ turn[:, None]  # canonical -> world, per view
    elif era:
        rotations = era_rotations(bsz * nviews, generator=generator, dtype=torch.float64)
        rotations = rotations.to(device).reshape(bsz, nviews, 3, 3)
    images, valids, poses = [], [], []
    gt = None
    for v in range(nviews):
        distance = None
        if v == 0 and batch.distances is not None:
            distance = batch.distances[:, 0].to(device) / baseline.to(batch.distances.dtype).view(-1, 1, 1, 1)
        view = warp_to_canonical(
            batch.images[:, v].to(device),
            distance,
            batch.cameras[v],
            cam_to_world[:, v],
            camera,
            None if rotations is None else rotations[:, v],
        )
        images.append(view.image)
        valids.append(view.valid)
        poses.append(view.canon_to_world)
        if v == 0:
            gt = view.distance
    return CanonicalBatch(
        images=torch.stack(images, 1),
        valid=torch.stack(valids, 1),
        canon_to_world=torch.stack(poses, 1).to(torch.float32),
        gt=gt,
        baseline=baseline,
    )


def to_reference_camera(
    prediction: torch.Tensor,
    camera: Equirect | Cube,
    batch: Batch,
    canon: CanonicalBatch,
) -> torch.Tensor:
    """Canonical reference prediction -> the reference camera's pixels, in metres.

    prediction `(B, 1, H, W)` / `(B, 6, 1, W, W)` in baseline units -> `(B, 1, h, w)` at the
    reference camera's full resolution; NaN where the camera sees nothing canonical.
    """
    canon_to_world = canon.canon_to_world[:, 0].to(torch.float64)
    # only the rotation matters for the warp; take the translation of the (normalised) canonical frame
    cam_to_world = batch.cam_to_world[:, 0].to(device=prediction.device, dtype=torch.float64).clone()
    cam_to_world[:, :3, 3] = canon_to_world[:, :3, 3]
    back = warp_from_canonical(prediction, camera, batch.cameras[0], canon_to_world, cam_to_world, "bilinear")
    return back * canon.baseline.to(back.dtype).view(-1, 1, 1, 1)


def canonical_cameras(model: torch.nn.Module) -> tuple[Equirect | Cube, Equirect | Cube]:
    """The canonical camera of `model.config` and its quarter-resolution twin (the coarse output)."""
    cfg = model.config
    return (
        canonical_camera(cfg.canonical, cfg.height, cfg.width),
        canonical_camera(cfg.canonical, cfg.height // 4, cfg.width // 4),
    )


def model_normalises(model: torch.nn.Module) -> bool:
    """Whether `model` was trained on baseline-normalised scenes: a release checkpoint's table
    (`model.release`), else `model.normalise_baseline` (set by `evaluation.load_model_from` from the
    run's `train.normalise_baseline`), else True (the training default)."""
    release = getattr(model, "release", None)
    if release is not None:
        return bool(release.normalize_baseline)
    return bool(getattr(model, "normalise_baseline", True))


def predict_reference(
    model: torch.nn.Module, batch: Batch, *, device: torch.device | str, normalise: bool | None = None
) -> dict:
    """The one inference path of predict, evaluate and the library: `batch`'s views into the
    model's canonical representation (no ERA; normalised as the model was trained unless
    `normalise` says otherwise), the model, and both outputs warped back to the reference camera.

    Returns coarse and refined `(B, 1, h, w)` metres at the reference camera's full resolution
    (NaN unknown; refined is the coarse map where the model has no refinement network), the
    `CanonicalBatch`, the model's raw output dict and the canonical camera.
    """
    camera, coarse_camera = canonical_cameras(model)
    normalise = model_normalises(model) if normalise is None else normalise
    canon = to_canonical(batch, camera, era=False, normalise=normalise, device=device)
    out = model(canon.images, canon.valid, canon.canon_to_world)
    coarse = to_reference_camera(out["coarse"].float(), coarse_camera, batch, canon)
    if out["refined"] is None:  # no refinement network (refine: false, 360mvsnet): coarse is final
        refined = coarse
    else:
        refined = to_reference_camera(out["refined"].float(), camera, batch, canon)
    return {"coarse": coarse, "refined": refined, "canon": canon, "out": out, "camera": camera}


def full_size_prediction(out: dict) -> torch.Tensor:
    """The model's final canonical distance at full canonical resolution.

    `refined` when the model has a refinement network; otherwise (refine: false, the
    360MVSNet-style baseline) the 1/4-resolution `coarse` map, nearest-upsampled by 4.
    """
    if out["refined"] is not None:
        return out["refined"]
    return out["coarse"].repeat_interleave(4, -1).repeat_interleave(4, -2)
