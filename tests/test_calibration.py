"""Calibration files: our YAML format and the readers, on fixtures written in the real layouts.

Every number here is made up; only the layouts follow the real files.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from fova_warp.cameras import (
    CAMERA_MODELS,
    CalibrationError,
    Cube,
    DoubleSphere,
    Equirect,
    KannalaBrandt,
    Mei,
    OCam,
    Pinhole,
    RadTan,
    Sphere,
    load_camera,
    read_colmap_cameras,
    read_intrinsics_matrix,
    read_kitti360_fisheye,
    read_ocamcalib,
    save_camera,
)

# KITTI-360's calibration/image_02.yaml layout: OpenCV's %YAML:1.0 header, and keys written
# "key:value" with no space after the colon in places (made-up numbers)
KITTI360_YAML = """%YAML:1.0
model_type: MEI
camera_name: image_02
image_width: 1400
image_height: 1400
mirror_parameters:
   xi:2.1500000000000000e+00
distortion_parameters:
   k1: 1.7000000000000000e-02
   k2:1.6000000000000001e+00
   p1: 4.0000000000000002e-04
   p2:-3.0000000000000003e-04
projection_parameters:
   gamma1:1.3300000000000000e+03
   gamma2: 1.3290000000000000e+03
   u0: 7.1500000000000000e+02
   v0:7.0400000000000000e+02
"""

COLMAP_CAMERAS = """# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
# Number of cameras: 4
1 SIMPLE_PINHOLE 640 480 500.5 320 240
2 PINHOLE 800 600 610.25 612.5 400.5 300.25
3 OPENCV 1024 768 700 701 512 384 -0.21 0.05 0.001 -0.0005
4 OPENCV_FISHEYE 1280 960 330 331 640 480 0.03 -0.006 0.0012 -0.0001
"""

# OCamCalib's calib_results.txt layout (the C toolbox's output; number rows end in a space)
OCAMCALIB_TXT = "\n".join(
    [
        "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). "
        "These are used by cam2world",
        "",
        "5 -1.794000e+02 0.000000e+00 2.127000e-03 -3.285000e-06 1.080000e-08 ",
        "",
        "#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). "
        "These are used by world2cam",
        "",
        "3 270.0 180.0 20.0 ",
        "",
        '#center: "row" and "column", starting from 0 (C convention)',
        "",
        "357.990000 515.470000",
        "",
        '#affine parameters "c", "d", "e"',
        "",
        "1.000016 0.000092 -0.000069",
        "",
        '#image size: "height" and "width"',
        "",
        "768 1024",
        "",
    ]
)


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- KITTI-360


def _kitti360_cam2image(pts: np.ndarray, xi, k1, k2, gamma1, gamma2, u0, v0) -> np.ndarray:
    """kitti360Scripts' CameraFisheye.cam2image, rewritten in numpy (it ignores p1, p2)."""
    p = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    x, y = p[:, 0] / (p[:, 2] + xi), p[:, 1] / (p[:, 2] + xi)
    r2 = x * x + y * y
    factor = 1 + k1 * r2 + k2 * r2 * r2
    return np.stack([gamma1 * x * factor + u0, gamma2 * y * factor + v0], axis=-1)


def test_kitti360_reader_handles_the_opencv_yaml_quirks_and_ignores_p1_p2(tmp_path, rng):
    path = write(tmp_path, "image_02.yaml", KITTI360_YAML)
    cam = load_camera(path)
    assert isinstance(cam, Mei) and (cam.width, cam.height) == (1400, 1400)
    assert (cam.xi, cam.k1, cam.k2, cam.p1, cam.p2) == (2.15, 0.017, 1.6, 0.0, 0.0)
    assert cam.fx == pytest.approx(1330.0, rel=1e-14) and cam.cy == pytest.approx(704.0, rel=1e-14)
    d = rng.normal(size=(500, 3))
    d[:, 2] = np.abs(d[:, 2])
    uv, _, valid = cam.project(torch.as_tensor(d))
    assert valid.all()
    px = np.stack([((uv[:, 0] + 1) * 1400 - 1) / 2, ((uv[:, 1] + 1) * 1400 - 1) / 2], axis=-1)
    ref = _kitti360_cam2image(d, 2.15, 0.017, 1.6, 1330.0, 1329.0, 715.0, 704.0)
    np.testing.assert_allclose(px, ref, atol=1e-8)
    with_tangential = read_kitti360_fisheye(path, use_tangential=True)
    assert (with_tangential.p1, with_tangential.p2) == pytest.approx((4e-4, -3e-4), rel=1e-15)
    hemisphere = read_kitti360_fisheye(path, max_angle=math.pi / 2)
    assert hemisphere.theta_max == pytest.approx(math.pi / 2)


def test_kitti360_reader_names_the_file_and_missing_key(tmp_path):
    path = write(tmp_path, "image_03.yaml", KITTI360_YAML.replace("   xi:2.1500000000000000e+00\n", "   foo: 1\n"))
    with pytest.raises(CalibrationError, match=r"image_03\.yaml.*missing key 'xi'"):
        load_camera(path)
    path = write(tmp_path, "image_04.yaml", KITTI360_YAML.replace("model_type: MEI", "model_type: PINHOLE"))
    with pytest.raises(CalibrationError, match=r"image_04\.yaml.*model_type must be MEI"):
        load_camera(path)
    path = write(tmp_path, "broken.yaml", "%YAML:1.0\nmirror_parameters: [1, 2\n")
    with pytest.raises(CalibrationError, match=r"broken\.yaml.*corrupt"):
        load_camera(path)
    path = write(tmp_path, "neg.yaml", KITTI360_YAML.replace("xi:2.15", "xi:-2.15"))
    with pytest.raises(CalibrationError, match=r"neg\.yaml.*xi"):
        load_camera(path)


# --------------------------------------------------------------------------- COLMAP


def test_colmap_reader_maps_models_and_shifts_the_principal_point(tmp_path):
    path = write(tmp_path, "cameras.txt", COLMAP_CAMERAS)
    cams = read_colmap_cameras(path)
    assert sorted(cams) == [1, 2, 3, 4]
    assert [type(c) for c in cams.values()] == [Pinhole, Pinhole, RadTan, KannalaBrandt]
    one = cams[1]
    assert (one.fx, one.fy) == pytest.approx((500.5, 500.5)) and (one.cx, one.cy) == pytest.approx((319.5, 239.5))
    assert cams[2].cy == pytest.approx(299.75, abs=1e-12)
    three = cams[3]
    assert (three.k1, three.k2, three.p1, three.p2, three.k3) == (-0.21, 0.05, 0.001, -0.0005, 0.0)
    assert (cams[4].k1, cams[4].k4) == (0.03, -0.0001)
    # COLMAP's pinhole in its own convention: u = f x/z + cx with the top-left centre at 0.5
    pts = torch.tensor([[0.1, -0.2, 1.0], [0.0, 0.0, 2.0]], dtype=torch.float64)
    uv, _, _ = cams[2].project(pts)
    colmap_px = np.stack([610.25 * pts[:, 0] / pts[:, 2] + 400.5, 612.5 * pts[:, 1] / pts[:, 2] + 300.25], -1)
    ours_px = np.stack([(uv[:, 0] + 1) * 800 / 2, (uv[:, 1] + 1) * 600 / 2], -1)  # edge-based, = COLMAP's
    np.testing.assert_allclose(ours_px, colmap_px, atol=1e-9)
    with pytest.raises(CalibrationError, match=r"cameras\.txt.*4 COLMAP cameras"):
        load_camera(path)
    single = write(tmp_path, "single.txt", "# one camera\n7 OPENCV_FISHEYE 640 480 300 300 320 240 0.1 0 0 0\n")
    cam = load_camera(single)
    assert isinstance(cam, KannalaBrandt) and cam.cx == pytest.approx(319.5)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("1 FOV 640 480 500 320 240 0.9", "unsupported COLMAP model 'FOV'"),
        ("1 PINHOLE 640 480 500 320 240", r"PINHOLE takes 4 parameters"),
        ("1 PINHOLE 640 480 500 500 x 240", "non-numeric"),
        ("1 PINHOLE 640 480 -500 500 320 240", "fx"),
    ],
)
def test_colmap_reader_errors_name_the_file_and_problem(tmp_path, line, message):
    path = write(tmp_path, "cameras.txt", "# header\n" + line + "\n")
    with pytest.raises(CalibrationError, match=r"cameras\.txt.*" + message):
        read_colmap_cameras(path)


# --------------------------------------------------------------------------- OCamCalib, plain K


def test_ocamcalib_reader_takes_row_then_column(tmp_path):
    cam = load_camera(write(tmp_path, "calib_results.txt", OCAMCALIB_TXT))
    assert isinstance(cam, OCam) and (cam.width, cam.height) == (1024, 768)
    assert (cam.cx, cam.cy) == (515.47, 357.99)
    assert cam.ss == (-179.4, 0.0, 2.127e-3, -3.285e-6, 1.08e-8) and cam.invpol == (270.0, 180.0, 20.0)
    assert (cam.c, cam.d, cam.e) == (1.000016, 0.000092, -0.000069)
    # the centre pixel looks straight ahead
    centre = torch.tensor([[(2 * 515.47 + 1) / 1024 - 1, (2 * 357.99 + 1) / 768 - 1]], dtype=torch.float64)
    d, ok = cam.unproject(centre)
    assert ok.all()
    np.testing.assert_allclose(d.numpy(), [[0, 0, 1]], atol=1e-15)
    with pytest.raises(CalibrationError, match=r"bad\.txt.*corrupt OCamCalib"):
        read_ocamcalib(write(tmp_path, "bad.txt", OCAMCALIB_TXT.replace("357.990000 515.470000", "oops")))


def test_intrinsics_matrix_reader_with_and_without_a_size_row(tmp_path):
    text = "500.0 0 319.5\n0 510.0 239.5\n0 0 1\n"
    cam = load_camera(write(tmp_path, "K.txt", text + "640 480\n"))
    assert isinstance(cam, Pinhole) and (cam.width, cam.height, cam.fx, cam.fy) == (640, 480, 500.0, 510.0)
    no_size = write(tmp_path, "K2.txt", text)
    with pytest.raises(CalibrationError, match=r"K2\.txt.*no image size"):
        load_camera(no_size)
    cam = read_intrinsics_matrix(no_size, width=320, height=240)
    assert (cam.width, cam.cx) == (320, pytest.approx(319.5))
    with pytest.raises(CalibrationError, match=r"K3\.txt.*skew"):
        load_camera(write(tmp_path, "K3.txt", "500 2 319.5\n0 510 239.5\n0 0 1\n640 480\n"))


# --------------------------------------------------------------------------- our YAML format

ALL_CAMERAS = [
    Pinhole(500.0, 480.0, 319.2, 241.7, 640, 480),
    RadTan(450.0, 460.0, 320.2, 241.1, 640, 480, k1=-0.28, k2=0.07, p1=1e-3, p2=-5e-4, k3=0.01),
    KannalaBrandt(330.0, 330.0, 640.0, 480.0, 1280, 960, k1=0.02, k2=-5e-3, k3=1e-3, k4=-1e-4, max_angle=1.65),
    Mei(1330.0, 1329.0, 715.0, 704.0, 1400, 1400, xi=2.15, k1=0.017, k2=1.6),
    DoubleSphere(350.0, 349.0, 640.0, 480.0, 1280, 960, xi=-0.27, alpha=0.56),
    OCam([-179.4, 0.0, 2.127e-3], 515.47, 357.99, 1024, 768, c=1.000016, invpol=[270.0, 180.0]).resized(512, 384),
    Equirect(128, 64),
    Cube(32),
    Sphere(),
]


@pytest.mark.parametrize("cam", ALL_CAMERAS, ids=lambda c: type(c).__name__)
def test_save_then_load_gives_the_same_camera(tmp_path, cam):
    path = tmp_path / "camera.yaml"
    save_camera(cam, path)
    again = load_camera(path)
    assert type(again) is type(cam)
    a, b = again.to_dict(), cam.to_dict()
    assert a.keys() == b.keys()
    for key in a:  # floats may move by an ulp through the normalised intrinsics
        if isinstance(b[key], (float, list)):
            np.testing.assert_allclose(a[key], b[key], rtol=1e-15)
        else:
            assert a[key] == b[key]
    if hasattr(cam, "params"):
        torch.testing.assert_close(again.params(torch.float64), cam.params(torch.float64), rtol=1e-15, atol=1e-15)


def test_registry_holds_every_model_once():
    assert set(CAMERA_MODELS.values()) == {type(c) for c in ALL_CAMERAS}


def test_yaml_format_in_the_docstring_loads(tmp_path):
    text = "model: kannala_brandt\nwidth: 1280\nheight: 960\nfx: 330.5\nfy: 330.1\ncx: 639.2\ncy: 481.7\n"
    cam = load_camera(write(tmp_path, "fisheye.yaml", text + "k1: 0.0412\nmax_angle: 1.65\n"))
    assert isinstance(cam, KannalaBrandt) and (cam.k1, cam.k2, cam.theta_max) == (0.0412, 0.0, 1.65)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("width: 10\nheight: 10\n", r"missing key 'model'; valid models: \["),
        ("model: fisheye\nwidth: 10\n", r"unknown model 'fisheye'; valid models: \[.*'kannala_brandt'"),
        ("model: pinhole\nwidth: 64\nheight: 48\nfx: 50\nfy: 50\ncx: 32\n", r"missing key\(s\) \['cy'\].*valid keys"),
        (
            "model: pinhole\nwidth: 64\nheight: 48\nfx: 50\nfy: 50\ncx: 32\ncy: 24\nk1: 0.1\n",
            r"unknown key\(s\) \['k1'\] for model 'pinhole'; valid keys: \['width', 'height', 'fx', 'fy', 'cx', 'cy'\]",
        ),
        ("model: double_sphere\nwidth: 64\nheight: 48\nfx: 50\nfy: 50\ncx: 32\ncy: 24\nxi: 2\nalpha: 0.5\n", "xi"),
        ("model: mei\nwidth: 64\nheight: 48\nfx: 50\nfy: 50\ncx: 32\ncy: 24\nxi: .nan\n", "xi"),
        ("model: [unclosed\n", "YAML error"),
        ("- just\n- a list\n", "expected a YAML mapping"),
    ],
)
def test_bad_yaml_files_raise_naming_the_file_and_key(tmp_path, text, message):
    with pytest.raises(CalibrationError, match=r"bad_camera\.yaml: .*" + message):
        load_camera(write(tmp_path, "bad_camera.yaml", text))


def test_unreadable_and_missing_files(tmp_path):
    binary = tmp_path / "garbage.bin"
    binary.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(CalibrationError, match=r"garbage\.bin"):
        load_camera(binary)
    with pytest.raises(FileNotFoundError, match="nowhere"):
        load_camera(tmp_path / "nowhere.yaml")
    with pytest.raises(TypeError, match="camera"):
        save_camera("pinhole", tmp_path / "x.yaml")


def test_sizes_written_as_whole_floats_still_load(tmp_path):
    # "640.0 480.0" is a whole size; only fractional ones (64.7) are refused (tests/test_bad_inputs.py)
    cam = load_camera(write(tmp_path, "K.txt", "500.0 0 319.5\n0 510.0 239.5\n0 0 1\n640.0 480.0\n"))
    assert (cam.width, cam.height) == (640, 480)
    cam = read_ocamcalib(write(tmp_path, "calib_results.txt", OCAMCALIB_TXT.replace("768 1024", "768.0 1024.0")))
    assert (cam.width, cam.height) == (768, 1024)[::-1]
