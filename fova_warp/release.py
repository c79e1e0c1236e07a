"""The authors' released checkpoints (NVlabs/fova-depth) in fova_warp: key sets, conversion into a
`FovaDepth` in the release's configuration (`ModelConfig(release_compat=True)`), and the release's
eval-mode ERP forward. docs/release-checkpoints.md says which file is which and what is verified.
"""

from __future__ import annotations

import pickle
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from fova_warp.models.config import ModelConfig
from fova_warp.models.fova import FovaDepth

PREFIX = "network."
MARKER = PREFIX + "feature.resnet_conv1.conv.weight"  # present in every release key set


@dataclass(frozen=True)
class ReleaseKeySet:
    """One of the release's four state_dict layouts and the setup its checkpoints were trained in."""

    name: str
    """"erp-2image", "erp-3image", "cube-2image" or "cube-3image" (the manifests' names)."""
    canonical: str
    """"erp" or "cube"."""
    weight_module: bool
    """Holds the learned view weighting (`greater_than_two_images=True`)."""
    size: tuple[int, int]
    """Canonical (height, width) of its checkpoints; for the cube (face, face)."""
    normalize_baseline: bool
    """Translations (and so distances) in units of the view 0-view 1 baseline (the ScanNet models)."""
    checkpoints: tuple[str, ...]
    """Release files with this key set."""


KEY_SETS = {
    k.name: k
    for k in (
        ReleaseKeySet("erp-2image", "erp", False, (384, 1024), True, ("erp_scannet.ckpt",)),
        ReleaseKeySet("erp-3image", "erp", True, (512, 1536), False, ("erp_ddad_2image.ckpt", "erp_ddad_3image.ckpt")),
        ReleaseKeySet("cube-2image", "cube", False, (256, 256), True, ("cube_scannet.ckpt",)),
        ReleaseKeySet(
            "cube-3image", "cube", True, (384, 384), False, ("cube_ddad_2image.ckpt", "cube_ddad_3image.ckpt")
        ),
    )
}

# Release key (without "network.") -> ours, tried in order. `{ds}` is the downsample BN's index
# (1 in ERP, 2 in the cube, where index 1 is a parameterless selector); `{w}` the cost
# regulariser's wrapper depth (".conv.conv." in ERP, ".conv." in the cube).
_BN = r"(weight|bias|running_mean|running_var|num_batches_tracked)"
_RULES = (
    (r"feature\.resnet_conv1\.conv\.weight", r"features.backbone.conv1.weight"),
    (r"feature\.resnet_bn1\." + _BN, r"features.backbone.bn1.\1"),
    (r"feature\.resnet_layers\.(\d)\.", r"features.backbone.layer{L}."),
    (r"feature\.reduction_convs\.(\d)\.(weight|bias)", r"features.head{H}.\2"),
    (r"feature\.mixer\.(weight|bias)", r"features.mix.\1"),
    (r"depth_net\.cost_reg\.(conv\d+){w}weight", r"regulariser.\1.conv.weight"),
    (r"depth_net\.cost_reg\.prob{w}(weight|bias)", r"regulariser.prob.\1"),
    (r"depth_net\.cost_reg\.(conv\d+)\.bn\." + _BN, r"regulariser.\1.bn.\2"),
    (r"depth_net\.weight_module\.net\.(\d)\.(weight|bias)", r"view_weighting.fc{F}.\2"),
    (r"refine_network\.network\.pretrained\.resnet_conv1\.conv\.weight", r"refinement.encoder.conv1.weight"),
    (r"refine_network\.network\.pretrained\.resnet_bn1\." + _BN, r"refinement.encoder.bn1.\1"),
    (r"refine_network\.network\.pretrained\.(layer\d)\.", r"refinement.encoder.\1."),
    (r"refine_network\.network\.(layer\d_rn)\.conv\.weight", r"refinement.\1.weight"),
    (r"refine_network\.network\.(refinenet\d)\.resConfUnit\.(conv\d)\.conv\.(weight|bias)", r"refinement.\1.rcu.\2.\3"),
    (r"refine_network\.network\.output_conv\.conv(\d)\.conv\.(weight|bias)", r"refinement.out_conv\1.\2"),
)
_BLOCK = (  # the rest of a ResNet key below its layer: .<block>.<part>
    (r"(\d+)\.(conv\d)\.conv\.weight", r"\1.\2.weight"),
    (r"(\d+)\.(bn\d)\." + _BN, r"\1.\2.\3"),
    (r"(\d+)\.downsample\.0\.conv\.weight", r"\1.downsample.0.weight"),
    (r"(\d+)\.downsample\.{ds}\." + _BN, r"\1.downsample.1.\2"),
)


def detect_key_set(keys: Mapping[str, Any] | list[str]) -> ReleaseKeySet:
    """Which release key set `keys` (with the "network." prefix) is; ValueError if none."""
    keys = set(keys)
    if MARKER not in keys:
        raise ValueError(f"not a release state_dict: no {MARKER!r} among its {len(keys)} keys")
    cube = PREFIX + "feature.mixer.weight" in keys or PREFIX + "depth_net.cost_reg.conv0.conv.weight" in keys
    three = PREFIX + "depth_net.weight_module.net.0.weight" in keys
    return KEY_SETS[f"{'cube' if cube else 'erp'}-{'3image' if three else '2image'}"]


def our_key(release_key: str, canonical: str) -> str | None:
    """Our state_dict key for a release key (with or without "network."), None if it has none."""
    key = release_key.removeprefix(PREFIX)
    ds, w = ("2", r"\.conv\.") if canonical == "cube" else ("1", r"\.conv\.conv\.")
    for pattern, repl in _RULES:
        m = re.fullmatch(pattern.replace("{w}", w) + ("(.*)" if pattern.endswith("\\.") else ""), key)
        if m is None:
            continue
        if pattern.endswith(r"\."):  # a ResNet layer: map the block part
            layer = int(m.group(1)) + 1 if "resnet_layers" in pattern else None
            head = m.expand(repl.replace("{L}", str(layer)) if layer else repl)
            for bpat, brepl in _BLOCK:
                bm = re.fullmatch(bpat.replace("{ds}", ds), m.group(m.lastindex))
                if bm is not None:
                    return head + bm.expand(brepl)
            return None
        out = m.expand(repl)
        if "{H}" in out:
            out = out.replace("{H}", str(int(m.group(1)) + 1))
        if "{F}" in out:
            index = int(m.group(1))
            if index not in (0, 2, 4):
                return None
            out = out.replace("{F}", str(index // 2 + 1))
        return out
    return None


def release_config(key_set: ReleaseKeySet, height: int | None = None, width: int | None = None) -> ModelConfig:
    """Our `ModelConfig` of a release key set: its canonical size unless given, 48 hypotheses in
    [0.1, 1000], 8 groups, refinement at 0.01, feature mixing for the cube, release modes on."""
    h, w = key_set.size
    h, w = height or h, width or w
    return ModelConfig(
        canonical=key_set.canonical,  # type: ignore[arg-type]
        height=h,
        width=w,
        num_hypotheses=48,
        d_min=0.1,
        d_max=1000.0,
        groups=8,
        feature_mixing=key_set.canonical == "cube",
        refine_scale=0.01,
        view_weighting="auto" if key_set.weight_module else "mean",
        release_compat=True,
    )


def _read(source: str | Path | Mapping[str, Any], mmap: bool = False) -> Mapping[str, Any]:
    """The release's state_dict from a .ckpt path, a loaded checkpoint dict or a state_dict."""
    if isinstance(source, (str, Path)):
        try:
            source = torch.load(Path(source), map_location="cpu", weights_only=True, mmap=mmap)
        except pickle.UnpicklingError as err:
            raise ValueError(
                f"{source}: torch.load(weights_only=True) refused it ({err}); save its 'state_dict' "
                "entry alone with torch.save and load that file"
            ) from err
    if not isinstance(source, Mapping):
        raise TypeError(f"source must be a path or a mapping, got {type(source).__name__}")
    if "state_dict" in source and isinstance(source["state_dict"], Mapping):
        source = source["state_dict"]
    return source


def read_release_state_dict(source: str | Path | Mapping[str, Any]) -> Mapping[str, Any]:
    """The release's state_dict (keys "network.*") of a .ckpt path, its loaded dict or itself."""
    return _read(source)


def is_release_checkpoint(path_or_mapping: str | Path | Mapping[str, Any]) -> bool:
    """Whether this is a release checkpoint: a Lightning dict whose "state_dict" keys all start with
    "network." and include the release's feature stem (or such a state_dict itself)."""
    try:
        state = _read(path_or_mapping, mmap=True)
    except (ValueError, TypeError, OSError, RuntimeError):
        return False
    keys = list(state)
    return bool(keys) and MARKER in state and all(isinstance(k, str) and k.startswith(PREFIX) for k in keys)


def _show(keys: list[str], n: int = 5) -> str:
    return ", ".join(keys[:n]) + (", ..." if len(keys) > n else "")


def convert_state_dict(state: Mapping[str, Any], model: FovaDepth, key_set: ReleaseKeySet) -> dict[str, Any]:
    """The release's tensors under our keys, checked against `model`: every tensor mapped exactly
    once with its shape. ValueError naming the keys (a few) and the counts otherwise."""
    own = model.state_dict()
    out: dict[str, Any] = {}
    unexpected, mismatched, seen = [], [], set()
    for key, value in state.items():
        ours = our_key(key, key_set.canonical)
        if ours is None or ours not in own or ours in seen:
            unexpected.append(key)
            continue
        seen.add(ours)
        if not isinstance(value, torch.Tensor) or tuple(value.shape) != tuple(own[ours].shape):
            got = list(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
            mismatched.append(f"{key} {got} (ours {list(own[ours].shape)})")
        else:
            out[ours] = value
    missing = [k for k in own if k not in seen]
    if unexpected or mismatched or missing:
        raise ValueError(
            f"release state_dict ({key_set.name}, {len(state)} tensors) does not match our model: "
            f"{len(missing)} missing [{_show(missing)}], {len(unexpected)} unexpected "
            f"[{_show(unexpected)}], {len(mismatched)} of the wrong shape [{_show(mismatched, 3)}]"
        )
    return out


def load_release_checkpoint(
    source: str | Path | Mapping[str, Any], *, height: int | None = None, width: int | None = None
) -> FovaDepth:
    """A release checkpoint as our `FovaDepth`, in eval mode, computing the release's function.

    source: a release .ckpt path (read with `torch.load(weights_only=True)`), its loaded dict, or
        its `state_dict` (keys "network.*").
    height, width: canonical size; default the size its checkpoints were trained at
        (`KEY_SETS[...].size`). For the cube, the face width (height == width).
    The key set (`model.release`, a `ReleaseKeySet`) decides the configuration; see
    `release_config`. Every tensor must map exactly once: missing, unexpected and misshapen
    tensors raise ValueError naming them.
    """
    state = _read(source)
    key_set = detect_key_set(list(state))
    model = FovaDepth(release_config(key_set, height, width))
    model.load_state_dict(convert_state_dict(state, model, key_set))
    model.release = key_set
    return model.eval()


def predict_erp(
    model: FovaDepth, images: torch.Tensor, to_world: torch.Tensor, *, normalize_baseline: bool | None = None
) -> dict[str, torch.Tensor]:
    """The release's eval-mode forward on ERP views, in its frame and units.

    images: `(B, M, 3, H, W)` full ERPs in [0, 1] (no mean/std normalisation), view 0 the
        reference; resampled bilinearly to the model's canonical size if they differ.
    to_world: `(B, M, 4, 4)` camera-to-world poses (OpenCV axes). As in the release's eval mode
        the canonical frame of each view is its own camera frame (no rotation).
    normalize_baseline: divide translations by ||t1 - t0|| (None: as the checkpoint was trained,
        `model.release.normalize_baseline`).
    Returns coarse `(B, 1, h/4, w/4)` and refined `(B, 1, h, w)` distances at the canonical size
    (h, w), in baseline units when normalised (multiply by `baseline`), and baseline `(B,)`.
    """
    if not isinstance(model, FovaDepth) or model.is_cube:
        raise TypeError("model must be an ERP FovaDepth (load_release_checkpoint of an erp_*.ckpt)")
    if not isinstance(images, torch.Tensor) or images.dim() != 5 or images.shape[2] != 3:
        raise ValueError(f"images must be a (B, M, 3, H, W) tensor, got {getattr(images, 'shape', images)}")
    b, m = images.shape[:2]
    if not isinstance(to_world, torch.Tensor) or tuple(to_world.shape) != (b, m, 4, 4):
        raise ValueError(f"to_world must be ({b}, {m}, 4, 4), got {getattr(to_world, 'shape', to_world)}")
    if normalize_baseline is None:
        key_set = getattr(model, "release", None)
        if key_set is None:
            raise ValueError("normalize_baseline must be given for a model not loaded by load_release_checkpoint")
        normalize_baseline = key_set.normalize_baseline
    h, w = model.config.height, model.config.width
    if images.shape[-2:] != (h, w):
        images = torch.nn.functional.interpolate(
            images.flatten(0, 1), size=(h, w), mode="bilinear", align_corners=False
        ).reshape(b, m, 3, h, w)
    pose = to_world.float()
    baseline = torch.ones(b, dtype=pose.dtype, device=pose.device)
    if normalize_baseline:
        baseline = torch.linalg.vector_norm(pose[:, 1, :3, 3] - pose[:, 0, :3, 3], dim=-1).clamp(min=1e-6)
        pose = pose.clone()
        pose[:, :, :3, 3] = pose[:, :, :3, 3] / baseline[:, None, None]
    valid = torch.ones(b, m, h, w, dtype=torch.bool, device=images.device)
    out = model(images, valid, pose)
    return {"coarse": out["coarse"], "refined": out["refined"], "baseline": baseline}
