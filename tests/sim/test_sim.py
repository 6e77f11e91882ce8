"""The MuJoCo model: compiles cleanly, closes the linkage, balances hover, casts the ToF right,
stands on slopes inside the envelope and fails beyond it, and repeats itself for a seed."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from qr01.config import override
from qr01.gear.linkage import LinkageGeometry, forward
from qr01.ports import PositionSetpoint
from qr01.px4like.flight import FlightController, FlightGains
from qr01.sim.model import RAY_GEOMGROUP, build, hover_thrust_n
from qr01.sim.simulator import Simulator, airframe_of
from qr01.sim.stand import run_stand
from qr01.world import Plane, Scenario, Wind, thesis_world

GEARS = ("linkage", "kinematic")


def _modified_configs(cfg):
    yield "default", cfg
    yield "long legs", override(cfg, gear={"leg_m": 0.13})
    yield "thesis mass", override(cfg, body={"mass_source": "thesis"})
    yield "wide tof", override(cfg, tof={"fov_deg": 90.0, "range_kind": "depth"})


@pytest.mark.parametrize("gear", GEARS)
def test_models_step_without_warnings(cfg, gear):
    """Menagerie-style: every model steps with noisy controls and raises no MuJoCo warning."""
    rng = np.random.default_rng(0)
    for name, c in _modified_configs(cfg):
        m = build(c, thesis_world(1), gear)
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("hover").id)
        for _ in range(300):
            d.ctrl[:] = d.ctrl + 0.05 * rng.standard_normal(m.nu) * (m.actuator_ctrlrange[:, 1])
            d.ctrl[:] = np.clip(d.ctrl, m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1])
            mujoco.mj_step(m, d)
        assert all(w.number == 0 for w in d.warning), (name, [w.number for w in d.warning])
        assert np.all(np.isfinite(d.qpos)), name


def test_linkage_follows_design_kinematics_over_sweep(cfg):
    """Linkage gear: constraint gap < 0.1 mm and legs within 0.5 deg of the design FK."""
    sim = Simulator(cfg, Scenario(planes=()), "linkage")
    sim.reset(position_m=(0.0, 0.0, 1.0))
    sim.model.opt.gravity[:] = 0.0  # a sweep in free fall would tumble; gravity off, body free
    geom = LinkageGeometry.from_gear(cfg.gear)
    worst_gap, worst_leg = 0.0, 0.0
    for target in (-math.pi / 2, math.pi / 2, 0.0):
        sim.set_servo_target(target)
        for _ in range(400):
            sim.step()
            worst_gap = max(worst_gap, sim.linkage_violation_m())
            pose = forward(geom, sim.servo_angle_rad)
            legs = np.array(sim.leg_angles_rad)
            expected = np.array([pose.left_leg_rad, pose.right_leg_rad])
            worst_leg = max(worst_leg, float(np.max(np.abs(legs - expected))))
    assert worst_gap < 1e-4
    assert math.degrees(worst_leg) < 0.5


def test_servo_moves_at_constant_speed(cfg):
    sim = Simulator(cfg, Scenario(planes=()), "kinematic")
    sim.reset(position_m=(0.0, 0.0, 1.0))
    sim.model.opt.gravity[:] = 0.0
    sim.set_servo_target(1.0)
    sim.step(50)  # 0.1 s
    assert sim.servo_setpoint_rad == pytest.approx(cfg.servo.speed_rad_s * 0.1, rel=1e-9)
    sim.step(500)
    assert sim.servo_setpoint_rad == pytest.approx(1.0)
    assert sim.servo_angle_rad == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("gear", GEARS)
def test_hover_thrust_balances_weight(cfg, gear):
    """Held at the hover keyframe thrust the vehicle neither climbs nor sinks, and the
    thrust corresponds to the motor speed sqrt(T / k_T)."""
    sim = Simulator(cfg, Scenario(planes=()), gear)
    t_hover = hover_thrust_n(sim.model)
    total_mass = float(np.sum(sim.model.body_mass))
    assert 4 * t_hover == pytest.approx(total_mass * 9.81)
    fc = FlightController(airframe_of(sim), FlightGains.from_config(cfg.flight), position_every=5)
    sim.reset(position_m=(0.0, 0.0, 1.0), thrust_n=t_hover)
    sp = PositionSetpoint(np.array([0.0, 0.0, 1.0]))
    for _ in range(2000):
        p, v, q, w = sim.state_lists()
        sim.set_rotor_thrusts(fc.update(sp, p, v, q, w, 0.004))
        sim.step(2)
    thrusts = sim.rotor_thrusts_n
    assert thrusts.sum() == pytest.approx(total_mass * 9.81, rel=2e-3)
    omega = np.sqrt(thrusts / cfg.propulsion.thrust_coeff_n_per_rad2_s2)
    expected = math.sqrt(total_mass * 9.81 / 4 / cfg.propulsion.thrust_coeff_n_per_rad2_s2)
    assert omega.mean() == pytest.approx(expected, rel=2e-3)
    assert abs(sim.odometry().position_m[2] - 1.0) < 0.005


def test_body_rates_match_gyro(cfg):
    """Regression: a free joint's angular velocity is already in the body frame."""
    sim = Simulator(cfg, Scenario(planes=()), "kinematic")
    sim.reset(position_m=(0.0, 0.0, 2.0), yaw_deg=70.0)
    sim.data.qvel[3:6] = (0.3, -0.2, 0.5)
    mujoco.mj_forward(sim.model, sim.data)
    np.testing.assert_allclose(
        sim.odometry().angular_velocity_radps, sim.data.sensor("gyro").data, atol=1e-12
    )


def _analytic_ranges(sim, plane: Plane) -> np.ndarray:
    """Ray-plane intersection written from the zone rays alone (m, NaN = miss)."""
    rot = sim.data.xmat[sim.model.body("base").id].reshape(3, 3)
    origin = sim.data.xpos[sim.model.body("base").id] + rot @ sim.tof.zones.origin_body_m
    dirs = sim.tof.zones.rays_body @ rot.T
    n, c = plane.normal, np.asarray(plane.centre_m)
    t = ((c - origin) @ n) / (dirs @ n)
    return np.where(t > 0, t, np.nan)


@pytest.mark.parametrize(
    ("slope", "aspect", "noise"), [(0, 0, False), (20, 75, False), (15, 200, True)]
)
def test_tof_matches_analytic_plane(cfg, slope, aspect, noise):
    plane = Plane(slope, aspect, (0.0, 0.0, 0.3), (4.0, 4.0))
    c = override(cfg, tof={"noise_sigma_m": 0.004, "noise_sigma_per_m": 0.01, "dropout_prob": 0.0})
    sim = Simulator(c, Scenario(planes=(plane,), seed=3, tof_noise=noise), "kinematic")
    sim.reset(position_m=(0.1, -0.05, 1.6), yaw_deg=30.0)
    frame = sim.read_tof()
    expected = _analytic_ranges(sim, plane)
    got = frame.distance_mm / 1000.0
    assert np.all(frame.target_status == 5)
    if not noise:
        np.testing.assert_allclose(got, expected, atol=0.6e-3)  # mm rounding
    else:
        sigma = np.maximum(0.004, 0.01 * expected)
        z = (got - expected) / sigma
        assert abs(z.mean()) < 0.5 and 0.7 < z.std() < 1.3


def test_tof_sees_legs_at_servo_limit(cfg):
    """Leg shadows are physical: at -90 deg the right leg hangs in the field of view."""
    sim = Simulator(cfg, Scenario(planes=(), tof_noise=False), "kinematic")
    sim.reset(position_m=(0.0, 0.0, 1.5), servo_rad=-math.pi / 2)
    frame = sim.read_tof()
    near = (frame.distance_mm > 0) & (frame.distance_mm < 200)
    assert near.sum() >= 4
    sim.reset(position_m=(0.0, 0.0, 1.5), servo_rad=0.0)
    assert not np.any((sim.read_tof().distance_mm > 0) & (sim.read_tof().distance_mm < 200))


@pytest.mark.parametrize("servo_deg", [0.0, -90.0])
def test_tof_batched_cast_equals_one_ray_per_zone(cfg, servo_deg):
    """The sensor casts its 64 rays in one mj_multiRay call: within the sensor's range the
    same distances, bit for bit, as one mj_ray per zone with the same filters, and nothing
    within range where mj_ray finds nothing there. (mj_multiRay's cutoff only culls geoms, so
    a hit beyond it may come back: ``read`` applies the range.)"""
    plane = Plane(20.0, 75.0, (0.3, 0.0, 0.3), (1.0, 1.0))
    sim = Simulator(cfg, Scenario(planes=(plane,), seed=3, tof_noise=False), "kinematic")
    # at 3.9 m the floor is beyond the 4 m range for the outer zones only
    sim.reset(position_m=(0.0, 0.0, 3.9), yaw_deg=30.0, servo_rad=math.radians(servo_deg))
    got, origin = sim.tof.cast(sim.data)
    base = sim.model.body("base").id
    rot = sim.data.xmat[base].reshape(3, 3)
    geomid = np.zeros(1, dtype=np.int32)
    want = np.empty(len(got))
    for i, d in enumerate(sim.tof.zones.rays_body @ rot.T):
        dist = mujoco.mj_ray(sim.model, sim.data, origin, d, RAY_GEOMGROUP, 1, base, geomid)
        want[i] = dist if geomid[0] >= 0 else np.nan
    near = want <= cfg.tof.max_range_m
    np.testing.assert_array_equal(got[near], want[near])
    assert not np.any(got[~near] <= cfg.tof.max_range_m)
    # the case covers zones in and out of range, and at -90 deg a leg in the field of view
    assert 0 < near.sum() < len(got)
    if servo_deg < 0:
        assert np.nanmin(got) < 0.2


@pytest.mark.parametrize("gear", GEARS)
@pytest.mark.parametrize("slope", [0.0, 10.0, 20.0, 25.0])
def test_stands_inside_envelope(cfg, gear, slope):
    for aspect in (0.0, 90.0, 200.0, 315.0):
        res = run_stand(cfg, slope, aspect, gear)
        assert res.pads_in_contact == (True, True), (slope, aspect)
        assert res.tilt_deg < 3.0 and res.slide_m < 0.01 and not res.tipped, res


def test_fails_well_beyond_envelope(cfg):
    res = run_stand(cfg, 55.0, 30.0, "linkage")
    assert res.servo_clamped
    assert res.tipped or res.slide_m > 0.05


def _trajectory(cfg, seed: int) -> np.ndarray:
    wind = Wind(mean_mps=(1.0, 0.5, 0.0), gust_sigma_mps=0.8)
    sim = Simulator(cfg, Scenario(planes=(Plane(20, 40, (0, 0, 0.3)),), wind=wind, seed=seed))
    fc = FlightController(airframe_of(sim), FlightGains.from_config(cfg.flight), position_every=5)
    sim.reset(position_m=(0.0, 0.0, 1.2), thrust_n=hover_thrust_n(sim.model))
    sp = PositionSetpoint(np.array([0.3, 0.0, 1.0]), yaw_rad=0.4)
    out = []
    for k in range(600):
        p, v, q, w = sim.state_lists()
        sim.set_rotor_thrusts(fc.update(sp, p, v, q, w, 0.004))
        sim.step(2)
        if k % 17 == 0:
            out.append(np.concatenate([sim.data.qpos, sim.read_tof().distance_mm]))
    return np.array(out)


def test_same_seed_same_trajectory(cfg):
    a, b = _trajectory(cfg, 7), _trajectory(cfg, 7)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, _trajectory(cfg, 8))


def test_random_scenario_depends_only_on_seed_and_index():
    from qr01.world import ScenarioError, random_scenario

    a = random_scenario(5, 17, slope_deg=(0, 25), wind_mps=3.0)
    assert a == random_scenario(5, 17, slope_deg=(0, 25), wind_mps=3.0)
    assert a != random_scenario(5, 18, slope_deg=(0, 25), wind_mps=3.0)
    assert all(0.0 <= p.slope_deg <= 25.0 for p in a.planes)
    assert np.linalg.norm(a.wind.mean_mps) <= 3.0
    with pytest.raises(ScenarioError, match="slope_deg"):
        random_scenario(1, 0, slope_deg=(30, 10))


def test_plane_geometry_is_consistent():
    p = Plane(20.0, 135.0, (1.0, 2.0, 0.5))
    n = p.normal
    assert math.degrees(math.acos(n[2])) == pytest.approx(20.0)
    # downhill: the plane falls in the aspect direction
    step = 0.1 * np.array([math.cos(math.radians(135.0)), math.sin(math.radians(135.0))])
    assert p.height_at(1.0 + step[0], 2.0 + step[1]) < 0.5
    np.testing.assert_allclose(p.rotation.T @ p.rotation, np.eye(3), atol=1e-12)
    assert p.contains_xy(np.array([1.0, 2.0, 0.5]))
    outside = np.array([1.0, 2.0, 0.5]) + 0.7 * p.rotation[:, 0]  # past the 0.6 m half-side
    assert not p.contains_xy(outside)
