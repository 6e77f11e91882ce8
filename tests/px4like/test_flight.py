"""The PX4-like cascade on the simulated vehicle: step responses, yaw, attitude math."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qr01.geometry import quat_from_matrix, quat_mul, quat_to_matrix
from qr01.ports import PositionSetpoint
from qr01.px4like.flight import FlightController, FlightGains, body_z_to_attitude
from qr01.sim.model import hover_thrust_n
from qr01.sim.px4_airframe import airframe_params
from qr01.sim.simulator import Simulator, airframe_of
from qr01.world import Scenario

DT = 0.004


def _step_response(cfg, axis: int, amp: float, yaw: float = 0.0, seconds: float = 10.0):
    sim = Simulator(cfg, Scenario(planes=()), "kinematic")
    fc = FlightController(airframe_of(sim), FlightGains.from_config(cfg.flight), position_every=5)
    sim.reset(position_m=(0.0, 0.0, 2.0), thrust_n=hover_thrust_n(sim.model))
    sp = PositionSetpoint(np.array([0.0, 0.0, 2.0]), yaw)
    sp.position_m[axis] += amp
    t, y, yaws = [], [], []
    for _ in range(round(seconds / DT)):
        p, v, q, w = sim.state_lists()
        sim.set_rotor_thrusts(fc.update(sp, p, v, q, w, DT))
        sim.step(2)
        t.append(sim.time_s)
        y.append((p[axis] - (2.0 if axis == 2 else 0.0)) / amp)
        yaws.append(sim.odometry().yaw_rad)
    return np.array(t), np.array(y), np.array(yaws)


def _settling_time(t, y, band=0.05):
    outside = np.flatnonzero(np.abs(y - 1.0) > band)
    return t[outside[-1]] if len(outside) else 0.0


def test_altitude_step(cfg):
    t, y, _ = _step_response(cfg, 2, 1.0)
    assert y.max() - 1.0 < 0.05  # PX4's MPC_Z_P = 1 /s: first-order-like, no overshoot
    assert _settling_time(t, y) < 4.0
    assert abs(y[-1] - 1.0) < 0.01


@pytest.mark.parametrize(("axis", "amp"), [(0, 1.0), (1, -1.5)])
def test_horizontal_step(cfg, axis, amp):
    t, y, _ = _step_response(cfg, axis, amp)
    assert 0.0 < y.max() - 1.0 < 0.15
    assert _settling_time(t, y) < 6.0
    assert abs(y[-1] - 1.0) < 0.01


def test_yaw_step_is_rate_limited_and_converges(cfg):
    t, _, yaw = _step_response(cfg, 2, 0.01, yaw=math.radians(90.0), seconds=6.0)
    rate = np.max(np.abs(np.diff(yaw) / np.diff(t)))
    assert rate <= math.radians(200.0) * 1.05  # MC_YAWRATE_MAX
    assert math.degrees(yaw[-1]) == pytest.approx(90.0, abs=1.0)


def test_yaw_ramp_lags_as_the_px4_airframe_attitude_gain(cfg):
    """The mission slews its yaw set-point at MPC_YAWRAUTO_MAX and sends no yaw rate, so
    neither autopilot has a yaw-rate feed-forward (PX4: YAW_RATE_IGNORE -> yawspeed NaN -> 0 in
    PositionControl). A P attitude loop over a rate loop with integral action then lags a ramp
    by rate / K in steady state, K the yaw gain MC_YAW_P (PX4 divides it by MC_YAW_WEIGHT and
    the yaw error is weighted by it). K must be the one the PX4 SITL airframe sets: with
    PX4's default 2.8 in process against the airframe's 4.0 the lag was 16 deg, not 11."""
    params = {p.name: p.value for p in airframe_params(cfg)}
    assert params["MC_YAW_P"] == 4.0  # PX4's airframe 4052_holybro_qav250, this vehicle
    sim = Simulator(cfg, Scenario(planes=()), "kinematic")
    fc = FlightController(airframe_of(sim), FlightGains.from_config(cfg.flight), position_every=5)
    sim.reset(position_m=(0.0, 0.0, 2.0), thrust_n=hover_thrust_n(sim.model))
    rate = math.radians(cfg.flight.yaw_rate_auto_max_dps)
    lag = []
    for k in range(round(4.0 / DT)):
        yaw_sp = rate * k * DT
        p, v, q, w = sim.state_lists()
        sp = PositionSetpoint(np.array([0.0, 0.0, 2.0]), math.remainder(yaw_sp, math.tau))
        sim.set_rotor_thrusts(fc.update(sp, p, v, q, w, DT))
        sim.step(2)
        lag.append(math.remainder(yaw_sp - sim.odometry().yaw_rad, math.tau))
    steady = math.degrees(float(np.mean(lag[-round(1.5 / DT) :])))
    expected = math.degrees(rate / params["MC_YAW_P"])
    assert steady == pytest.approx(expected, rel=0.08)


def test_hover_holds_position(cfg):
    _, y, _ = _step_response(cfg, 2, 1e-3, seconds=4.0)
    assert np.max(np.abs(y * 1e-3)) < 0.002  # within 2 mm of the set-point


unit = st.floats(-1.0, 1.0)


@settings(max_examples=80, deadline=None)
@given(x=unit, y=unit, z=st.floats(0.2, 1.0), yaw=st.floats(-math.pi, math.pi))
def test_body_z_to_attitude(x, y, z, yaw):
    """The attitude has the requested thrust axis and the heading's y axis horizontal."""
    bz = np.array([x, y, z]) / np.linalg.norm([x, y, z])
    r = quat_to_matrix(body_z_to_attitude(tuple(bz), yaw))
    np.testing.assert_allclose(r[:, 2], bz, atol=1e-9)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
    y_heading = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    assert abs(r[:, 0] @ y_heading) < 1e-9  # body x in the heading's vertical plane (PX4)
    heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    assert r[:, 0] @ heading > 0.0


@settings(max_examples=50, deadline=None)
@given(
    q=st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1)
)
def test_quaternion_matrix_round_trip(q):
    q = np.array(q) / np.linalg.norm(q)
    back = np.array(quat_from_matrix(quat_to_matrix(tuple(q))))
    assert min(np.linalg.norm(back - q), np.linalg.norm(back + q)) < 1e-9
    ident = quat_mul(tuple(q), (q[0], -q[1], -q[2], -q[3]))
    np.testing.assert_allclose(ident, (1, 0, 0, 0), atol=1e-12)


def test_allocation_reproduces_wrench(cfg):
    sim = Simulator(cfg, Scenario(planes=()), "kinematic")
    fc = FlightController(airframe_of(sim), FlightGains.from_config(cfg.flight))
    u = fc.allocate(6.0, (0.05, -0.03, 0.01))
    wrench = fc.air.allocation() @ np.array(u)
    np.testing.assert_allclose(wrench, [6.0, 0.05, -0.03, 0.01], atol=1e-12)
    # saturated: yaw gives way first, roll and pitch keep their share
    u = fc.allocate(27.0, (0.2, 0.0, 0.2))
    assert max(u) <= fc.air.max_thrust_n + 1e-12 and min(u) >= 0.0
    wrench = fc.air.allocation() @ np.array(u)
    assert wrench[1] == pytest.approx(0.2, rel=1e-6)
