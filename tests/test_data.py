"""Sample/Batch, the folder format, synthetic datasets and the synth CLI."""

from __future__ import annotations

import math
import os

import cv2
import numpy as np
import pytest
import torch
import yaml

from fova_warp.cameras import Equirect, Pinhole, load_camera
from fova_warp.data import Batch, Sample, collate_samples, depth_to_distance
from fova_warp.data.folder import DatasetFileError, FolderDataset, image_truncation, write_folder_dataset
from fova_warp.data.prerender import build_preset
from fova_warp.data.presets import PRESETS, get_preset
from fova_warp.data.synth import main
from fova_warp.data.synthetic import SyntheticDataset
from fova_warp.data.textures import fractal_noise, make_texture, mip_chain


def random_sample(rng, name="s0", views=2, h=6, w=8, with_distance=True) -> Sample:
    cams = [Pinhole(7.0 + k, 7.5, 3.5, 2.5, w, h) for k in range(views)]
    T = np.tile(np.eye(4), (views, 1, 1))
    T[:, :3, 3] = rng.normal(size=(views, 3))
    d = torch.from_numpy(rng.uniform(0.5, 5.0, (views, 1, h, w)).astype(np.float32)) if with_distance else None
    if d is not None:
        d[0, 0, 0, 0] = float("nan")
    return Sample(
        images=torch.from_numpy(rng.uniform(0, 1, (views, 3, h, w)).astype(np.float32)),
        distances=d,
        cameras=cams,
        cam_to_world=torch.from_numpy(T),
        name=name,
    )


# ------------------------------------------------------------------ Sample and Batch


def test_collate_stacks_views_and_indexes_cameras_view_then_batch(rng):
    a, b = random_sample(rng, "a"), random_sample(rng, "b", with_distance=False)
    batch = collate_samples([a, b])
    assert isinstance(batch, Batch)
    assert batch.images.shape == (2, 2, 3, 6, 8) and batch.cam_to_world.shape == (2, 2, 4, 4)
    assert batch.cam_to_world.dtype == torch.float64 and batch.names == ["a", "b"]
    assert batch.cameras[1][0] is a.cameras[1] and batch.cameras[0][1] is b.cameras[0]
    assert torch.isnan(batch.distances[1]).all() and torch.isnan(batch.distances[0, 0, 0, 0, 0])
    assert collate_samples([b, b]).distances is None


def test_sample_and_collate_reject_bad_input(rng):
    s = random_sample(rng)
    with pytest.raises(ValueError, match="images"):
        Sample(s.images[0], s.distances, s.cameras, s.cam_to_world, "x")
    with pytest.raises(ValueError, match="distances"):
        Sample(s.images, s.distances[:, :, :3], s.cameras, s.cam_to_world, "x")
    with pytest.raises(TypeError, match="cam_to_world"):
        Sample(s.images, s.distances, s.cameras, s.cam_to_world.float(), "x")
    with pytest.raises(ValueError, match=r"cameras\[1\]"):
        Sample(s.images, s.distances, [s.cameras[0], Pinhole(1, 1, 0, 0, 9, 9)], s.cam_to_world, "x")
    with pytest.raises(ValueError, match="image sizes"):
        collate_samples([s, random_sample(rng, h=7)])


def test_depth_to_distance_scales_by_the_ray_norm_and_masks_zeros():
    cam = Pinhole(4.0, 5.0, 1.5, 1.0, 4, 3)
    depth = torch.full((3, 4), 2.0)
    depth[0, 0] = 0.0
    dist = depth_to_distance(depth, cam)
    u, v = np.meshgrid(np.arange(4), np.arange(3))
    ref = 2.0 * np.sqrt(((u - 1.5) / 4.0) ** 2 + ((v - 1.0) / 5.0) ** 2 + 1.0)
    ref[0, 0] = np.nan
    np.testing.assert_allclose(dist.numpy(), ref, rtol=1e-6)


# ------------------------------------------------------------------ folder format


def test_folder_round_trip(tmp_path, rng):
    samples = [random_sample(rng, f"s{i}", views=3 - i % 2) for i in range(3)]
    samples[2] = random_sample(rng, "s2", views=3, with_distance=False)
    write_folder_dataset(tmp_path, samples)
    ds = FolderDataset(tmp_path)
    assert len(ds) == 3
    for s, r in zip(samples, (ds[i] for i in range(3)), strict=True):
        assert r.name == f"{s.name}_v0" and r.num_views == s.num_views
        assert (r.images - s.images).abs().max() <= 0.5 / 255 + 1e-6  # 8-bit PNG
        assert torch.equal(r.cam_to_world, s.cam_to_world)  # poses are written at full precision
        assert [c.to_dict() for c in r.cameras] == [c.to_dict() for c in s.cameras]
        if s.distances is None:
            assert r.distances is None
        else:
            assert torch.equal(r.distances.isnan(), s.distances.isnan())
            assert torch.equal(r.distances.nan_to_num(), s.distances.nan_to_num())
    assert FolderDataset(tmp_path, views=2)[0].num_views == 2
    with pytest.raises(ValueError, match="only 2 frames"):
        FolderDataset(tmp_path, views=3)


def test_folder_converts_depth_kind_and_scale(tmp_path, rng):
    s = random_sample(rng, views=2)
    write_folder_dataset(tmp_path, [s])
    cam = s.cameras[0]
    depth_mm = (rng.uniform(500, 4000, (6, 8))).astype(np.float32)
    depth_mm[1, 1] = 0.0
    np.save(tmp_path / "distance" / "s0_v0.npy", depth_mm)
    meta = yaml.safe_load((tmp_path / "dataset.yaml").read_text())
    meta.update(depth="depth", depth_scale=0.001)
    (tmp_path / "dataset.yaml").write_text(yaml.safe_dump(meta))
    got = FolderDataset(tmp_path)[0].distances[0, 0]
    ref = depth_to_distance(torch.from_numpy(depth_mm * np.float32(0.001)), cam)
    assert torch.isnan(got[1, 1]) and torch.allclose(got.nan_to_num(), ref.nan_to_num(), rtol=1e-6)


def test_folder_errors_name_the_file_and_the_sample(tmp_path, rng):
    with pytest.raises(FileNotFoundError, match="dataset.yaml"):
        FolderDataset(tmp_path)
    write_folder_dataset(tmp_path, [random_sample(rng, "a"), random_sample(rng, "b")])
    os.remove(tmp_path / "images" / "b_v1.png")
    ds = FolderDataset(tmp_path)
    ds[0]
    with pytest.raises(DatasetFileError, match=r"sample 'b_v0'.*b_v1\.png"):
        ds[1]
    (tmp_path / "distance" / "a_v0.npy").write_bytes(b"not numpy")
    with pytest.raises(DatasetFileError, match=r"sample 'a_v0'.*a_v0\.npy"):
        ds[0]
    (tmp_path / "groups.txt").write_text("a_v0 nowhere\n")
    with pytest.raises(DatasetFileError, match="nowhere"):
        FolderDataset(tmp_path)


def test_folder_accepts_rotations_printed_with_six_decimals(tmp_path, rng):
    # the rigidity check must not refuse real captures whose poses were printed rounded
    write_folder_dataset(tmp_path, [random_sample(rng, "a")])
    a, b = rng.normal(size=2)
    c, s = math.cos(a), math.sin(a)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array(
        [[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]]
    )
    pose = " ".join(f"{x:.6f}" for x in np.r_[np.c_[R, [0.1, 0.2, 0.3]].reshape(-1), 0, 0, 0, 1])
    lines = (tmp_path / "frames.txt").read_text().splitlines()
    (tmp_path / "frames.txt").write_text("\n".join(" ".join(line.split()[:2]) + " " + pose for line in lines) + "\n")
    np.testing.assert_allclose(FolderDataset(tmp_path)[0].cam_to_world[0, :3, :3].numpy(), R, atol=1e-6)


# ------------------------------------------------------------------ textures


def test_fractal_noise_tiles_and_has_a_natural_spectrum(rng):
    n = fractal_noise(rng, 128, beta=2.0)
    # periodic: the wrap-around step is no larger than steps inside the tile
    inner = np.abs(np.diff(n, axis=1)).mean()
    assert np.abs(n[:, 0] - n[:, -1]).mean() < 1.5 * inner
    # power falls as 1/f^2 (natural images): fit the log-log slope of the radial spectrum
    p = np.abs(np.fft.fft2(n)) ** 2
    f = np.sqrt(np.fft.fftfreq(128)[:, None] ** 2 + np.fft.fftfreq(128)[None] ** 2) * 128
    band = (f > 2) & (f < 40)
    slope = np.polyfit(np.log(f[band]), np.log(p[band]), 1)[0]
    assert -2.3 < slope < -1.7


def test_every_texture_kind_is_valid_albedo_and_mip_chain_is_box_filtered(rng):
    from fova_warp.data.textures import TEXTURE_KINDS

    for kind in TEXTURE_KINDS:
        tex, scale = make_texture(kind, rng, 32)
        assert tex.shape == (32, 32, 3) and tex.dtype == np.float32 and scale > 0
        assert tex.min() >= 0 and tex.max() <= 1 and tex.std() > 0.005, kind
    chain = mip_chain(tex)
    assert chain.shape == (32 * 32 + 16 * 16 + 8 * 8 + 16 + 4 + 1, 3)
    np.testing.assert_allclose(chain[-1], tex.reshape(-1, 3).mean(0), rtol=1e-5)


# ------------------------------------------------------------------ synthetic datasets


def test_presets_match_the_brief():
    for name in (
        "indoor-pinhole-train",
        "erp-test",
        "fisheye-test",
        "outdoor-pinhole-train",
        "outdoor-erp-test",
        "outdoor-fisheye-test",
    ):
        assert name in PRESETS
    train = PRESETS["indoor-pinhole-train"]
    assert train.camera == "pinhole" and train.fov == (50.0, 90.0) and train.baseline == (0.1, 1.0)
    assert PRESETS["erp-test"].max_separation == 2.0 and PRESETS["fisheye-test"].step == 1.0
    with pytest.raises(ValueError, match="valid presets"):
        get_preset("nope")
    with pytest.raises(ValueError, match="valid fields"):
        get_preset("erp-test", colour="red")


def test_synthetic_dataset_is_deterministic_and_seeded():
    a = SyntheticDataset("indoor-pinhole-train", num=3, width=32, height=24)
    b = SyntheticDataset("indoor-pinhole-train", num=3, width=32, height=24)
    c = SyntheticDataset("indoor-pinhole-train", num=3, width=32, height=24, seed=1)
    sa, sb, sc = a[2], b[2], c[2]
    assert torch.equal(sa.images, sb.images) and torch.equal(sa.cam_to_world, sb.cam_to_world)
    assert torch.equal(sa.distances.isnan(), sb.distances.isnan())
    assert not torch.equal(sa.images, sc.images)
    # item i does not depend on what was rendered before it
    assert torch.equal(SyntheticDataset("indoor-pinhole-train", num=3, width=32, height=24)[2].images, sa.images)
    assert sa.images.shape == (2, 3, 24, 32) and torch.isfinite(sa.distances).all()  # closed rooms


@pytest.mark.parametrize("preset", ["indoor-pinhole-train", "erp-test", "fisheye-test", "outdoor-fisheye-test"])
def test_rigs_follow_the_preset(preset):
    cfg = PRESETS[preset]
    ds = SyntheticDataset(
        preset,
        num=2,
        views=3,
        width=32 if cfg.camera != "erp" else 32,
        height=24 if cfg.camera == "pinhole" else (16 if cfg.camera == "erp" else 32),
    )
    s = ds[0]
    c = s.cam_to_world[:, :3, 3]
    base = (c[1:] - c[0]).norm(dim=-1)
    R = s.cam_to_world[:, :3, :3]
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(3, 3, 3), atol=1e-9)
    if cfg.rig == "pair":
        assert ((base >= 0.1 - 1e-9) & (base <= 1.0 + 1e-9)).all()
        fov = 2 * math.degrees(math.atan(s.cameras[0].width / 2 / s.cameras[0].fx))
        assert 50.0 - 1e-6 <= fov <= 90.0 + 1e-6
    elif cfg.rig == "erp-pairs":
        assert (base <= 2.0 + 0.2).all() and isinstance(s.cameras[0], Equirect)
        assert torch.allclose(R[:, :, 1], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))  # upright
    else:  # ~1 m forward, third view ~1 m back, roughly opposite
        assert ((base > 0.7) & (base < 1.3)).all()
        v1, v2 = c[1] - c[0], c[2] - c[0]
        assert float(v1 @ v2) < -0.8 * float(v1.norm() * v2.norm())
        if cfg.look == "side":  # KITTI-360's fisheyes look sideways, perpendicular to the motion
            assert abs(float(R[0, :, 2] @ v1 / v1.norm())) < 0.5


def test_synth_cli_writes_folder_and_contact_sheet_and_resumes(tmp_path, capsys):
    out = tmp_path / "erp"
    args = ["--preset", "erp-test", "--out", str(out), "--num", "3", "--size", "32x16", "--quiet"]
    # an interrupted build: group 1 cannot be written (a directory squats on one of its files)
    (out / "images" / "g00001_v1.png").mkdir(parents=True)
    with pytest.raises(OSError, match="g00001_v1"):
        main(args)
    assert not (out / "dataset.yaml").exists()
    done = (out / "images" / "g00000_v0.png").stat().st_mtime_ns
    (out / "images" / "g00001_v1.png").rmdir()
    assert main(args) == 0  # resumes: group 0 is not rendered again
    assert (out / "images" / "g00000_v0.png").stat().st_mtime_ns == done
    assert (out / "contact_sheet.png").is_file() and not (out / ".parts").exists()
    assert "erp-test: 3 groups" in capsys.readouterr().out
    ds = FolderDataset(out)
    assert len(ds) == 3 and ds[0].images.shape == (2, 3, 16, 32)
    assert load_camera(out / "cameras" / "g00000.yaml").to_dict() == Equirect(32, 16).to_dict()
    # identical to rendering in one go
    fresh = SyntheticDataset("erp-test", num=3, width=32, height=16)[1]
    assert torch.equal(ds[1].cam_to_world, fresh.cam_to_world)
    assert (ds[1].images - fresh.images).abs().max() <= 0.5 / 255 + 1e-6
    # complete: reused as is
    stamp = (out / "dataset.yaml").stat().st_mtime_ns
    assert build_preset("erp-test", out, num=3, width=32, height=16, progress=False) == out
    assert (out / "dataset.yaml").stat().st_mtime_ns == stamp
    # other settings on a complete folder: refused unless forced
    with pytest.raises(FileExistsError, match="force"):
        build_preset("erp-test", out, num=2, width=32, height=16, progress=False)
    assert (
        len(FolderDataset(build_preset("erp-test", out, num=2, width=32, height=16, force=True, progress=False))) == 2
    )


def test_synth_force_rebuilds_a_folder_it_built_and_says_what_it_removes(tmp_path, capsys):
    out = tmp_path / "erp"
    args = ["--preset", "erp-test", "--out", str(out), "--size", "16x8", "--quiet"]
    assert main([*args, "--num", "2"]) == 0
    assert main([*args, "--num", "1", "--force"]) == 0
    said = capsys.readouterr().out
    assert f"removing the earlier build in {out}" in said and "images/ (4 files)" in said
    assert len(FolderDataset(out)) == 1
    assert sorted(p.name for p in (out / "images").iterdir()) == ["g00000_v0.png", "g00000_v1.png"]
    # the build's own files only: a user's file beside them stops --force before anything is removed
    (out / "notes.txt").write_text("mine")
    before = sorted(p for p in out.rglob("*"))
    assert main([*args, "--num", "2", "--force"]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert sorted(p for p in out.rglob("*")) == before and (out / "notes.txt").read_text() == "mine"


@pytest.mark.parametrize(
    ("ext", "params", "depth"),
    [
        (".jpg", [], np.uint8),
        (".jpg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1], np.uint8),
        (".jpg", [cv2.IMWRITE_JPEG_RST_INTERVAL, 1], np.uint8),
        (".png", [], np.uint8),
        (".png", [], np.uint16),
    ],
    ids=["jpeg", "jpeg-progressive", "jpeg-restart-markers", "png", "png-16bit"],
)
def test_image_truncation_catches_every_cut_and_passes_whole_files(rng, ext, params, depth):
    img = (rng.random((24, 40, 3)) * np.iinfo(depth).max).astype(depth)
    data = cv2.imencode(ext, img, params)[1].tobytes()
    assert image_truncation(data) is None
    assert image_truncation(data + b"bytes some cameras append") is None
    missed = [n for n in range(8, len(data)) if image_truncation(data[:n]) is None]
    assert not missed, f"cuts to {missed[:5]} bytes not caught"
