"""The authors' release checkpoints: key sets, conversion, and the release's ERP forward against its goldens.

tests/data/release/ holds copies of shared/reference/release-checkpoints/: the two golden vectors
(`golden-erp-{2,3}image.npz`, unchanged) and the four key manifests (gzip of the JSON files,
`gzip -9 -n`). The goldens' weights are not stored: `formula_state_dict` rebuilds them from a
manifest with the reference README's formula, exactly as the goldens were made.
"""

from __future__ import annotations

import functools
import gzip
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from fova_warp.models.config import ModelConfig
from fova_warp.models.fova import FovaDepth
from fova_warp.models.parts import relative_pose
from fova_warp.nets import (
    FACE_AXES,
    RELEASE_FACE_AXES,
    CostRegulariser,
    CubeFaces,
    CubePadMaps,
    MaxPool2d,
    RefinementNet,
    ResidualConvUnit,
    ResNet34,
    UpsampleBilinear2d,
)
from fova_warp.nets.padding import ErpPadding
from fova_warp.release import (
    KEY_SETS,
    convert_state_dict,
    detect_key_set,
    is_release_checkpoint,
    load_release_checkpoint,
    our_key,
    predict_erp,
    release_config,
)
from fova_warp.release_compat import release_erp_cost_volume, release_hypotheses, release_sweep_grid

DATA = Path(__file__).parent / "data" / "release"


@functools.cache
def manifest(name: str) -> dict:
    with gzip.open(DATA / f"manifest-{name}.json.gz", "rt") as f:
        return json.load(f)


@functools.cache
def formula_state_dict(name: str, phi: float = 0.0) -> dict[str, torch.Tensor]:
    """The goldens' weights for a key set's manifest (reference README, "Weight formula"): entry i
    in sorted key order, element k in row-major order, s = sin(0.7 k + 1.3 i + phi) in float64.
    Cached: callers copy before changing it."""
    man = manifest(name)
    out = {}
    for i, key in enumerate(sorted(e["key"] for e in man["entries"])):
        entry = next(e for e in man["entries"] if e["key"] == key)
        shape = entry["shape"]
        n = math.prod(shape)
        s = np.sin(0.7 * np.arange(n, dtype=np.float64) + 1.3 * i + phi)
        last = key.rsplit(".", 1)[-1]
        if last == "num_batches_tracked":
            out[key] = torch.zeros((), dtype=torch.int64)
            continue
        if last == "running_mean":
            v = 0.05 * s
        elif last == "running_var":
            v = 1 + 0.2 * np.abs(s)
        elif len(shape) >= 2:
            g = 0.35 if key.startswith("network.refine_network.") else 0.5
            v = s * math.sqrt(2 / math.prod(shape[1:])) * g
        elif last == "weight":
            v = 1 + 0.1 * s
        else:
            v = 0.05 * s
        out[key] = torch.from_numpy(v.reshape(shape).astype(np.float32))
    return out


# ---------------------------------------------------------------------------------- key sets


@pytest.mark.parametrize("name", sorted(KEY_SETS))
def test_every_release_tensor_maps_exactly_once_with_its_shape(name):
    man = manifest(name)
    keys = [e["key"] for e in man["entries"]]
    key_set = detect_key_set(keys)
    assert key_set.name == name
    model = FovaDepth(release_config(key_set))
    own = model.state_dict()
    mapped = {k: our_key(k, key_set.canonical) for k in keys}
    assert sorted(mapped.values()) == sorted(own)  # a bijection onto our state_dict
    for e in man["entries"]:
        assert list(own[mapped[e["key"]]].shape) == e["shape"], e["key"]
    assert sum(p.numel() for p in model.parameters()) == man["total_parameters"]
    assert sum(t.numel() for t in own.values()) == man["total_state_dict_elements"]
    # the parts only some key sets have
    assert ("features.mix.weight" in own) == (key_set.canonical == "cube")
    assert ("view_weighting.fc1.weight" in own) == key_set.weight_module
    if key_set.canonical == "cube":
        assert mapped["network.feature.mixer.weight"] == "features.mix.weight"
        assert mapped["network.depth_net.cost_reg.conv0.conv.weight"] == "regulariser.conv0.conv.weight"
        assert (
            mapped["network.feature.resnet_layers.1.0.downsample.2.running_var"]
            == "features.backbone.layer2.0.downsample.1.running_var"
        )
    if key_set.weight_module:
        assert mapped["network.depth_net.weight_module.net.4.bias"] == "view_weighting.fc3.bias"


@pytest.mark.parametrize("name", sorted(KEY_SETS))
def test_release_state_dict_loads_and_every_tensor_lands(name):
    state = formula_state_dict(name)
    model = load_release_checkpoint({"state_dict": state, "epoch": 3})
    assert not model.training and model.release.name == name
    own = model.state_dict()
    for key, value in state.items():
        assert torch.equal(own[our_key(key, model.release.canonical)], value), key
    assert (model.config.height, model.config.width) == KEY_SETS[name].size
    if name == "erp-2image":
        assert (load_release_checkpoint(state, height=256, width=512).config.width) == 512


def test_conversion_errors_name_missing_unexpected_and_misshapen_keys():
    state = formula_state_dict("erp-2image")
    model = FovaDepth(release_config(KEY_SETS["erp-2image"]))
    broken = dict(state)
    del broken["network.feature.reduction_convs.1.bias"]
    broken["network.feature.extra.weight"] = torch.zeros(3)
    broken["network.refine_network.network.output_conv.conv3.conv.weight"] = torch.zeros(1, 32, 1, 1)
    with pytest.raises(ValueError) as err:
        convert_state_dict(broken, model, KEY_SETS["erp-2image"])
    text = str(err.value)
    assert "1 missing [features.head2.bias]" in text
    assert "1 unexpected [network.feature.extra.weight]" in text
    assert "1 of the wrong shape [network.refine_network.network.output_conv.conv3.conv.weight [1, 32, 1, 1]" in text
    with pytest.raises(ValueError, match="not a release state_dict"):
        load_release_checkpoint({"model": {}})


def test_is_release_checkpoint_on_files_and_mappings(tmp_path):
    state = formula_state_dict("erp-2image")
    path = tmp_path / "erp_scannet.ckpt"
    torch.save({"state_dict": state, "epoch": 1, "global_step": 10}, path)
    assert is_release_checkpoint(path) and is_release_checkpoint({"state_dict": state})
    assert load_release_checkpoint(path).release.name == "erp-2image"
    ours = tmp_path / "ours.pt"
    torch.save({"format": 1, "model": {"features.head1.bias": torch.zeros(1)}}, ours)
    assert not is_release_checkpoint(ours)
    assert not is_release_checkpoint({"state_dict": {**state, "criterion.x": torch.zeros(1)}})
    assert not is_release_checkpoint(tmp_path / "absent.ckpt")


# ------------------------------------------------------------------------- release modes


def test_release_modes_are_off_by_default_and_leave_our_networks_unchanged():
    x = torch.randn(2, 8, 8, 16)
    pad = ErpPadding()
    torch.manual_seed(1)
    rcu = ResidualConvUnit(8)
    assert rcu.conv2.bias is not None
    want = x + rcu.conv2(F.relu(rcu.conv1(F.relu(x), pad)), pad)
    torch.testing.assert_close(rcu(x, pad), want, rtol=0, atol=0)
    pool = MaxPool2d()
    torch.testing.assert_close(pool(x, pad), F.max_pool2d(torch.cat([x[..., -1:], x, x[..., :1]], -1), 3, 2, (1, 0)))
    up = UpsampleBilinear2d()
    full = F.interpolate(torch.cat([x[..., -1:], x, x[..., :1]], -1), scale_factor=2.0, mode="bilinear")
    torch.testing.assert_close(up(x, pad), full[..., 2:-2])
    assert CostRegulariser().seam_padding and type(RefinementNet().out_conv3) is torch.nn.Conv2d
    assert ResNet34().maxpool.seam and CubePadMaps().face_axes == FACE_AXES
    default = FovaDepth(ModelConfig(height=64, width=128, num_hypotheses=8))
    assert torch.all(default.hypotheses[1:] > default.hypotheses[:-1])  # increasing, ours
    assert sum(p.numel() for p in FovaDepth(ModelConfig()).parameters()) == 37_296_379


def test_release_modes_compute_the_release_functions():
    x = torch.randn(2, 8, 8, 16)
    pad = ErpPadding()
    rcu = ResidualConvUnit(8, release=True)
    assert rcu.conv2.bias is None
    want = F.relu(x) + rcu.conv2(F.relu(rcu.conv1(F.relu(x), pad)), pad)  # the skip adds relu(x)
    torch.testing.assert_close(rcu(x, pad), want, rtol=0, atol=0)
    torch.testing.assert_close(MaxPool2d(seam=False)(x, pad), F.max_pool2d(x, 3, 2, 1))
    torch.testing.assert_close(
        UpsampleBilinear2d(seam=False)(x, pad), F.interpolate(x, scale_factor=2.0, mode="bilinear")
    )


def test_release_hypotheses_run_far_to_near_with_the_truncated_pi():
    d = release_hypotheses(0.1, 1000.0, 48)
    assert torch.all(d[1:] < d[:-1])
    h = 3.14159 / 2
    x = np.linspace(math.atan((1 / h) / 1000) / h, math.atan((1 / h) / 0.1) / h, 48)
    np.testing.assert_allclose(d.numpy(), (1 / h) / np.tan(h * x), rtol=1e-6)


# -------------------------------------------------------------------------------- goldens


def golden(name: str) -> dict[str, np.ndarray]:
    with np.load(DATA / f"golden-{name}.npz") as z:
        return {k: z[k] for k in z.files}


def max_abs_close(ours: torch.Tensor, ref: np.ndarray, rel_of_max: float = 1e-3, atol: float | None = None) -> None:
    err = (ours.detach().double() - torch.from_numpy(ref).double()).abs().max().item()
    bound = atol if atol is not None else rel_of_max * float(np.abs(ref).max())
    assert err <= bound, f"max |ours - ref| = {err:.3g} > {bound:.3g}"


def elementwise_rel_close(ours: torch.Tensor, ref: np.ndarray, rtol: float = 1e-3) -> None:
    ref_t = torch.from_numpy(ref).double()
    rel = ((ours.detach().double() - ref_t).abs() / ref_t.abs()).max().item()
    assert rel <= rtol, f"max relative error {rel:.3g} > {rtol}"


@pytest.mark.parametrize("name,key_set", [("erp-2image", "erp-2image"), ("erp-3image", "erp-3image")])
def test_release_forward_reproduces_the_golden_outputs_and_intermediates(name, key_set):
    g = golden(name)
    model = load_release_checkpoint(formula_state_dict(key_set), height=128, width=256)
    captured: dict[str, torch.Tensor] = {}

    def keep(label):
        def hook(module, args, output):
            captured[label + "_in"] = args[0]
            captured[label] = output

        return hook

    model.features.register_forward_hook(keep("features"))
    model.regulariser.register_forward_hook(keep("regulariser"))
    model.refinement.register_forward_hook(keep("refinement"))
    if model.view_weighting is not None:
        model.view_weighting.register_forward_hook(keep("weighting"))
    images = torch.from_numpy(g["input_image"])
    with torch.no_grad():
        out = predict_erp(model, images, torch.from_numpy(g["input_to_world"]))

    np.testing.assert_allclose(model.hypotheses.numpy(), g["depth_hypotheses"][0], rtol=1e-6)
    np.testing.assert_allclose(out["baseline"].numpy(), g["baseline_distance"], rtol=1e-6)
    max_abs_close(images, g["canon_image"], atol=1e-5)
    max_abs_close(captured["features"].reshape(g["features"].shape), g["features"])
    src_from_ref = relative_pose(torch.from_numpy(g["canon_to_world"]))
    grid = release_sweep_grid(src_from_ref, model.hypotheses, 32, 64)
    max_abs_close(grid, g["sweep_grid"], atol=1e-4)
    mid = int(g["sweep_mid_index"])
    feats = torch.from_numpy(g["features"])
    samples = torch.stack(
        [F.grid_sample(feats[:, 1 + k], grid[:, k, mid], align_corners=False) for k in range(grid.shape[1])], 1
    )
    max_abs_close(samples, g["sweep_src_samples_mid"].reshape(samples.shape))
    max_abs_close(captured["regulariser_in"], g["cost_volume_combined"])
    if "view_weights" in g:
        volume = captured["weighting_in"]  # (B, V, G, D, h, w)
        vw = model.view_weighting
        scores = vw.scores(volume.reshape(-1, volume.shape[2], volume[0, 0, 0].numel()))
        weights = torch.softmax(scores.reshape(*volume.shape[:2], 1, *volume.shape[3:]), dim=1)
        max_abs_close(weights, g["view_weights"], atol=1e-4)
    max_abs_close(captured["regulariser"], g["cost_reg_output"])
    max_abs_close(torch.softmax(captured["regulariser"], dim=2), g["prob_volume"], atol=1e-4)
    elementwise_rel_close(out["coarse"], g["pred_distance"])
    max_abs_close(captured["refinement_in"][:, :1], g["refine_input_initial_inv_distance"])
    max_abs_close(captured["refinement"], g["refine_residual"])
    elementwise_rel_close(out["refined"], g["pred_refined_distance"])
    assert out["coarse"].shape == (1, 1, 32, 64) and out["refined"].shape == (1, 1, 128, 256)


def test_release_sweep_and_our_warp_sweep_agree_away_from_the_seam_and_poles():
    """The release's zero-padded grid_sample sweep and our Warp sweep sample the same points:
    they agree wherever the release's bilinear taps all fall inside the map."""
    from fova_warp import build_cost_volume

    g = golden("erp-3image")
    feats = torch.from_numpy(g["features"])
    src_from_ref = relative_pose(torch.from_numpy(g["canon_to_world"]))
    d = release_hypotheses(0.1, 1000.0, 48)
    ours, _ = build_cost_volume(feats[:, 0], feats[:, 1:], src_from_ref.float(), d, per_view=True)
    release, _ = release_erp_cost_volume(feats[:, 0], feats[:, 1:], src_from_ref, d, per_view=True)
    grid = release_sweep_grid(src_from_ref, d, 32, 64)  # (B, V, D, h, w, 2)
    inside = (grid[..., 0].abs() < 1 - 1 / 64) & (grid[..., 1].abs() < 1 - 1 / 32)
    inside = inside[:, :, None].expand_as(ours)
    assert inside.float().mean() > 0.8
    max_abs_close(ours[inside], release[inside].numpy(), rel_of_max=1e-4)
    assert (ours - release).abs().max() > 1e-2  # and they differ at the seam and the poles


def test_formula_reproduces_the_readme_check_values():
    state = formula_state_dict("erp-2image")
    np.testing.assert_allclose(
        state["network.depth_net.cost_reg.conv0.bn.running_var"][:4].numpy(),
        [1.1375532, 1.1987382, 1.1664535, 1.055883],
    )
    np.testing.assert_allclose(
        state["network.feature.resnet_conv1.conv.weight"].flatten()[:4].numpy(),
        [0.03539819, 0.05693356, 0.05169219, 0.02213917],
        rtol=1e-6,
    )
    three = formula_state_dict("erp-3image")
    np.testing.assert_allclose(
        three["network.depth_net.weight_module.net.0.weight"].flatten()[:4].numpy(),
        [0.05421359, 0.19868681, 0.24971451, 0.18329757],
        rtol=1e-6,
    )


# ---------------------------------------------------------------------------------- cube


def test_release_face_orientation_is_ours_upside_down():
    """The release's faces (nvTorchCam, OpenGL table): face f's pixel at (column x, row y) in
    (-1, 1)^2 looks along +X (1, -y, -x), -X (-1, -y, x), +Y (x, 1, y), -Y (x, -1, -y),
    +Z (x, -y, 1), -Z (-x, -y, -1). Ours, with RELEASE_FACE_AXES, give the same rays."""
    release = {
        0: lambda x, y: (1, -y, -x),
        1: lambda x, y: (-1, -y, x),
        2: lambda x, y: (x, 1, y),
        3: lambda x, y: (x, -1, -y),
        4: lambda x, y: (x, -y, 1),
        5: lambda x, y: (-x, -y, -1),
    }
    for f, ray in release.items():
        ax, ay, az = (np.array(r) for r in RELEASE_FACE_AXES[f])
        ox, oy, oz = (np.array(r) for r in FACE_AXES[f])
        for x, y in ((0.3, -0.7), (-0.5, 0.2)):
            np.testing.assert_array_equal(x * ax + y * ay + az, ray(x, y))
            np.testing.assert_array_equal(x * ox - y * oy + oz, ray(x, y))  # our row -y


@pytest.mark.parametrize("w,p", [(8, 1), (8, 3), (32, 1), (4, 3)])
def test_release_orientation_padding_is_the_mirror_of_ours(w, p):
    """Exact for power-of-two faces; at other widths a ring texel whose ray lies on a texel
    boundary of its source face may round to either side (a tie, as in any nearest lookup)."""
    x = torch.randn(2, 6, 3, w, w)
    present = torch.ones(2, 6, dtype=torch.bool)
    ours = CubeFaces(present, CubePadMaps()).pad(x.flatten(0, 1), p)[0]
    theirs = CubeFaces(present, CubePadMaps(face_axes=RELEASE_FACE_AXES)).pad(x.flip(-2).flatten(0, 1), p)[0]
    torch.testing.assert_close(theirs, ours.flip(-2), rtol=0, atol=0)


def test_release_cube_model_runs_on_our_cube_layout():
    """No cube golden exists (the release's cube forward needs CUDA and nvdiffrast): this checks
    that a converted cube model runs on our layout, culls, and that its orientation is not moot."""
    model = load_release_checkpoint(formula_state_dict("cube-3image"), height=32, width=32)
    assert model.pad_maps.face_axes == RELEASE_FACE_AXES
    images = torch.rand(1, 3, 6, 3, 32, 32)
    valid = torch.ones(1, 3, 6, 32, 32, dtype=torch.bool)
    valid[:, :, 5] = False  # a culled back face
    pose = torch.eye(4).repeat(1, 3, 1, 1)
    pose[0, 1, 0, 3], pose[0, 2, 2, 3] = 1.0, -0.8
    model.refinement = None  # the refinement's share of the orientation is the regulariser's
    with torch.no_grad():
        out = model(images, valid, pose)
        flipped = model(images.flip(-2), valid.flip(-2), pose)
    assert out["coarse"].shape == (1, 6, 1, 8, 8)
    assert torch.isfinite(out["coarse"][:, :5]).all() and torch.isnan(out["coarse"][:, 5]).all()
    assert not torch.allclose(out["coarse"][:, :5], flipped["coarse"][:, :5].flip(-2))  # orientation matters


def test_release_mode_survives_our_checkpoint_format():
    from fova_warp.models import load_model

    model = FovaDepth(ModelConfig(height=64, width=128, num_hypotheses=16, release_compat=True))
    again = load_model(model.checkpoint_state())
    assert again.config.release_compat and torch.equal(again.hypotheses, model.hypotheses)
    assert again.hypotheses[0] > again.hypotheses[-1]  # the release's order, far to near
    assert again.refinement.refinenet1.rcu.release and not again.regulariser.seam_padding
    with pytest.raises(ValueError, match="release_compat"):
        ModelConfig(release_compat=True, architecture="cascade")
