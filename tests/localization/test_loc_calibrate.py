"""Calibration recovers known intrinsics from rendered chessboards."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from qr01.localization.calibrate import board_points, calibrate, chessboard_texture, parse_board
from qr01.localization.errors import CalibrationError, ImageError


@pytest.fixture(scope="module")
def views(board_views) -> list[np.ndarray]:
    return board_views(12)


def test_board_points_follow_ros_inner_corner_count():
    pts = board_points((7, 10), 0.05)
    assert pts.shape == (70, 3)
    assert pts[1, 0] == pytest.approx(0.05) and pts[7, 1] == pytest.approx(0.05)
    assert parse_board("7x10") == (7, 10)
    with pytest.raises(CalibrationError):
        parse_board("7by10")


def test_texture_corner_convention():
    img, A = chessboard_texture((7, 10), 40)
    assert img.shape == ((10 + 1 + 2) * 40, (7 + 1 + 2) * 40)
    found, c = cv2.findChessboardCorners(img, (7, 10))
    assert found
    c = cv2.cornerSubPix(img, c, (5, 5), (-1, -1), (3, 30, 1e-3)).reshape(-1, 2)
    board = (A @ np.column_stack([c, np.ones(len(c))]).T).T[:, :2]
    grid = np.sort(board_points((7, 10), 1.0)[:, :2].round(3), axis=0)
    np.testing.assert_allclose(np.sort(board.round(3), axis=0), grid, atol=0.02)


def test_recovers_known_intrinsics(views, board_truth):
    K_TRUE, D_TRUE, SQUARE = board_truth
    res = calibrate(views, (7, 10), SQUARE)
    assert res.n_views >= 8
    assert res.rms_px < 0.3
    K = res.camera.K
    assert K[0, 0] == pytest.approx(K_TRUE[0, 0], rel=5e-3)
    assert K[1, 1] == pytest.approx(K_TRUE[1, 1], rel=5e-3)
    assert K[0, 2] == pytest.approx(K_TRUE[0, 2], abs=2.0)
    assert K[1, 2] == pytest.approx(K_TRUE[1, 2], abs=2.0)
    np.testing.assert_allclose(res.camera.dist[:2], D_TRUE[:2], atol=0.02)
    assert res.camera.dist[4] == 0.0  # k3 held, as ROS does by default


SQUARE = 0.05  # as in conftest's board_truth


def test_too_few_views_is_a_clear_error(views):
    blank = [np.full((480, 640), 255, np.uint8)] * 6
    # how many of the three real views OpenCV finds depends on its version (4.10 vs 5.1)
    with pytest.raises(CalibrationError, match=r"only [0-3] of 9 images .* need at least 5"):
        calibrate(views[:3] + blank, (7, 10), SQUARE)


def test_wrong_board_size_finds_nothing(views):
    with pytest.raises(CalibrationError, match="only 0 of"):
        calibrate(views[:5], (8, 10), SQUARE)


def test_non_image_files_and_mixed_sizes(views, tmp_path):
    txt = tmp_path / "notes.png"
    txt.write_text("not an image")
    with pytest.raises(ImageError, match="not an image"):
        calibrate([txt], (7, 10), SQUARE)
    with pytest.raises(ImageError, match="no such image"):
        calibrate([tmp_path / "missing.png"], (7, 10), SQUARE)
    with pytest.raises(CalibrationError, match="640x480"):
        calibrate([views[0], views[1][:240, :320]], (7, 10), SQUARE)
