"""Real-dataset loaders against tiny fixtures written in each dataset's exact on-disk layout
(file names, byte layouts, headers); values checked against independent float64 numpy math."""

from __future__ import annotations

import json
import math
import struct

import cv2
import numpy as np
import pytest
import torch

from fova_warp.data.ddad import DDADDataset
from fova_warp.data.folder import DatasetFileError
from fova_warp.data.kitti360 import Kitti360Dataset
from fova_warp.data.matterport360 import TEST_SCENES, Matterport360Dataset
from fova_warp.data.pairs import nominal_context, pairs_within, temporal_groups
from fova_warp.data.scannet import ScanNetDataset

# ------------------------------------------------------------------ independent references


def rot(axis, angle: float) -> np.ndarray:
    """Rodrigues' rotation (float64)."""
    k = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def quat_xyzw(axis, angle: float) -> np.ndarray:
    k = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    return np.r_[k * math.sin(angle / 2), math.cos(angle / 2)]


def ray_norm(K: np.ndarray, h: int, w: int) -> np.ndarray:
    """|K^-1 (u, v, 1)| per pixel: z-depth -> distance factor."""
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.sqrt(((u - K[0, 2]) / K[0, 0]) ** 2 + ((v - K[1, 2]) / K[1, 1]) ** 2 + 1.0)


def write_png(path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))


def smooth_image(rng, h: int, w: int) -> np.ndarray:
    """A low-frequency RGB image (JPEG keeps it within a few levels)."""
    small = rng.integers(40, 215, (3, 4, 3)).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR).round().astype(np.uint8)


# ------------------------------------------------------------------ pair selection


def test_nominal_context_picks_the_frame_closest_to_one_metre(rng):
    pos = np.cumsum(rng.uniform(0.1, 0.6, (30, 1)) * np.array([[0.0, 0.0, 1.0]]), 0) + rng.normal(0, 0.01, (30, 3))
    fwd = nominal_context(pos, 1.0, 5, forward=True)
    bwd = nominal_context(pos, 1.0, 5, forward=False)
    for i in range(30):
        cand = [j for j in range(i + 1, min(30, i + 6))]
        if cand:
            err = [abs(np.linalg.norm(pos[j] - pos[i]) - 1.0) for j in cand]
            assert fwd[i] == cand[int(np.argmin(err))]
        else:
            assert fwd[i] == -1
        cand = [j for j in range(i - 1, max(-1, i - 6), -1)]
        if cand:
            err = [abs(np.linalg.norm(pos[j] - pos[i]) - 1.0) for j in cand]
            assert bwd[i] == cand[int(np.argmin(err))]
    groups = temporal_groups(pos, 3)
    assert all(g[2] < g[0] < g[1] for g in groups) and len(groups) > 20


def test_pairs_within_lists_every_close_pair_once(rng):
    pos = rng.uniform(0, 4, (12, 3))
    pairs = pairs_within(pos, 2.0)
    ref = [[i, j] for i in range(12) for j in range(i + 1, 12) if np.linalg.norm(pos[i] - pos[j]) < 2.0]
    assert pairs == ref
    for i, j, k in pairs_within(pos, 2.0, views=3):
        assert i < j < k and all(np.linalg.norm(pos[a] - pos[b]) < 2 for a, b in ((i, j), (i, k), (j, k)))


# ------------------------------------------------------------------ ScanNet (Normal-Assisted-Stereo layout)


def write_scannet(root, rng, h=48, w=64):
    K = np.array([[57.7, 0, 31.8], [0, 58.1, 23.4], [0, 0, 1.0]])
    scene = root / "train" / "scene0000_00"
    poses = {}
    for k, frame in enumerate(("0010", "0020", "0030")):
        write_png(scene / "color" / f"{frame}.jpg", smooth_image(rng, h, w))
        depth = rng.integers(500, 6000, (h, w)).astype(np.uint16)  # millimetres
        depth[::7, ::5] = 0
        (scene / "depth").mkdir(parents=True, exist_ok=True)
        np.save(scene / "depth" / f"{frame}.npy", depth)
        T = np.eye(4)
        T[:3, :3] = rot([0.2, 1, 0.1], 0.3 * k)
        T[:3, 3] = [0.1 * k, -0.05, 0.3 * k]
        poses[frame] = T
        (scene / "pose").mkdir(parents=True, exist_ok=True)
        np.savetxt(scene / "pose" / f"{frame}.txt", T)
    K4 = np.eye(4)
    K4[:3, :3] = K
    (scene / "intrinsic").mkdir(parents=True)
    np.savetxt(scene / "intrinsic" / "intrinsic_depth.txt", K4)
    (root / "new_orders" / "train").mkdir(parents=True)
    (root / "new_orders" / "train" / "trainnew_orders_v.list").write_text(
        "./scene0000_00/0010.jpg 0020\n./scene0000_00/0030.jpg 0010\n"
    )
    return K, poses


def test_scannet_loads_pairs_converts_mm_depth_to_distance(tmp_path, rng):
    K, poses = write_scannet(tmp_path, rng)
    ds = ScanNetDataset(tmp_path, split="train")
    assert len(ds) == 2
    s = ds[0]
    assert s.name == "scene0000_00/0010" and s.images.shape == (2, 3, 48, 64)
    depth = np.load(tmp_path / "train/scene0000_00/depth/0010.npy").astype(np.float64) / 1000.0
    ref = np.where(depth > 0, depth * ray_norm(K, 48, 64), np.nan)
    got = s.distances[0, 0].numpy()
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    np.testing.assert_allclose(got[~np.isnan(ref)], ref[~np.isnan(ref)], rtol=1e-6)
    np.testing.assert_allclose(s.cam_to_world[1].numpy(), poses["0020"], atol=1e-12)
    cam = s.cameras[0]
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((57.7, 58.1, 31.8, 23.4))
    jpg = cv2.imread(str(tmp_path / "train/scene0000_00/color/0010.jpg"))[..., ::-1] / 255.0
    np.testing.assert_allclose(s.images[0].permute(1, 2, 0).numpy(), jpg, atol=1e-6)
    small = ScanNetDataset(tmp_path, split="train", size=(24, 32))[1]
    assert small.images.shape == (2, 3, 24, 32) and small.cameras[0].fx == pytest.approx(57.7 / 2)


def test_scannet_errors_name_the_file_and_the_expected_layout(tmp_path, rng):
    with pytest.raises(FileNotFoundError, match=r"new_orders/train/trainnew_orders_v\.list"):
        ScanNetDataset(tmp_path)
    write_scannet(tmp_path, rng)
    (tmp_path / "train/scene0000_00/depth/0020.npy").unlink()
    ds = ScanNetDataset(tmp_path)
    with pytest.raises(DatasetFileError, match=r"sample 'scene0000_00/0010'.*depth/0020\.npy"):
        ds[0]
    (tmp_path / "train/scene0000_00/pose/0010.txt").write_text("1 2 3\n")
    with pytest.raises(DatasetFileError, match=r"pose/0010\.txt.*16 numbers"):
        ds[1]
    with pytest.raises(ValueError, match="views"):
        ScanNetDataset(tmp_path, views=3)


# ------------------------------------------------------------------ DDAD (resized export)


def write_ddad(root, rng, n=8, h=76, w=121, layout="npz"):
    """layout: "npz" (arrays values, xy) or "structured" (a .npy with fields values, xy)."""
    scene = root / "000150"
    cams = ["CAMERA_01", "LIDAR"]
    intr = {"fx": 1060.0, "fy": 1058.0, "cx": 964.3, "cy": 606.2, "skew": 0.0, "fov": -1.0}
    (scene / "calibration").mkdir(parents=True)
    (scene / "calibration" / "a1b2.json").write_text(json.dumps({
        "names": cams,
        "intrinsics": [intr, {"fx": 0, "fy": 0, "cx": 0, "cy": 0}],
        "extrinsics": [{"translation": {"x": 0, "y": 0, "z": 0}, "rotation": {"qw": 1, "qx": 0, "qy": 0, "qz": 0}}] * 2,
    }))  # fmt: skip
    data, poses, stems = [], [], []
    for k in range(n):
        stamp = str(1561645824993653 + 100000 * k)
        stems.append(stamp)
        t = np.array([0.02 * k, 0.0, 0.5 * k])  # 0.5 m per frame: the 1 m context is two frames away
        q = quat_xyzw([0, 1, 0], 0.01 * k)
        poses.append((rot([0, 1, 0], 0.01 * k), t))
        pose = {"translation": dict(zip("xyz", t.tolist(), strict=True)),
                "rotation": {"qx": q[0], "qy": q[1], "qz": q[2], "qw": q[3]}}  # fmt: skip
        data.append({"id": {"name": "CAMERA_01", "timestamp": stamp},
                     "datum": {"image": {"filename": f"rgb/CAMERA_01/{stamp}.png", "pose": pose}}})  # fmt: skip
        data.append({"id": {"name": "LIDAR", "timestamp": stamp}, "datum": {"point_cloud": {"filename": "x"}}})
        write_png(scene / "rgb" / "CAMERA_01" / f"{stamp}.jpg", smooth_image(rng, h, w))
        xy = np.array([[100, 200], [964, 606], [965, 607], [1935, 1215]], np.uint16)  # (col, row) at 1936x1216
        values = np.array([12.5, 30.0, 20.0, 7.25], np.float32)
        (scene / "depth" / "CAMERA_01").mkdir(parents=True, exist_ok=True)
        if layout == "npz":
            np.savez(scene / "depth" / "CAMERA_01" / f"{stamp}.npz", values=values, xy=xy)
        else:
            points = np.zeros(len(values), [("values", np.float32), ("xy", np.uint16, (2,))])
            points["values"], points["xy"] = values, xy
            np.save(scene / "depth" / "CAMERA_01" / f"{stamp}.npy", points)
    (scene / "scene_5f3e.json").write_text(json.dumps({"name": "000150", "data": data[::-1]}))  # any order
    return intr, poses, stems


@pytest.mark.parametrize("layout", ["npz", "structured"])
def test_ddad_groups_at_one_metre_and_sparse_lidar_depth(tmp_path, rng, layout):
    intr, poses, stems = write_ddad(tmp_path, rng, layout=layout)
    ds = DDADDataset(tmp_path, split="val", views=3, cameras=("CAMERA_01",))
    assert len(ds) == 6  # frames 1..6 have a frame ahead and one behind within 5
    assert ds.samples[0][1] == [1, 3, 0]  # 1 m ahead; behind, only frame 0 (0.5 m) is there
    s = ds[1]
    assert s.name == f"000150/CAMERA_01/{stems[2]}"
    for k, i in enumerate((2, 4, 0)):
        R, t = poses[i]
        np.testing.assert_allclose(s.cam_to_world[k, :3, :3].numpy(), R, atol=1e-12)
        np.testing.assert_allclose(s.cam_to_world[k, :3, 3].numpy(), t, atol=1e-12)
    sx, sy = 121 / 1936, 76 / 1216
    K = np.array([[1060.0 * sx, 0, (964.3 + 0.5) * sx - 0.5], [0, 1058.0 * sy, (606.2 + 0.5) * sy - 0.5], [0, 0, 1]])
    cam = s.cameras[0]
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    got = s.distances[0, 0].numpy()
    norm = ray_norm(K, 76, 121)
    expect = {}
    for (c, r), z in zip([(100, 200), (964, 606), (965, 607), (1935, 1215)], [12.5, 30.0, 20.0, 7.25], strict=True):
        px = (int(round((c + 0.5) * sx - 0.5)), int(round((r + 0.5) * sy - 0.5)))
        expect[px] = min(expect.get(px, np.inf), z)  # two points share a pixel: the nearer wins
    assert np.isfinite(got).sum() == len(expect) == 3
    for (c, r), z in expect.items():
        assert got[r, c] == pytest.approx(z * norm[r, c], rel=1e-6)
    assert len(DDADDataset(tmp_path, split="test", views=2)) == 7


def test_ddad_errors(tmp_path, rng):
    with pytest.raises(FileNotFoundError, match="000000"):
        DDADDataset(tmp_path, split="train")
    _, _, stems = write_ddad(tmp_path, rng)
    np.savez(tmp_path / "000150" / "depth" / "CAMERA_01" / f"{stems[2]}.npz", values=np.zeros(3))
    ds = DDADDataset(tmp_path, split="val")
    with pytest.raises(DatasetFileError, match=rf"sample '000150/CAMERA_01/{stems[2]}'.*{stems[2]}\.npz"):
        ds[2]
    # the export's pickled dict is refused by name, with what to convert it to
    depth = tmp_path / "000150" / "depth" / "CAMERA_01"
    (depth / f"{stems[3]}.npz").unlink()
    np.save(depth / f"{stems[3]}.npy", {"values": np.zeros(1, np.float32), "xy": np.zeros((1, 2), np.uint16)})
    with pytest.raises(DatasetFileError, match=rf"{stems[3]}\.npy holds Python objects.*never unpickled.*\.npz"):
        DDADDataset(tmp_path, split="val")[3]


# ------------------------------------------------------------------ Matterport360


def write_dpt_bytes(path, depth: np.ndarray, tag: float = 202021.25) -> None:
    path.write_bytes(struct.pack("<f", tag) + struct.pack("<ii", depth.shape[1], depth.shape[0])
                     + depth.astype("<f4").tobytes())  # fmt: skip


def write_matterport(root, rng, h=300, w=600):
    scene = root / TEST_SCENES[3]
    scene.mkdir(parents=True)
    (root / "notatest").mkdir()
    centres = {"a01": [0.0, 0.0, 1.5], "b02": [1.2, 0.5, 1.5], "c03": [5.0, 0.0, 1.5]}
    quats = {"a01": quat_xyzw([0, 0, 1], 0.4), "b02": quat_xyzw([1, 1, 1], 0.2), "c03": quat_xyzw([0, 0, 1], 0)}
    for name, c in centres.items():
        write_png(scene / f"{name}_rgb.png", smooth_image(rng, h, w))
        depth = rng.uniform(0.5, 8.0, (h, w)).astype(np.float32)
        depth[150, 10:20] = 0.0
        write_dpt_bytes(scene / f"{name}_depth.dpt", depth)
        (scene / f"{name}_pose.txt").write_text(" ".join(f"{x:.9f}" for x in [*c, *quats[name]]) + "\n")
    return scene, centres, quats


def test_matterport_pairs_within_2m_blender_axes_and_pole_bands(tmp_path, rng):
    scene, centres, quats = write_matterport(tmp_path, rng)
    ds = Matterport360Dataset(tmp_path)
    assert len(ds) == 1  # a01-b02 is 1.3 m apart; c03 is 5 m from both
    s = ds[0]
    assert s.name == f"{TEST_SCENES[3]}/a01-b02"
    # Blender camera (x right, y up, z back) -> OpenCV (x right, y down, z forward)
    q = quats["b02"]
    axis, angle = q[:3] / np.linalg.norm(q[:3]), 2 * math.acos(q[3])
    Rb = rot(axis, angle)
    np.testing.assert_allclose(s.cam_to_world[1, :3, 0].numpy(), Rb[:, 0], atol=1e-7)
    np.testing.assert_allclose(s.cam_to_world[1, :3, 1].numpy(), -Rb[:, 1], atol=1e-7)
    np.testing.assert_allclose(s.cam_to_world[1, :3, 2].numpy(), -Rb[:, 2], atol=1e-7)
    np.testing.assert_allclose(s.cam_to_world[1, :3, 3].numpy(), centres["b02"], atol=1e-8)
    depth = np.frombuffer((scene / "a01_depth.dpt").read_bytes()[12:], "<f4").reshape(300, 600)
    got = s.distances[0, 0].numpy()
    band = np.zeros(300, bool)
    band[:142] = band[-142:] = True
    assert np.isnan(got[band]).all() and (s.images[0][:, band] == 0).all()
    mid = got[~band]
    ref = np.where(depth[~band] >= 1e-6, depth[~band], np.nan)
    assert np.array_equal(np.isnan(mid), np.isnan(ref)) and np.isnan(got[150, 10:20]).all()
    np.testing.assert_array_equal(mid[~np.isnan(mid)], ref[~np.isnan(ref)])
    # the band is counted on the stored rows, then scales with a resize
    small = Matterport360Dataset(tmp_path, size=(150, 300))[0]
    rows = np.isnan(small.distances[0, 0].numpy()).all(1)
    assert rows[:71].all() and rows[-71:].all() and not rows[71:-71].any()
    assert len(Matterport360Dataset(tmp_path, split="all", max_distance=10.0)) == 3


def test_matterport_dpt_errors_name_file_and_sample(tmp_path, rng):
    with pytest.raises(FileNotFoundError, match=TEST_SCENES[0]):
        Matterport360Dataset(tmp_path)
    scene, _, _ = write_matterport(tmp_path, rng)
    write_dpt_bytes(scene / "a01_depth.dpt", np.ones((300, 600), np.float32), tag=1.0)
    ds = Matterport360Dataset(tmp_path)
    with pytest.raises(DatasetFileError, match=r"sample '.*a01-b02'.*a01_depth\.dpt.*202021\.25"):
        ds[0]
    raw = (scene / "b02_depth.dpt").read_bytes()
    (scene / "a01_depth.dpt").write_bytes(raw[:1000])
    with pytest.raises(DatasetFileError, match=r"corrupt \.dpt file .*a01_depth\.dpt"):
        ds[0]
    (scene / "b02_pose.txt").write_text("0 0 0\n")
    with pytest.raises(DatasetFileError, match=r"b02_pose\.txt"):
        Matterport360Dataset(tmp_path)


# ------------------------------------------------------------------ KITTI-360 fisheye


KITTI_YAML = """%YAML:1.0
---
model_type: MEI
camera_name: image_02
image_width: 64
image_height: 64
mirror_parameters:
   xi: 2.1000000000000000e+00
distortion_parameters:
   k1: 2.0000000000000000e-02
   k2: 1.5000000000000000e+00
   p1: 4.0e-04
   p2: 4.0e-04
projection_parameters:
   gamma1: 6.1000000000000000e+01
   gamma2: 6.0900000000000000e+01
   u0: 3.2300000000000000e+01
   v0: 3.1800000000000000e+01
"""


def write_kitti360(root, rng, n=7, scan_frame=3):
    drive = "2013_05_28_drive_0007_sync"
    (root / "calibration").mkdir(parents=True)
    (root / "calibration" / "image_02.yaml").write_text(KITTI_YAML)
    c2p = {f"image_0{i}": np.eye(4) for i in range(4)}
    c2p["image_00"][:3, :3] = rot([1, 0, 0], 0.05)
    c2p["image_00"][:3, 3] = [1.5, 0.0, 0.8]
    c2p["image_02"][:3, :3] = rot([0, 0, 1], -math.pi / 2) @ rot([1, 0, 0], math.pi / 2)  # looks to the left
    c2p["image_02"][:3, 3] = [0.6, 0.7, 0.9]
    lines = [f"{k}: " + " ".join(f"{x:.12f}" for x in T[:3].reshape(-1)) for k, T in c2p.items()]
    (root / "calibration" / "calib_cam_to_pose.txt").write_text("\n".join(lines) + "\n")
    cam0_to_velo = np.eye(4)
    cam0_to_velo[:3, :3] = rot([0.3, 1, 0.2], 0.4)
    cam0_to_velo[:3, 3] = [0.8, -0.3, -0.2]
    (root / "calibration" / "calib_cam_to_velo.txt").write_text(
        " ".join(f"{x:.12f}" for x in cam0_to_velo[:3].reshape(-1))
    )
    frames = [f for f in range(n + 1) if f != 2]  # frame 2 has no pose (KITTI-360 skips some)
    poses = {}
    rows = []
    for f in frames:
        P = np.eye(4)
        P[:3, :3] = rot([0, 0, 1], 0.002 * f)
        P[:3, 3] = [0.5 * f, 0.0, 0.0]  # 0.5 m per frame
        poses[f] = P
        rows.append(f"{f} " + " ".join(f"{x:.12f}" for x in P[:3].reshape(-1)))
        write_png(root / "data_2d_raw" / drive / "image_02" / "data_rgb" / f"{f:010d}.png", smooth_image(rng, 64, 64))
    (root / "data_poses" / drive).mkdir(parents=True)
    (root / "data_poses" / drive / "poses.txt").write_text("\n".join(rows) + "\n")
    # a scan: points chosen in camera 2's frame, written in Velodyne coordinates
    pts_c2 = np.array([[0.0, 0.0, 5.0], [2.0, -1.0, 4.0], [-3.0, 0.5, 1.0], [0.0, 0.0, 100.0], [0.05, 0.0, 9.0]])
    velo_from_c2 = cam0_to_velo @ np.linalg.inv(c2p["image_00"]) @ c2p["image_02"]
    pv = pts_c2 @ velo_from_c2[:3, :3].T + velo_from_c2[:3, 3]
    scan = np.concatenate([pv, np.ones((5, 1))], 1).astype("<f4")
    d = root / "data_3d_raw" / drive / "velodyne_points" / "data"
    d.mkdir(parents=True)
    (d / f"{scan_frame:010d}.bin").write_bytes(scan.tobytes())
    return drive, c2p, poses, pts_c2


def test_kitti360_poses_groups_and_projected_lidar(tmp_path, rng):
    drive, c2p, poses, pts = write_kitti360(tmp_path, rng)
    ds = Kitti360Dataset(tmp_path, views=3)
    frames = [f for f, _ in ds.sequences[0][1]]
    assert frames == [0, 1, 3, 4, 5, 6, 7]
    for s in (ds[i] for i in range(len(ds))):
        c = s.cam_to_world[:, :3, 3].numpy()
        assert (c[2] - c[0]) @ (c[1] - c[0]) < 0  # the third view is behind, the second ahead
    # frames 0.5 m apart: frame 3's sources are frame 5 (1 m ahead) and frame 1 (1 m back)
    k = [i for i in range(len(ds)) if ds.samples[i][1][0] == frames.index(3)][0]
    assert [frames[j] for j in ds.samples[k][1]] == [3, 5, 1]
    s = ds[k]
    assert s.name == f"{drive}/image_02/0000000003"
    np.testing.assert_allclose(s.cam_to_world[0].numpy(), poses[3] @ c2p["image_02"], atol=1e-9)
    cam = s.cameras[0]
    assert (cam.width, cam.height, cam.xi, cam.p1) == (64, 64, 2.1, 0.0)  # KITTI-360 ignores p1, p2
    got = s.distances[0, 0].numpy()
    pix, dist, valid = cam.project(torch.from_numpy(pts))
    ok = valid.numpy() & (dist.numpy() <= 80.0)  # the 100 m point is out of range
    assert ok.sum() == 4 and np.isfinite(got).sum() == 3  # two points share the central pixel
    for p, d in zip(pix.numpy()[ok], dist.numpy()[ok], strict=True):
        c, r = int(round((p[0] + 1) * 32 - 0.5)), int(round((p[1] + 1) * 32 - 0.5))
        assert got[r, c] <= d + 1e-4
    np.testing.assert_allclose(
        np.sort(got[np.isfinite(got)]), np.sort(np.linalg.norm(pts[[0, 1, 2]], axis=1)), rtol=1e-5
    )
    assert np.isnan(s.distances[1:].numpy()).all()  # no scans for the other frames


def test_kitti360_errors(tmp_path, rng):
    with pytest.raises(FileNotFoundError, match=r"calibration/image_02\.yaml"):
        Kitti360Dataset(tmp_path)
    drive, *_ = write_kitti360(tmp_path, rng)
    ds = Kitti360Dataset(tmp_path)
    (tmp_path / "data_2d_raw" / drive / "image_02" / "data_rgb" / "0000000001.png").write_bytes(b"\x89PNG broken")
    i = [i for i in range(len(ds)) if 1 in [ds.sequences[0][1][j][0] for j in ds.samples[i][1]]][0]
    with pytest.raises(DatasetFileError, match=r"sample '.*'.*0000000001\.png"):
        ds[i]
    (tmp_path / "calibration" / "image_02.yaml").write_text("%YAML:1.0\nmodel_type:PINHOLE\n")
    with pytest.raises(ValueError, match=r"image_02\.yaml"):
        Kitti360Dataset(tmp_path)
