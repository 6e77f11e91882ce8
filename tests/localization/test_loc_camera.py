"""Camera model: datasheet intrinsics, mount, projection, ROS camera_info files."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from qr01.localization.camera import (
    PinholeCamera,
    mount_rotation,
    read_camera_info,
    write_camera_info,
)
from qr01.localization.errors import CameraInfoError

# camera_calibration's ost.yaml layout (values from a made-up 640x480 calibration)
ROS_OST = """image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [503.1, 0.0, 321.7, 0.0, 502.4, 238.9, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.15, -0.26, 0.001, -0.002, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [510.0, 0.0, 322.0, 0.0, 0.0, 509.0, 239.0, 0.0, 0.0, 0.0, 1.0, 0.0]
"""


def test_default_is_the_imx219_datasheet_in_the_binned_640x480_mode(camera):
    # f = 3.04 mm, 1.12 um pixels, 3280 px across the sensor -> 640 px
    fx = 3.04e-3 / (1.12e-6 * 3280 / 640)
    assert camera.fx == pytest.approx(fx, abs=0.1)
    assert camera.fy == pytest.approx(fx, abs=0.1)
    h, v = camera.fov_deg
    # Raspberry Pi documentation: 62.2 x 48.8 deg
    assert h == pytest.approx(62.2, abs=0.5)
    assert v == pytest.approx(48.8, abs=0.5)


def test_mount_looks_down_with_the_image_top_toward_the_nose(camera):
    R = camera.R_body_cam
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-12)  # optical axis down
    np.testing.assert_allclose(R @ [0, -1, 0], [1, 0, 0], atol=1e-12)  # image up = nose
    np.testing.assert_allclose(R @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # image right = right
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert camera.t_body_cam_m[2] < 0.0


def test_mount_tilt_and_yaw():
    R = mount_rotation(0.0, 30.0)  # axis pitched from down toward the nose
    axis = R @ [0, 0, 1]
    np.testing.assert_allclose(
        axis, [math.sin(math.radians(30)), 0, -math.cos(math.radians(30))], atol=1e-12
    )
    R = mount_rotation(90.0, 0.0)  # image top toward body +y (left)
    np.testing.assert_allclose(R @ [0, -1, 0], [0, 1, 0], atol=1e-12)


def _plumb_bob(p: np.ndarray, K: np.ndarray, d: np.ndarray) -> np.ndarray:
    # Independent numpy implementation of OpenCV's plumb_bob model.
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    k1, k2, p1, p2, k3 = d
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.column_stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]])


def test_projection_matches_plumb_bob_and_undistort_inverts_it():
    K = np.array([[503.0, 0, 321.0], [0, 502.0, 239.0], [0, 0, 1]])
    d = np.array([0.15, -0.26, 0.001, -0.002, 0.01])
    cam = PinholeCamera(640, 480, K, d)
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), rng.uniform(1.0, 3.0, 50)])
    uv = cam.project(p)
    np.testing.assert_allclose(uv, _plumb_bob(p, K, d), atol=1e-6)
    ideal = cam.undistort_pixels(uv)
    np.testing.assert_allclose(ideal, _plumb_bob(p, K, np.zeros(5)), atol=1e-3)


def test_reads_ros_camera_calibration_output_and_keeps_the_mount(camera, tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_OST)
    cam = read_camera_info(p, base=camera)
    assert cam.name == "narrow_stereo"
    assert (cam.width_px, cam.height_px) == (640, 480)
    assert cam.fx == 503.1 and cam.K[1, 2] == 238.9
    np.testing.assert_allclose(cam.dist, [0.15, -0.26, 0.001, -0.002, 0.0])
    np.testing.assert_allclose(cam.R_body_cam, camera.R_body_cam)


def test_write_read_round_trip_in_ros_layout(tmp_path):
    K = np.array([[503.0, 0, 321.0], [0, 502.0, 239.0], [0, 0, 1]])
    cam = PinholeCamera(640, 480, K, np.array([0.1, -0.2, 0.0, 0.0, 0.0]), name="picam")
    p = write_camera_info(tmp_path / "c.yaml", cam)
    text = p.read_text()
    for key in (
        "image_width",
        "image_height",
        "camera_name",
        "camera_matrix",
        "distortion_model",
        "distortion_coefficients",
        "rectification_matrix",
        "projection_matrix",
    ):
        assert re.search(rf"^{key}:", text, re.M), key
    assert "distortion_model: plumb_bob" in text
    back = read_camera_info(p)
    np.testing.assert_allclose(back.K, K)
    np.testing.assert_allclose(back.dist, cam.dist)
    assert back.name == "picam"


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda s: s.replace("image_width: 640", "image_width: -1"), "image_width"),
        (lambda s: s.replace("plumb_bob", "fisheye"), "distortion_model"),
        (
            lambda s: s.replace(
                "  cols: 5\n  data: [0.15, -0.26, 0.001, -0.002, 0.0]",
                "  cols: 4\n  data: [0.15, -0.26, 0.001, -0.002]",
            ),
            "distortion_coefficients",
        ),
        (
            lambda s: s.replace(
                "data: [503.1, 0.0, 321.7, 0.0, 502.4, 238.9, 0.0, 0.0, 1.0]", "data: [1, 2]"
            ),
            "camera_matrix",
        ),
        (lambda s: s.replace("camera_matrix:", "camera_matrx:"), "camera_matrix"),
        (lambda s: "image_width: [", "not valid YAML"),
    ],
)
def test_bad_camera_info_names_the_field(tmp_path, edit, needle):
    p = tmp_path / "bad.yaml"
    p.write_text(edit(ROS_OST))
    with pytest.raises(CameraInfoError, match=re.escape(needle)):
        read_camera_info(p)


def test_missing_camera_info_file(tmp_path):
    with pytest.raises(CameraInfoError, match="cannot read"):
        read_camera_info(tmp_path / "none.yaml")
