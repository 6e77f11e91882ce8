"""Pose from synthetic frames: map.png warped through the camera at a known pose."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from qr01.geometry import quat_to_matrix
from qr01.localization.pose import localize
from qr01.localization.render import MapRenderer, look_down_pose
from qr01.localization.tagmap import Tag, TagMap


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra @ Rb.T) - 1) / 2
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


@pytest.mark.parametrize(
    ("x", "y", "h", "yaw", "tilt", "tilt_dir"),
    [
        (1.02, 0.97, 1.0, 0.0, 0.0, 0.0),
        (0.93, 1.08, 1.1, 37.0, 8.0, 120.0),
        (1.1, 0.9, 0.6, 200.0, 4.0, 10.0),
    ],
)
def test_pose_recovered_to_millimetres(renderer, small_map, camera, x, y, h, yaw, tilt, tilt_dir):
    R, t = look_down_pose(x, y, h, yaw, tilt, tilt_dir)
    # Independent check of the renderer's pose helper: the optical axis and its tilt.
    assert _angle_deg(R, look_down_pose(x, y, h, yaw)[0]) == pytest.approx(tilt, abs=1e-9)
    img = renderer.render(R, t, blur_px=0.7, noise_dn=2.0, rng=np.random.default_rng(1))
    res = localize(img, small_map, camera)
    assert res.valid, res.reason
    assert res.n_tags >= 4
    assert np.linalg.norm(res.position_m - t) < 2e-3
    assert _angle_deg(res.rotation_map_cam, R) < 0.05
    assert res.reprojection_rms_px < 0.5
    # Body pose through the mount, computed here: R_map_body = R R_body_cam^T.
    Rb = R @ camera.R_body_cam.T
    np.testing.assert_allclose(res.body_position_m, t - Rb @ camera.t_body_cam_m, atol=3e-3)
    assert _angle_deg(quat_to_matrix(res.body_quaternion_wxyz), Rb) < 0.05
    nose = Rb[:, 0]
    assert res.yaw_deg == pytest.approx(math.degrees(math.atan2(nose[1], nose[0])), abs=0.1)
    cov = res.covariance
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_pose_with_lens_distortion(small_map, small_png, camera):
    K = np.array([[503.0, 0, 322.0], [0, 502.0, 237.0], [0, 0, 1]])
    cam = camera.with_intrinsics(K, np.array([0.15, -0.25, 0.001, -0.001, 0.0]), 640, 480, "d")
    R, t = look_down_pose(1.0, 1.0, 1.0, 20.0, 5.0, 45.0)
    img = MapRenderer(small_map, small_png, cam).render(R, t, blur_px=0.6)
    res = localize(img, small_map, cam)
    assert res.valid, res.reason
    assert np.linalg.norm(res.position_m - t) < 2e-3
    wrong = localize(img, small_map, cam.with_intrinsics(K, np.zeros(5), 640, 480, "no dist"))
    assert not wrong.valid or np.linalg.norm(wrong.position_m - t) > 3 * np.linalg.norm(
        res.position_m - t
    )


def test_a_misplaced_tag_is_rejected(renderer, small_map, camera):
    R, t = look_down_pose(1.0, 1.0, 1.0, 15.0)
    img = renderer.render(R, t, blur_px=0.6)
    seen = localize(img, small_map, camera)
    victim = seen.tag_ids[len(seen.tag_ids) // 2]
    moved = tuple(
        Tag(a.id, a.x_m + 0.05, a.y_m, a.z_m, a.yaw_deg, a.size_m) if a.id == victim else a
        for a in small_map.tags
    )
    bad_map = TagMap(small_map.width_m, small_map.height_m, moved)
    res = localize(img, bad_map, camera)
    assert res.valid
    assert victim in res.rejected_ids and victim not in res.tag_ids
    assert np.linalg.norm(res.position_m - t) < 2e-3


def test_covariance_matches_the_scatter_over_noisy_frames(renderer, small_map, camera):
    rng = np.random.default_rng(3)
    R, t = look_down_pose(1.0, 1.0, 1.5, 10.0, 3.0, 0.0)
    errs, sds = [], []
    for _ in range(12):
        res = localize(renderer.render(R, t, blur_px=1.0, noise_dn=6.0, rng=rng), small_map, camera)
        assert res.valid
        errs.append(res.position_m - t)
        sds.append(np.sqrt(np.diag(res.covariance)[:3]))
    ratio = np.sqrt(np.mean(np.square(errs) / np.square(sds)))
    # The 0.3 px floor makes it conservative here; it must not be overconfident.
    assert 0.05 < ratio < 1.5


def test_json_fields(renderer, small_map, camera):
    R, t = look_down_pose(1.0, 1.0, 1.0)
    d = localize(renderer.render(R, t), small_map, camera).to_dict()
    for key, n in (
        ("position_m", 3),
        ("quaternion_wxyz", 4),
        ("body_position_m", 3),
        ("body_quaternion_wxyz", 4),
    ):
        assert len(d[key]) == n
    assert np.array(d["covariance"]).shape == (6, 6)
    assert {"valid", "reason", "yaw_deg", "n_tags", "tag_ids", "reprojection_rms_px"} <= set(d)
    json.dumps(d)


@pytest.mark.parametrize(
    ("image", "needle"),
    [
        (np.full((480, 640), 200, np.uint8), "no tags detected"),
        (np.random.default_rng(0).integers(0, 255, (480, 640)).astype(np.uint8), "no tags"),
        ("not an image", "not an image"),
        (np.zeros((4, 4), np.uint8), "shape"),
        (np.zeros((10, 10, 2), np.uint8), "shape"),
    ],
)
def test_no_pose_never_raises(small_map, camera, image, needle):
    res = localize(image, small_map, camera)
    assert not res.valid
    assert needle in res.reason
    d = res.to_dict()
    assert d["position_m"] == [None, None, None]
    json.dumps(d)


def test_tags_not_in_the_map_give_a_reason(renderer, small_map, camera):
    R, t = look_down_pose(1.0, 1.0, 0.6)
    img = renderer.render(R, t)
    far = (Tag(2114, 9.0, 9.0, 0.0, 0.0, 0.1),)
    res = localize(img, TagMap(10.0, 10.0, far), camera)
    assert not res.valid and "ids not in the map" in res.reason
    assert len(res.unknown_ids) >= 1


def test_color_frame_accepted(renderer, small_map, camera):
    R, t = look_down_pose(1.0, 1.0, 1.0)
    gray = renderer.render(R, t)
    res = localize(np.dstack([gray] * 3), small_map, camera)
    assert res.valid
