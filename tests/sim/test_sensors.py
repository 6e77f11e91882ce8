"""Sensor models of every loop (world ENU / body FLU) against independent computations,
seeded; the suite that runs them at PX4's rates."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from qr01.config import VehicleConfig, override
from qr01.config.schema import Px4SensorNoise
from qr01.sim.sensors import (
    BaroModel,
    GaussMarkovBias,
    GpsModel,
    ImuModel,
    MagModel,
    enu_to_geodetic,
    field_ned_gauss,
    isa_pressure_pa,
)

DT = 0.004


def test_imu_white_noise_matches_the_density():
    noise = Px4SensorNoise()
    imu = ImuModel(noise, np.random.default_rng(1))
    samples = [imu.measure([0, 0, 9.81], [0, 0, 0], DT) for _ in range(20000)]
    acc = np.array([a for a, _ in samples])
    gyro = np.array([g for _, g in samples])
    # Gazebo: sigma per sample = density / sqrt(dt)
    assert gyro.std(0) == pytest.approx([0.0008726646 / math.sqrt(DT)] * 3, rel=0.03)
    assert acc.std(0) == pytest.approx([0.00637 / math.sqrt(DT)] * 3, rel=0.03)
    assert acc.mean(0) == pytest.approx([0, 0, 9.81], abs=0.005)


def test_turn_on_bias_and_random_walk():
    noise = Px4SensorNoise(
        gyro_turn_on_bias_sigma_radps=0.01,
        gyro_random_walk_radps2_per_sqrt_hz=0.002,
        gyro_bias_correlation_time_s=5.0,
        gyro_noise_density_radps_per_sqrt_hz=0.0,
    )
    biases = np.array(
        [ImuModel(noise, np.random.default_rng(s)).gyro_bias.value for s in range(2000)]
    )
    assert biases.std() == pytest.approx(0.01, rel=0.05)  # turn-on bias sigma
    # stationary Gauss-Markov: var = sigma^2 tau / 2, independent of dt
    b = GaussMarkovBias(0.002, 5.0, 0.0, np.random.default_rng(3))
    trace = np.array([b.step(0.05) for _ in range(40000)])[2000:]
    assert trace.std() == pytest.approx(0.002 * math.sqrt(5.0 / 2.0), rel=0.1)
    lag = round(5.0 / 0.05)
    corr = np.mean(trace[lag:, 0] * trace[:-lag, 0]) / trace[:, 0].var()
    assert corr == pytest.approx(math.exp(-1.0), abs=0.15)  # correlation e^-1 after tau


def test_noise_off_passes_truth():
    imu = ImuModel(
        Px4SensorNoise(gyro_turn_on_bias_sigma_radps=0.1), np.random.default_rng(0), False
    )
    acc, gyro = imu.measure([1.0, 2.0, 3.0], [0.1, 0.2, 0.3], DT)
    assert acc.tolist() == [1.0, 2.0, 3.0] and gyro.tolist() == [0.1, 0.2, 0.3]


def test_field_components():
    n, e, d = field_ned_gauss(3.55, 63.52, 0.4836)
    assert math.hypot(n, e, d) == pytest.approx(0.4836)
    assert math.degrees(math.atan2(e, n)) == pytest.approx(3.55)
    assert math.degrees(math.atan2(d, math.hypot(n, e))) == pytest.approx(63.52)


def test_mag_noise_and_bias(cfg: VehicleConfig):
    mag = MagModel(cfg.px4, np.random.default_rng(2))
    level_east = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # yaw 90 ENU
    truth = mag.truth(level_east)
    n, e, d = mag.field_ned
    # yaw 90 deg in ENU heads north: body x (forward) = north, y (left) = west, z (up) = up
    assert truth == pytest.approx([n, -e, -d])
    reads = np.array([mag.measure(level_east, 0.01) for _ in range(5000)])
    assert (reads - truth).std(0) == pytest.approx([0.4e-3 / math.sqrt(0.01)] * 3, rel=0.1)


def test_baro_is_the_standard_atmosphere():
    baro = BaroModel(Px4SensorNoise(baro_noise_pa=0.0), np.random.default_rng(0), 9.81)
    for h in (0.0, 488.0, 1500.0):
        s = baro.measure(h, 0.02)
        # independent: p0 (1 - L h / T0)^(g M / (R L)), g M / (R L) = 5.25588
        assert s.abs_pressure_hpa == pytest.approx(
            1013.25 * (1 - 0.0065 * h / 288.15) ** 5.25588, abs=0.01
        )
        assert s.temperature_c == pytest.approx(15.0 - 0.0065 * h)
        assert s.pressure_alt_m == pytest.approx(h)
    assert isa_pressure_pa(0.0) == 101325.0


def test_baro_noise_and_drift():
    noise = Px4SensorNoise(baro_noise_pa=1.0, baro_drift_pa_per_s=0.5)
    baro = BaroModel(noise, np.random.default_rng(4), 9.81)
    p = np.array([baro.measure(0.0, 0.02).abs_pressure_hpa * 100.0 for _ in range(5000)])
    drift = 0.5 * 0.02 * np.arange(1, 5001)
    resid = p - 101325.0 - drift
    assert resid.std() == pytest.approx(1.0, rel=0.05) and abs(resid.mean()) < 0.05
    # the pressure altitude carries the same error, as altitude: ~8.4 m per hPa at sea level
    s = baro.measure(0.0, 0.02)
    err_pa = s.abs_pressure_hpa * 100.0 - 101325.0
    assert s.pressure_alt_m == pytest.approx(-err_pa / (9.81 * 1.225), rel=1e-6)


def _project(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    """PX4 lib/geo MapProjection::project (forward), written out independently."""
    r = 6371000.0
    la0, lo0, la, lo = (math.radians(v) for v in (lat0, lon0, lat, lon))
    cos_d = math.sin(la0) * math.sin(la) + math.cos(la0) * math.cos(la) * math.cos(lo - lo0)
    c = math.acos(max(-1.0, min(1.0, cos_d)))
    k = c / math.sin(c) if abs(c) > 0 else 1.0
    north = k * (math.cos(la0) * math.sin(la) - math.sin(la0) * math.cos(la) * math.cos(lo - lo0))
    east = k * math.cos(la) * math.sin(lo - lo0)
    return north * r, east * r


def test_enu_to_geodetic_round_trips_through_px4_projection():
    lat0, lon0 = 47.397742, 8.545594
    for east, north in ((0.0, 0.0), (3.0, 0.0), (-120.0, 45.0), (2500.0, -1800.0)):
        lat, lon, alt = enu_to_geodetic([east, north, 2.5], lat0, lon0, 488.0)
        n, e = _project(lat0, lon0, lat, lon)
        assert (n, e) == pytest.approx((north, east), abs=1e-6)
        assert alt == 490.5


def test_gps_statistics_follow_gazebo(cfg: VehicleConfig):
    gps = GpsModel(cfg.px4, np.random.default_rng(5))
    fixes = []
    for k in range(25000):  # 100 s at 250 Hz
        gps.propagate(DT)
        if k % 25 == 0:
            fixes.append(gps.measure([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]))
    vel = np.array([f.velocity_enu_mps for f in fixes])
    assert vel.std(0) == pytest.approx([0.2 * math.sqrt(DT)] * 2 + [0.4 * math.sqrt(DT)], rel=0.1)
    # Gazebo's bias: b += rw sqrt(dt) n dt - b / 60 per tick; stationary sigma from that law
    a = 1.0 - 1.0 / 60.0
    sigma_xy = 2.0 * DT**1.5 / math.sqrt(1.0 - a * a)
    alt = np.array([f.position_enu_m[2] for f in fixes]) - 1.0
    assert alt.std() == pytest.approx(2.0 * sigma_xy, rel=0.15)  # z walk is twice xy's
    assert alt.std() < 0.01  # Gazebo's GPS is nearly perfect: millimetres


def test_gps_off_is_exact(cfg: VehicleConfig):
    quiet = override(cfg, px4={"noise": {"enabled": False}})
    gps = GpsModel(quiet.px4, np.random.default_rng(0), enabled=False)
    gps.propagate(DT)
    fix = gps.measure([3.0, 4.0, 5.0], [1.0, 2.0, -0.5])
    assert fix.position_enu_m.tolist() == [3.0, 4.0, 5.0]
    assert fix.velocity_enu_mps.tolist() == [1.0, 2.0, -0.5]
    # course from north clockwise: 1 m/s east, 2 m/s north
    assert fix.course_deg == pytest.approx(math.degrees(math.atan2(1.0, 2.0)))
    assert fix.ground_speed_mps == pytest.approx(math.sqrt(5.0))


def test_the_imu_integrates_to_the_simulated_velocity_while_the_legs_swing(cfg):
    """The IMU of the PX4 bridge and of the in-process estimator (TrajectoryImu): hovering
    while the linkage gear swings its legs, the specific force it reports, rotated to the world
    and with gravity added back, integrates to the base's velocity change (what an EKF does
    with it). MuJoCo's accelerometer of the same run reads the acceleration at the tick's end
    instead: measured here 0.14 m/s^2 off the tick's mean (median), 2.0 (p95) and 250 (max, at
    the servo's reversals), which PX4 would take as the whole 4 ms."""
    from qr01.geometry import GRAVITY_MPS2, quat_to_matrix
    from qr01.sim.sensors import TrajectoryImu
    from qr01.sim.simulator import Simulator, airframe_of
    from qr01.world import Scenario

    sim = Simulator(cfg, Scenario(planes=()), "linkage")
    sim.reset(position_m=(0.0, 0.0, 2.0))
    hover = airframe_of(sim).mass_kg * GRAVITY_MPS2 / 4
    imu, dt, n = TrajectoryImu(), 2 * sim.timestep_s, 150
    accel = sim.data.sensor("accel").data
    _, v0, q, _ = sim.state_lists()
    imu.sample(v0, q, dt)
    dv_imu, dv_mujoco = np.zeros(3), np.zeros(3)
    for k in range(n):
        sim.set_servo_target(0.5 if (k // 25) % 2 else -0.5)  # swing every 50 ms
        sim.set_rotor_thrusts([hover] * 4)
        R0 = quat_to_matrix(sim.state_lists()[2])
        sim.step(2)
        _, v, q, _ = sim.state_lists()
        f_flu, _ = imu.sample(v, q, dt)
        g = np.array([0.0, 0.0, GRAVITY_MPS2])
        dv_imu += (R0 @ np.asarray(f_flu) - g) * dt
        mujoco.mj_forward(sim.model, sim.data)
        dv_mujoco += (quat_to_matrix(q) @ accel - g) * dt
    truth = np.asarray(sim.state_lists()[1]) - np.asarray(v0)
    assert abs(sim.servo_angle_rad) > 0.1  # the legs did swing
    assert np.linalg.norm(dv_imu - truth) < 1e-9
    print("MuJoCo accelerometer integrated, error (m/s):", np.linalg.norm(dv_mujoco - truth))


def test_the_suite_samples_at_px4s_rates_and_one_seed_gives_one_stream(cfg: VehicleConfig):
    """The world's sensors: 100 s on the 4 ms tick give PX4's configured rates (baro 50 Hz,
    mag 100 Hz, GPS 10 Hz) to the sample, the same readings for the same seed, and the
    vision modes' inertial-only suite the same IMU and barometer as the full one (one
    generator per sensor: GPS and magnetometer off change nobody else's draws)."""
    from qr01.sim.sensor_suite import SensorSuite

    state = ([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    level = np.eye(3)

    def run(sensors: set[str], seed: int = 7) -> list:
        suite = SensorSuite(cfg, seed, DT, 9.81, sensors)
        return [suite.sample(k * 4000, state, level) for k in range(25000)]

    full = run({"imu", "baro", "mag", "gps"})
    fields = ("baro", "mag_flu_gauss", "gps")
    counts = [sum(getattr(r, f) is not None for r in full) for f in fields]
    assert counts == [50 * 100, 100 * 100, 10 * 100]
    again = run({"imu", "baro", "mag", "gps"})
    assert [r.accel_flu_mps2 for r in again] == [r.accel_flu_mps2 for r in full]
    inertial = run({"imu", "baro"})
    assert [r.gyro_flu_radps for r in inertial] == [r.gyro_flu_radps for r in full]
    assert [r.baro for r in inertial] == [r.baro for r in full]
    assert all(r.gps is None and r.mag_flu_gauss is None for r in inertial)
    other = run({"imu", "baro"}, seed=8)
    assert other[0].accel_flu_mps2 != full[0].accel_flu_mps2
    # at rest level the accelerometer reads +g up in FLU (PX4 reads -g along FRD's z)
    assert np.mean([r.accel_flu_mps2[2] for r in full]) == pytest.approx(9.81, abs=0.01)
    with pytest.raises(ValueError, match="sensors must be among"):
        SensorSuite(cfg, 0, DT, 9.81, {"lidar"})
