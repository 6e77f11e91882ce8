"""Vision poses packed for PX4 (VISION_POSITION_ESTIMATE, ODOMETRY): frames and covariance."""

from __future__ import annotations

import math
import os
from types import SimpleNamespace

import numpy as np
import pytest

from qr01.geometry import (
    euler_zyx,
    quat_from_matrix,
    quat_from_rotvec,
    quat_to_matrix,
    rotvec_to_matrix,
)
from qr01.hw.frames import quat_enu_flu_to_ned_frd, yaw_enu_to_ned
from qr01.hw.vision_link import (
    covariance_enu_to_mavlink,
    ekf2_vision_parameters,
    odometry_message,
    pose_result_messages,
    vision_position_estimate,
)

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

POS = np.array([1.5, -2.0, 1.2])  # east, north, up
YAW = math.radians(30.0)
Q = (math.cos(YAW / 2), 0.0, 0.0, math.sin(YAW / 2))  # nose 30 deg left of east


def _roundtrip(msg):
    """Encode with a MAVLink 2 link and parse it back."""
    link = mavlink.MAVLink(None, srcSystem=1, srcComponent=197)
    buf = msg.pack(link)
    return link.parse_char(buf)


def test_vision_position_estimate_is_ned_frd():
    msg = _roundtrip(vision_position_estimate(123_456_789, POS, Q))
    assert msg.get_type() == "VISION_POSITION_ESTIMATE" and msg.usec == 123_456_789
    np.testing.assert_allclose([msg.x, msg.y, msg.z], [-2.0, 1.5, -1.2], atol=1e-6)
    assert msg.yaw == pytest.approx(yaw_enu_to_ned(YAW), abs=1e-6)  # 60 deg from north
    assert abs(msg.roll) < 1e-6 and abs(msg.pitch) < 1e-6
    assert all(math.isnan(c) for c in msg.covariance)  # unknown


def test_a_tilted_pose_gives_px4s_euler_angles():
    q = quat_from_rotvec((0.1, -0.2, 0.4))
    msg = vision_position_estimate(0, POS, q)
    roll, pitch, yaw = euler_zyx(quat_enu_flu_to_ned_frd(q))
    assert (msg.roll, msg.pitch, msg.yaw) == pytest.approx((roll, pitch, yaw), abs=1e-6)
    # and those angles rebuild the NED attitude
    R = (
        rotvec_to_matrix([0, 0, yaw])
        @ rotvec_to_matrix([0, pitch, 0])
        @ rotvec_to_matrix([roll, 0, 0])
    )
    np.testing.assert_allclose(R, quat_to_matrix(quat_enu_flu_to_ned_frd(q)), atol=1e-9)


def test_covariance_goes_to_ned_and_euler_angles():
    cov = np.diag([1.0, 4.0, 9.0, 0.01, 0.04, 0.09])  # ENU x, y, z; rotation about ENU x, y, z
    level_north = quat_enu_flu_to_ned_frd((math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)))
    ut = covariance_enu_to_mavlink(cov, level_north)
    assert len(ut) == 21
    # diagonal at PX4's indices: north = ENU y, east = ENU x, down = -up
    assert (ut[0], ut[6], ut[11]) == pytest.approx((4.0, 1.0, 9.0))
    # nose north: roll is about north (ENU y), pitch about east (ENU x), yaw about down
    assert (ut[15], ut[18], ut[20]) == pytest.approx((0.04, 0.01, 0.09))


def test_covariance_is_exact_to_first_order_for_any_attitude():
    """Push random small world-frame rotations through the Euler angles: their sample
    covariance matches the converted one."""
    rng = np.random.default_rng(0)
    q = quat_from_rotvec((0.2, -0.1, 1.1))
    s_rot = np.array([0.01, 0.02, 0.03])
    cov = np.diag(np.r_[[0.0] * 3, s_rot**2])
    ut = covariance_enu_to_mavlink(cov, quat_enu_flu_to_ned_frd(q))
    R0 = quat_to_matrix(q)
    e0 = np.array(euler_zyx(quat_enu_flu_to_ned_frd(q)))
    d = []
    for _ in range(4000):
        Rt = rotvec_to_matrix(s_rot * rng.standard_normal(3)) @ R0
        e = np.array(euler_zyx(quat_enu_flu_to_ned_frd(quat_from_matrix(Rt))))
        d.append((e - e0 + math.pi) % (2 * math.pi) - math.pi)
    sample = np.cov(np.array(d).T)
    assert (ut[15], ut[18], ut[20]) == pytest.approx(np.diag(sample), rel=0.1)


def test_odometry_frames_and_velocity_in_body_frd():
    msg = _roundtrip(
        odometry_message(10, POS, Q, np.eye(6) * 1e-4, velocity_enu_mps=(1.0, 0.0, 0.5))
    )
    assert msg.get_type() == "ODOMETRY"
    assert (msg.frame_id, msg.child_frame_id) == (
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_BODY_FRD,
    )
    assert msg.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION and msg.quality == 100
    np.testing.assert_allclose(msg.q, quat_enu_flu_to_ned_frd(Q), atol=1e-6)
    # 1 m/s east with the nose 30 deg left of east: forward cos 30, right -(-sin 30); 0.5 up
    np.testing.assert_allclose(
        [msg.vx, msg.vy, msg.vz], [math.cos(YAW), math.sin(YAW), -0.5], atol=1e-6
    )
    assert math.isnan(msg.rollspeed) and math.isnan(msg.velocity_covariance[0])
    assert msg.pose_covariance[0] == pytest.approx(1e-4)


def test_a_pose_result_gives_both_messages_in_the_local_frame():
    res = SimpleNamespace(
        valid=True,
        body_position_m=np.array([2.0, 3.0, 1.0]),
        body_quaternion_wxyz=np.array(Q),
        body_covariance=np.eye(6) * 1e-6,
    )
    vpe, odo = pose_result_messages(res, 5, map_origin_enu_m=(-1.0, -1.0, 0.0))
    np.testing.assert_allclose([vpe.x, vpe.y, vpe.z], [2.0, 1.0, -1.0], atol=1e-6)
    assert odo.x == pytest.approx(2.0)
    assert pose_result_messages(SimpleNamespace(valid=False), 5) is None


def test_ekf2_parameters_match_the_simulated_estimator(cfg):
    p = ekf2_vision_parameters(cfg, com_body_m=(0.01, 0.0, -0.02))
    assert p["EKF2_EV_CTRL"] == 11 and p["EKF2_EV_NOISE_MD"] == 0
    assert p["EKF2_EVP_NOISE"] == cfg.estimator.ev_pos_noise_m
    # the body origin from the CoG in FRD: (-0.01, 0, +0.02) FLU -> (-0.01, 0, -0.02) FRD
    assert (p["EKF2_EV_POS_X"], p["EKF2_EV_POS_Y"], p["EKF2_EV_POS_Z"]) == pytest.approx(
        (-0.01, 0.0, -0.02)
    )
