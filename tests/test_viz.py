"""The viz command line writes its PNGs; the cube cross is upright and seamless where faces meet."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from fova_warp.cameras import Cube, Equirect, KannalaBrandt
from fova_warp.canonical_views import checker_pattern_erp, fisheye_190, write_png
from fova_warp.figures import CROSS_CELLS, cube_cross
from fova_warp.ops.warping import warp_image
from fova_warp.viz import main


def _ray_cross(w: int) -> np.ndarray:
    """(3, 3W, 4W) cross of the cube's texel directions, warped from an ERP of directions."""
    h = 8 * w
    u = (2 * np.arange(2 * h) + 1) / (2 * h) - 1
    v = (2 * np.arange(h) + 1) / h - 1
    lon, theta = np.meshgrid(u * np.pi, (v + 1) / 2 * np.pi, indexing="xy")
    erp = np.stack([np.sin(theta) * np.sin(lon), -np.cos(theta), np.sin(theta) * np.cos(lon)])
    cube, _ = warp_image(torch.from_numpy(erp)[None], Equirect(2 * h, h), Cube(w))
    return cube_cross(cube[0].numpy(), background=np.nan)


def test_cube_cross_is_upright_and_seamless_where_faces_meet():
    w = 16
    cross = _ray_cross(w)
    cell = {
        name: cross[:, r * w : (r + 1) * w, c * w : (c + 1) * w]
        for name, (r, c) in zip("RLDUFB", CROSS_CELLS, strict=True)
    }
    axes = {"R": (0, 1), "L": (0, -1), "D": (1, 1), "U": (1, -1), "F": (2, 1), "B": (2, -1)}
    for name, (axis, sign) in axes.items():  # each cell looks along its axis
        assert sign * cell[name][axis, w // 2, w // 2] > 0.99, name
    assert cell["F"][1, -1, w // 2] > cell["F"][1, 0, w // 2]  # image y is down (+y) on the front face
    assert cell["F"][0, w // 2, -1] > cell["F"][0, w // 2, 0]  # and image x right (+x)
    # across each shared edge of the cross, neighbouring pixels are half a texel either side of it
    step = np.nanmax(np.abs(np.diff(cell["F"], axis=2)))
    pairs = [
        (cell["L"][:, :, -1], cell["F"][:, :, 0]),
        (cell["F"][:, :, -1], cell["R"][:, :, 0]),
        (cell["R"][:, :, -1], cell["B"][:, :, 0]),
        (cell["U"][:, -1, :], cell["F"][:, 0, :]),
        (cell["F"][:, -1, :], cell["D"][:, 0, :]),
    ]
    for a, b in pairs:
        assert np.abs(a - b).max() < 1.5 * step
    # edges that do not meet are far apart (the check above can fail): the up face flipped
    # upside down would put its far edge against the front
    assert np.abs(cell["U"][:, 0, :] - cell["F"][:, 0, :]).max() > 5 * step


def test_test_pattern_is_a_labelled_rgb_erp():
    img = checker_pattern_erp(256, 512)
    assert img.shape == (3, 256, 512) and img.dtype == np.float32
    assert 0 <= img.min() and img.max() <= 1
    assert (img.max(axis=0) < 0.15).mean() > 0.005  # dark label text is there
    assert img.std(axis=(1, 2)).min() > 0.1  # colourful in every channel


def test_fisheye_190_sees_past_the_side():
    cam = fisheye_190(32)
    assert isinstance(cam, KannalaBrandt)
    side = torch.tensor([[1.0, 0.0, -0.05]], dtype=torch.float64)  # 93 degrees off axis
    _, _, valid = cam.project(side)
    assert valid.all()


def test_write_png_draws_invalid_pixels_grey(tmp_path):
    rgb = np.zeros((3, 4, 5))
    rgb[0] = 1.0
    rgb[:, 1, 2] = np.nan
    path = write_png(tmp_path / "x.png", rgb)
    back = cv2.imread(str(path))[..., ::-1]
    assert back.shape == (4, 5, 3)
    assert tuple(back[0, 0]) == (255, 0, 0) and len(set(back[1, 2])) == 1 and 20 < back[1, 2, 0] < 80


def test_viz_cli_writes_erp_and_cube_pngs_with_and_without_era(tmp_path, capsys):
    paths = main(["--out", str(tmp_path), "--size", "16", "--seed", "1"])
    names = sorted(p.name for p in paths)
    assert names == ["cube.png", "cube_era.png", "erp.png", "erp_era.png", "input.png"]
    shapes = {p.name: cv2.imread(str(p)).shape for p in paths}
    assert shapes["erp.png"] == (16, 32, 3) and shapes["cube.png"] == (24, 32, 3)
    assert shapes["input.png"] == (16, 16, 3)
    assert not np.array_equal(cv2.imread(str(tmp_path / "erp.png")), cv2.imread(str(tmp_path / "erp_era.png")))
    assert str(tmp_path / "erp.png") in capsys.readouterr().out
