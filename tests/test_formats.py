"""Other tools' calibration files and pose files, on fixtures written in the real layouts.

The OpenCV fixtures are written by cv2.FileStorage itself; projections are checked against
cv2.projectPoints / cv2.fisheye.projectPoints. Every number is made up.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from fova_warp.cameras import (
    CalibrationError,
    KannalaBrandt,
    Pinhole,
    PoseError,
    PoseWarning,
    RadTan,
    check_sources_in_front,
    load_camera,
    load_pose,
    load_poses,
    read_colmap_images,
    read_colmap_model,
    read_opencv_calibration,
    read_ros_camera_info,
)

K = np.array([[500.0, 0.0, 319.5], [0.0, 505.0, 241.25], [0.0, 0.0, 1.0]])
RADTAN = np.array([-0.21, 0.05, 1e-3, -5e-4, 0.01])
FISHEYE_K = np.array([[330.0, 0.0, 639.5], [0.0, 331.0, 479.5], [0.0, 0.0, 1.0]])
FISHEYE_D = np.array([0.03, -0.006, 1.2e-3, -1e-4])


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def write_storage(path: Path, **entries) -> Path:
    """A calibration file as cv2.FileStorage writes it (YAML or XML by the suffix)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in entries.items():
        fs.write(key, value)
    fs.release()
    return path


def to_opencv_pixels(cam, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    uv, _, valid = cam.project(torch.as_tensor(points))
    uv = uv.numpy()
    px = np.stack([((uv[:, 0] + 1) * cam.width - 1) / 2, ((uv[:, 1] + 1) * cam.height - 1) / 2], axis=-1)
    return px, valid.numpy()


def points_in_view(rng, n: int, max_tan: float) -> np.ndarray:
    xy = rng.uniform(-max_tan, max_tan, size=(n, 2))
    z = rng.uniform(0.5, 5.0, size=(n, 1))
    return np.concatenate([xy * z, z], axis=1)


def rotation(rng) -> np.ndarray:
    return cv2.Rodrigues(rng.normal(size=3))[0]


def rigid(rng, t_scale: float = 2.0) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation(rng), rng.normal(size=3) * t_scale
    return pose


# --------------------------------------------------------------------------- OpenCV FileStorage


@pytest.mark.parametrize("suffix", [".yaml", ".xml"])
def test_opencv_filestorage_radtan_projects_like_cv2_projectpoints(tmp_path, rng, suffix):
    # the keys OpenCV's calibration sample writes, numbers through cv2.FileStorage
    path = write_storage(
        tmp_path / f"camera{suffix}",
        image_width=640,
        image_height=480,
        flags=0,
        fisheye_model=0,
        camera_matrix=K,
        distortion_coefficients=RADTAN.reshape(5, 1),
        avg_reprojection_error=0.21,
    )
    if suffix == ".yaml":
        assert "!!opencv-matrix" in path.read_text()
    cam = load_camera(path)
    assert isinstance(cam, RadTan) and (cam.width, cam.height) == (640, 480)
    assert (cam.k1, cam.k2, cam.p1, cam.p2, cam.k3) == tuple(RADTAN)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((500.0, 505.0, 319.5, 241.25), rel=1e-14)
    pts = points_in_view(rng, 200, 0.6)
    ours, valid = to_opencv_pixels(cam, pts)
    ref = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, RADTAN)[0].reshape(-1, 2)
    assert valid.all()
    np.testing.assert_allclose(ours, ref, atol=1e-8)


def test_opencv_filestorage_fisheye_projects_like_cv2_fisheye(tmp_path, rng):
    # the three ways a file says it is a fisheye: a flag, the model's name, four coefficients
    column = FISHEYE_D.reshape(4, 1)
    layouts = {
        "fisheye.yaml": {"fisheye_model": 1, "camera_matrix": FISHEYE_K, "distortion_coefficients": column},
        "named.yaml": {"distortion_model": "equidistant", "K": FISHEYE_K, "D": column},
        "count.yaml": {"camera_matrix": FISHEYE_K, "distortion_coefficients": FISHEYE_D},
    }
    size = {"image_width": 1280, "image_height": 960}
    paths = [write_storage(tmp_path / name, **size, **keys) for name, keys in layouts.items()]
    d = rng.normal(size=(300, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.3  # within ~73 degrees of the axis
    ref = cv2.fisheye.projectPoints(d.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), FISHEYE_K, FISHEYE_D)[0]
    for path in paths:
        cam = load_camera(path)
        assert isinstance(cam, KannalaBrandt), path
        assert (cam.k1, cam.k2, cam.k3, cam.k4) == tuple(FISHEYE_D)
        ours, valid = to_opencv_pixels(cam, d)
        assert valid.all()
        np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-8)


def test_opencv_filestorage_other_layouts(tmp_path):
    # OpenCV 4's header and a 4-coefficient radtan that says so; no distortion is a Pinhole
    text = (
        "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ndistortion_model: plumb_bob\n"
        "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
        "   data: [ 500., 0., 319.5, 0., 505., 241.25, 0., 0., 1. ]\n"
        "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 4\n   dt: d\n"
        "   data: [ -0.2, 0.05, 1.0e-03, -5.0e-04 ]\n"
    )
    cam = load_camera(write(tmp_path, "old.yml", text))
    assert isinstance(cam, RadTan) and (cam.k1, cam.p2, cam.k3) == (-0.2, -5e-4, 0.0)
    zero = write_storage(
        tmp_path / "zero.yaml", image_width=64, image_height=48, camera_matrix=K, distortion_coefficients=np.zeros(8)
    )
    assert isinstance(load_camera(zero), Pinhole)
    plain = write_storage(tmp_path / "plain.yaml", image_width=640, image_height=480, cameraMatrix=K)
    cam = read_opencv_calibration(plain)
    assert isinstance(cam, Pinhole) and (cam.fx, cam.cy) == pytest.approx((500.0, 241.25))


@pytest.mark.parametrize(
    ("entries", "message"),
    [
        ({"image_width": 640, "image_height": 480}, r"no camera matrix \(looked for camera_matrix"),
        ({"image_width": 640, "camera_matrix": K}, "no image height"),
        ({"image_width": 640, "image_height": 480, "camera_matrix": K[:2]}, "must be 3x3"),
        (
            {"image_width": 640, "image_height": 480, "camera_matrix": K, "distortion_coefficients": np.ones(8)},
            "past k3 .* not zero",
        ),
        (
            {"image_width": 640, "image_height": 480, "camera_matrix": K, "distortion_model": "fov"},
            "distortion model 'fov' is not supported",
        ),
    ],
)
def test_opencv_filestorage_errors_name_the_file(tmp_path, entries, message):
    path = write_storage(tmp_path / "calib.yaml", **entries)
    with pytest.raises(CalibrationError, match=r"calib\.yaml: .*" + message):
        load_camera(path)


def test_corrupt_opencv_file_names_the_file(tmp_path):
    path = write(tmp_path, "cut.yaml", "%YAML:1.0\ncamera_matrix: !!opencv-matrix\n  rows: 3\n  cols: [\n")
    with pytest.raises(CalibrationError, match=r"cut\.yaml: corrupt OpenCV FileStorage"):
        load_camera(path)


# --------------------------------------------------------------------------- ROS camera_info


def ros_yaml(model: str, coeffs) -> str:
    data = ", ".join(repr(float(c)) for c in coeffs)
    return (
        "image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo\n"
        "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [500.0, 0.0, 319.5, 0.0, 505.0, 241.25, 0.0, 0.0, 1.0]\n"
        f"distortion_model: {model}\n"
        f"distortion_coefficients:\n  rows: 1\n  cols: {len(coeffs)}\n  data: [{data}]\n"
        "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]\n"
        "projection_matrix:\n  rows: 3\n  cols: 4\n"
        "  data: [480.0, 0.0, 320.0, 0.0, 0.0, 490.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]\n"
    )


def test_ros_camera_info_plumb_bob_and_rational(tmp_path, rng):
    pts = points_in_view(rng, 200, 0.6)
    ref = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, RADTAN)[0].reshape(-1, 2)
    for name, model, coeffs in [
        ("plumb.yaml", "plumb_bob", RADTAN),
        ("rational.yaml", "rational_polynomial", [*RADTAN, 0, 0, 0]),
    ]:
        cam = load_camera(write(tmp_path, name, ros_yaml(model, coeffs)))
        assert isinstance(cam, RadTan) and (cam.width, cam.height) == (640, 480)
        ours, valid = to_opencv_pixels(cam, pts)
        assert valid.all()
        np.testing.assert_allclose(ours, ref, atol=1e-8)  # K and D, not the projection matrix


def test_ros_camera_info_equidistant_is_kannala_brandt(tmp_path):
    cam = read_ros_camera_info(write(tmp_path, "fisheye.yaml", ros_yaml("equidistant", FISHEYE_D)))
    assert isinstance(cam, KannalaBrandt) and (cam.k1, cam.k4) == (0.03, -1e-4)
    assert isinstance(load_camera(write(tmp_path, "none.yaml", ros_yaml("plumb_bob", [0.0] * 5))), Pinhole)


@pytest.mark.parametrize(
    ("model", "coeffs", "message"),
    [
        ("fov", [0.9], r"distortion model 'fov' is not supported; supported: plumb_bob, rational_polynomial"),
        ("radtan", RADTAN, "distortion model 'radtan' is not supported"),  # ROS has no such name
        ("rational_polynomial", [*RADTAN, 0.1, 0, 0], "past k3 .* not zero"),
        ("equidistant", RADTAN, "4 coefficients k1..k4, got 5"),
    ],
)
def test_ros_camera_info_refuses_unsupported_models_by_name(tmp_path, model, coeffs, message):
    with pytest.raises(CalibrationError, match=r"left\.yaml: .*" + message):
        load_camera(write(tmp_path, "left.yaml", ros_yaml(model, coeffs)))


def test_ros_camera_info_shape_errors(tmp_path):
    text = ros_yaml("plumb_bob", RADTAN).replace("cols: 5", "cols: 4")
    with pytest.raises(CalibrationError, match=r"right\.yaml: distortion_coefficients: 5 numbers .* cols=4"):
        load_camera(write(tmp_path, "right.yaml", text))


# --------------------------------------------------------------------------- COLMAP, two cameras

COLMAP_CAMERAS = """# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
# Number of cameras: 2
1 PINHOLE 640 480 500 505 320 240
2 OPENCV_FISHEYE 1280 960 330 331 640 480 0.03 -0.006 0.0012 -0.0001
"""


def quaternion(rot: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation, from its axis-angle (independent of the reader's formula)."""
    rvec = cv2.Rodrigues(rot)[0].ravel()
    angle = float(np.linalg.norm(rvec))
    axis = rvec / angle
    return (np.cos(angle / 2), *(np.sin(angle / 2) * axis))


def colmap_model(tmp_path: Path, rng) -> tuple[Path, dict[str, np.ndarray]]:
    """cameras.txt + images.txt (two images on different cameras); -> folder, world_to_cam per name."""
    w2c = {"left/0001.png": rigid(rng), "right/0001.png": rigid(rng)}
    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
        "# Number of images: 2, mean observations per image: 1",
    ]
    for image_id, (name, pose) in enumerate(w2c.items(), 1):
        q = " ".join(repr(float(v)) for v in quaternion(pose[:3, :3]))
        t = " ".join(repr(float(v)) for v in pose[:3, 3])
        lines += [f"{image_id} {q} {t} {image_id} {name}", "100.5 200.25 7 300 400 -1" if image_id == 1 else ""]
    write(tmp_path, "cameras.txt", COLMAP_CAMERAS)
    write(tmp_path, "images.txt", "\n".join(lines) + "\n")
    return tmp_path, w2c


def test_colmap_two_cameras_by_id_and_by_image(tmp_path, rng):
    folder, _ = colmap_model(tmp_path, rng)
    cameras = folder / "cameras.txt"
    assert isinstance(load_camera(cameras, camera_id=1), Pinhole)
    fisheye = load_camera(cameras, camera_id=2)
    assert isinstance(fisheye, KannalaBrandt) and fisheye.cx == pytest.approx(639.5)
    assert isinstance(load_camera(cameras, image_name="right/0001.png"), KannalaBrandt)
    assert isinstance(load_camera(folder, image_name="left/0001.png"), Pinhole)
    # an image's path finds its entry by suffix
    assert isinstance(load_camera(cameras, image_name=str(folder / "images" / "right" / "0001.png")), KannalaBrandt)
    model = read_colmap_model(folder)
    assert sorted(model.cameras) == [1, 2] and list(model.images) == ["left/0001.png", "right/0001.png"]
    assert isinstance(model.camera("right/0001.png"), KannalaBrandt)


def test_colmap_several_cameras_without_an_id_lists_the_ids(tmp_path, rng):
    folder, _ = colmap_model(tmp_path, rng)
    with pytest.raises(CalibrationError, match=r"cameras\.txt: holds 2 COLMAP cameras \(ids 1, 2\); .*--camera-id"):
        load_camera(folder / "cameras.txt")
    with pytest.raises(CalibrationError, match=r"cameras\.txt: no COLMAP camera with id 3; ids: 1, 2"):
        load_camera(folder / "cameras.txt", camera_id=3)
    with pytest.raises(CalibrationError, match=r"images\.txt: no entry 'nope\.png'"):
        load_camera(folder / "cameras.txt", image_name="nope.png")
    with pytest.raises(CalibrationError, match=r"camera_id=1 but image 'right/0001\.png' uses camera 2"):
        load_camera(folder / "cameras.txt", camera_id=1, image_name="right/0001.png")
    with pytest.raises(CalibrationError, match=r"K\.txt: camera_id= and image_name= apply to COLMAP"):
        load_camera(write(tmp_path, "K.txt", "500 0 319.5\n0 500 239.5\n0 0 1\n640 480\n"), camera_id=1)


def test_colmap_images_give_cam_to_world(tmp_path, rng):
    folder, w2c = colmap_model(tmp_path, rng)
    images = read_colmap_images(folder / "images.txt")
    assert [(i.image_id, i.camera_id) for i in images.values()] == [(1, 1), (2, 2)]
    poses = load_poses(folder / "images.txt")
    assert poses.keys() == w2c.keys()
    for name, pose in poses.items():
        assert pose.dtype == np.float64 and pose.shape == (4, 4)
        np.testing.assert_allclose(pose, np.linalg.inv(w2c[name]), atol=1e-12)
        # COLMAP's own projection: x_cam = R(q) X + t
        world = rng.normal(size=3)
        np.testing.assert_allclose(np.linalg.solve(pose, [*world, 1])[:3], w2c[name][:3, :3] @ world + w2c[name][:3, 3])
    np.testing.assert_allclose(load_poses(folder)["left/0001.png"], poses["left/0001.png"])  # a model folder
    as_c2w = load_poses(folder / "images.txt", convention="cam_to_world")
    np.testing.assert_allclose(as_c2w["right/0001.png"], w2c["right/0001.png"], atol=1e-12)


def test_colmap_images_errors_name_the_image(tmp_path, rng):
    folder, _ = colmap_model(tmp_path, rng)
    text = (folder / "images.txt").read_text()
    first = text.splitlines()[4].split()
    bad_q = text.replace(" ".join(first[1:5]), "0.9 0.1 0.1 0.1")
    with pytest.raises(PoseError, match=r"q\.txt image 'left/0001\.png' \(line 5\): the quaternion .* norm"):
        load_poses(write(tmp_path, "q.txt", bad_q), fmt="colmap")
    nan = text.replace(first[5], "nan", 1)
    with pytest.raises(PoseError, match=r"nan\.txt image 'left/0001\.png' \(line 5\): non-finite"):
        load_poses(write(tmp_path, "nan.txt", nan))
    one_line = "\n".join(line for line in text.splitlines() if line and not line.startswith(("#", "100")))
    with pytest.raises(PoseError, match=r"short\.txt line 2: expected the POINTS2D line .* two lines per image"):
        load_poses(write(tmp_path, "short.txt", one_line + "\n"), fmt="colmap")


# --------------------------------------------------------------------------- KITTI lines, our text


def test_kitti_pose_lines_and_the_convention_flag(tmp_path, rng):
    c2w = [rigid(rng) for _ in range(3)]
    path = tmp_path / "00.txt"
    np.savetxt(path, np.stack([p[:3].reshape(-1) for p in c2w]), fmt="%.17g")
    poses = load_poses(path)
    assert list(poses) == [0, 1, 2]
    for i, pose in poses.items():
        np.testing.assert_array_equal(pose, c2w[i])
    inverted = load_poses(path, convention="world_to_cam")
    for i, pose in inverted.items():
        np.testing.assert_allclose(pose @ c2w[i], np.eye(4), atol=1e-12)
    np.testing.assert_array_equal(load_pose(path, 2), c2w[2])
    np.testing.assert_array_equal(load_pose(path, "1"), c2w[1])  # as typed on a command line
    with pytest.raises(ValueError, match=r"00\.txt holds 3 poses; pick one with key= \(keys: 0, 1, 2\)"):
        load_pose(path)


@pytest.mark.parametrize("rows", [4, 3])
def test_our_matrix_text_4x4_and_3x4(tmp_path, rng, rows):
    c2w = rigid(rng)
    path = tmp_path / "pose.txt"
    np.savetxt(path, c2w[:rows], fmt="%.17g")
    assert list(load_poses(path)) == [0]
    np.testing.assert_array_equal(load_pose(path), c2w)
    np.testing.assert_allclose(load_pose(path, convention="world_to_cam"), np.linalg.inv(c2w), atol=1e-12)
    np.testing.assert_array_equal(load_pose(path, fmt="matrix"), c2w)


def test_non_orthonormal_and_non_finite_poses_name_file_and_line(tmp_path, rng):
    good, scaled, mirrored = rigid(rng), rigid(rng), rigid(rng)
    scaled[:3, :3] *= 1.01
    mirrored[:3, 0] *= -1
    kitti = tmp_path / "kitti.txt"
    np.savetxt(kitti, np.stack([good[:3].reshape(-1), scaled[:3].reshape(-1)]))
    with pytest.raises(PoseError, match=r"kitti\.txt line 2: the rotation is not orthonormal"):
        load_poses(kitti)
    np.savetxt(kitti, mirrored[:3].reshape(1, -1))
    with pytest.raises(PoseError, match=r"kitti\.txt line 1: the rotation has determinant < 0"):
        load_poses(kitti)
    matrix = tmp_path / "pose.txt"
    bad = good.copy()
    bad[1, 3] = np.inf
    np.savetxt(matrix, bad)
    with pytest.raises(PoseError, match=r"pose\.txt: non-finite"):
        load_poses(matrix)
    np.savetxt(matrix, scaled)
    with pytest.raises(PoseError, match=r"pose\.txt: the rotation is not orthonormal"):
        load_pose(matrix, convention="world_to_cam")
    with pytest.raises(PoseError, match=r"odd\.txt: holds 9 numbers"):
        load_poses(write(tmp_path, "odd.txt", "1 0 0\n0 1 0\n0 0 1\n"))
    with pytest.raises(ValueError, match="convention must be one of"):
        load_poses(matrix, convention="c2w")


# --------------------------------------------------------------------------- sources behind


def test_sources_behind_the_reference_warn(tmp_path):
    ref = np.eye(4)
    ahead = [np.eye(4), np.eye(4)]
    ahead[0][:3, 3], ahead[1][:3, 3] = (0.1, 0.0, 0.5), (-0.1, 0.05, 1.0)  # moving forward
    with_z = np.stack(ahead)
    assert check_sources_in_front(ref, with_z)
    stereo = np.eye(4)
    stereo[:3, 3] = (0.5, 0.0, -0.01)  # a sideways baseline is not "behind"
    assert check_sources_in_front(ref, stereo)
    # the same poses written world_to_cam and read as cam_to_world
    path = tmp_path / "poses.txt"
    np.savetxt(path, np.stack([np.linalg.inv(p)[:3].reshape(-1) for p in [ref, *ahead]]))
    wrong = load_poses(path)
    with pytest.warns(PoseWarning, match=r"all 2 source camera centres lie behind the reference camera \(ref\.png\)"):
        assert not check_sources_in_front(wrong[0], [wrong[1], wrong[2]], where="ref.png")
    right = load_poses(path, convention="world_to_cam")
    assert check_sources_in_front(right[0], [right[1], right[2]])
    with pytest.raises(ValueError, match=r"src_to_world must have shape"):
        check_sources_in_front(ref, np.eye(3))
