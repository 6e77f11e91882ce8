"""The error-state EKF alone, on synthetic trajectories (no MuJoCo): propagation, updates,
gating, resets and consistency of its covariance with its errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from qr01.config.schema import EstimatorConfig
from qr01.geometry import GRAVITY_MPS2, quat_conj, quat_from_rotvec, quat_mul, quat_rotate
from qr01.px4like.estimator import Estimator, nees

IMU_HZ = 250.0
DT = 1.0 / IMU_HZ
ACC_DENSITY, GYRO_DENSITY = 0.00637, 0.00087  # the IMU model's (PX4 Gazebo) noise densities


def _matched(**kw) -> EstimatorConfig:
    """EKF2-style per-prediction noise equal to the simulated IMU's densities."""
    T = 3 * DT  # ceil(250 / 100) samples per prediction
    base = dict(
        accel_noise_mps2=ACC_DENSITY / math.sqrt(T),
        gyro_noise_radps=GYRO_DENSITY / math.sqrt(T),
        accel_bias_noise_mps3=1e-6,
        gyro_bias_noise_radps2=1e-7,
        accel_bias_init_mps2=1e-4,
        gyro_bias_init_radps=1e-5,
        angle_init_rad=1e-3,
        ev_pos_noise_m=1e-4,
        ev_ang_noise_rad=1e-4,
    )
    return EstimatorConfig(**(base | kw))


def _trajectory(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """A circle of 2 m at 0.5 rad/s, climbing slowly, nose along the path: position, velocity,
    acceleration (world ENU) and yaw."""
    w, r = 0.5, 2.0
    p = np.array([r * math.cos(w * t), r * math.sin(w * t), 1.0 + 0.05 * t])
    v = np.array([-r * w * math.sin(w * t), r * w * math.cos(w * t), 0.05])
    a = np.array([-r * w * w * math.cos(w * t), -r * w * w * math.sin(w * t), 0.0])
    return p, v, a, w * t + math.pi / 2


def _fly(
    est: Estimator,
    rng: np.random.Generator,
    seconds: float,
    fix_every: int | None,
    fix_sd: float = 0.01,
    record_every: int = 250,
    t_start: float = 0.0,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Feed noisy IMU samples (and position fixes every ``fix_every`` samples); returns
    (error, covariance) of [dp, dv, dtheta] every ``record_every`` samples."""
    out = []
    n = round(seconds * IMU_HZ)
    yaw_rate = 0.5
    for k in range(1, n + 1):
        t0 = t_start + (k - 1) * DT
        _, _, a0, yaw0 = _trajectory(t0)
        q0 = (math.cos(yaw0 / 2), 0.0, 0.0, math.sin(yaw0 / 2))
        f = quat_rotate(quat_conj(q0), (a0[0], a0[1], a0[2] + GRAVITY_MPS2))
        acc = np.asarray(f) + ACC_DENSITY / math.sqrt(DT) * rng.standard_normal(3)
        gyr = np.array([0.0, 0.0, yaw_rate]) + GYRO_DENSITY / math.sqrt(DT) * rng.standard_normal(3)
        est.predict(DT, tuple(acc), tuple(gyr))
        p, v, _, yaw = _trajectory(t_start + k * DT)
        if fix_every and k % fix_every == 0:
            z = p + fix_sd * rng.standard_normal(3)
            est.fuse_position("vision", z, fix_sd**2 * np.eye(3), t_start + k * DT)
        if k % record_every == 0:
            q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            out.append((est.error_state(p, v, q), est.P[:9, :9].copy()))
    return out


def _start(cfg: EstimatorConfig) -> Estimator:
    est = Estimator(cfg, IMU_HZ)
    p, v, _, yaw = _trajectory(0.0)
    est.initialize(0.0, p, (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), v)
    return est


def test_prediction_follows_a_noiseless_imu():
    est = _start(EstimatorConfig())
    n = round(10.0 * IMU_HZ)
    for k in range(1, n + 1):
        _, _, a0, yaw0 = _trajectory((k - 1) * DT)
        q0 = (math.cos(yaw0 / 2), 0.0, 0.0, math.sin(yaw0 / 2))
        f = quat_rotate(quat_conj(q0), (a0[0], a0[1], a0[2] + GRAVITY_MPS2))
        est.predict(DT, f, (0.0, 0.0, 0.5))
    p, v, _, yaw = _trajectory(n * DT)
    errs = est.error_state(p, v, (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
    # the specific force is held over each sample: second-order in dt
    assert np.abs(errs[:3]).max() < 0.02 and np.abs(errs[3:6]).max() < 5e-3
    assert np.abs(errs[6:]).max() < 1e-9


def test_dead_reckoning_grows_the_covariance_and_fixes_shrink_it():
    est = _start(_matched())
    rng = np.random.default_rng(1)
    _fly(est, rng, 2.0, fix_every=None)
    sd_blind = est.position_sd_m.copy()
    _fly(est, rng, 2.0, fix_every=8, t_start=2.0)
    assert np.all(est.position_sd_m < 0.5 * sd_blind)
    assert est.stats.fused["vision"] == 2 * 250 // 8 and not est.stats.rejected


def test_position_and_velocity_errors_are_consistent_with_the_covariance():
    """NEES of [dp, dv] over 40 s of fixes at 31 Hz, one sample a second: inside the two-sided
    95 % chi-square bound of its mean."""
    est = _start(_matched())
    rec = _fly(est, np.random.default_rng(2), 40.0, fix_every=8, record_every=250)[5:]
    vals = np.array([nees(e[:6], P[:6, :6]) for e, P in rec])
    n = len(vals)
    lo, hi = chi2.ppf(0.025, 6 * n) / n, chi2.ppf(0.975, 6 * n) / n
    assert lo < vals.mean() < hi, (vals.mean(), lo, hi)


def test_ekf2_defaults_are_conservative():
    """PX4's default noises are far above this IMU's: the errors are well inside the
    covariance (NEES below its chi-square upper bound), never overconfident."""
    est = _start(EstimatorConfig(ev_pos_noise_m=0.01))
    rec = _fly(est, np.random.default_rng(3), 20.0, fix_every=8)[3:]
    vals = np.array([nees(e[:6], P[:6, :6]) for e, P in rec])
    n = len(vals)
    assert vals.mean() < chi2.ppf(0.025, 6 * n) / n  # below even the lower bound


def test_yaw_fusion_pulls_the_heading():
    est = Estimator(EstimatorConfig(), IMU_HZ)
    est.initialize(0.0, (0.0, 0.0, 0.1), (1.0, 0.0, 0.0, 0.0))
    for _ in range(30):
        est.predict(DT, (0.0, 0.0, GRAVITY_MPS2), (0.0, 0.0, 0.0))
        assert est.fuse_yaw("vision_yaw", 0.2, 0.05**2)
    yaw = 2.0 * math.atan2(est.q[3], est.q[0])
    assert abs(yaw - 0.2) < 0.01


def test_mag_heading_measures_a_turned_field():
    est = Estimator(EstimatorConfig(heading_gate_sd=100.0, mag_heading_noise_rad=0.05), IMU_HZ)
    est.initialize(0.0, (0.0, 0.0, 0.1), (1.0, 0.0, 0.0, 0.0))
    field_world = np.array([0.2, 0.05, -0.43])
    true_q = quat_from_rotvec((0.0, 0.0, 0.3))
    field_body = quat_rotate(quat_conj(true_q), tuple(field_world))
    for _ in range(200):
        est.fuse_mag_heading(field_body, field_world)
    yaw = 2.0 * math.atan2(est.q[3], est.q[0])
    assert abs(yaw - 0.3) < 0.01


def test_an_outlier_is_gated_and_a_lasting_one_resets_the_position():
    est = Estimator(EstimatorConfig(), IMU_HZ)
    est.initialize(0.0, (0.0, 0.0, 0.1), (1.0, 0.0, 0.0, 0.0))
    t = 0.0
    for _ in range(10):  # settle on fixes at the origin
        est.predict(DT, (0.0, 0.0, GRAVITY_MPS2), (0.0, 0.0, 0.0))
        est.fuse_position("vision", (0.0, 0.0, 0.1), 0.01 * np.eye(3), t)
    assert not est.fuse_position("vision", (5.0, 0.0, 0.1), 0.01 * np.eye(3), t)
    assert est.stats.rejected["vision"] == 1 and abs(est.p[0]) < 0.01
    for k in range(40):  # the map was moved: 1 s of agreeing rejected fixes
        t = 0.04 * (k + 1)
        est.predict(DT, (0.0, 0.0, GRAVITY_MPS2), (0.0, 0.0, 0.0))
        est.fuse_position("vision", (5.0, 0.0, 0.1), 0.01 * np.eye(3), t)
    assert est.stats.resets == 1 and abs(est.p[0] - 5.0) < 0.05


def test_same_inputs_same_estimate():
    a, b = _start(_matched()), _start(_matched())
    ra = _fly(a, np.random.default_rng(7), 3.0, 8)
    rb = _fly(b, np.random.default_rng(7), 3.0, 8)
    for (ea, pa), (eb, pb) in zip(ra, rb, strict=True):
        np.testing.assert_array_equal(ea, eb)
        np.testing.assert_array_equal(pa, pb)


def test_vision_covariance_is_floored_at_ekf2s_noise():
    est = Estimator(EstimatorConfig(ev_pos_noise_m=0.1, gate_sd=100.0), IMU_HZ)
    est.initialize(0.0, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
    P0 = est.P[0, 0]
    est.fuse_vision((0.05, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0), 1e-12 * np.eye(6), 0.0)
    # with R floored at 0.1^2 the gain is P / (P + R), not 1
    k = P0 / (P0 + 0.01)
    assert est.p[0] == pytest.approx(0.05 * k, rel=1e-6)


def test_initialize_rejects_a_zero_quaternion():
    with pytest.raises(ValueError, match="zero"):
        Estimator(EstimatorConfig(), IMU_HZ).initialize(0.0, (0, 0, 0), (0, 0, 0, 0))


def test_quaternion_helpers_round_trip():
    from qr01.geometry import quat_to_rotvec

    r = (0.3, -0.2, 0.5)
    np.testing.assert_allclose(quat_to_rotvec(quat_from_rotvec(r)), r, atol=1e-12)
    q = quat_mul(quat_from_rotvec(r), quat_conj(quat_from_rotvec(r)))
    np.testing.assert_allclose(q, (1, 0, 0, 0), atol=1e-12)


def _hover_dead_reckoning(est: Estimator, rng: np.random.Generator, seconds: float) -> None:
    """Hover at rest, level, no aiding: IMU white noise only (the simulated IMU's densities)."""
    f_sd, w_sd = ACC_DENSITY / math.sqrt(DT), GYRO_DENSITY / math.sqrt(DT)
    for _ in range(round(seconds * IMU_HZ)):
        acc = np.array([0.0, 0.0, GRAVITY_MPS2]) + f_sd * rng.standard_normal(3)
        est.predict(DT, tuple(acc), tuple(w_sd * rng.standard_normal(3)))


def test_blind_drift_is_the_imus_own():
    """Dead-reckoning without aiding (the blind phase of a vision landing, docs/campaign.md)
    drifts as inertial error theory says the IMU's white noise makes it, no more: per
    horizontal axis the gyro's angle random walk q_g tilts the specific force g, so
    var(p(T)) = (g q_g)^2 T^5 / 20 + q_a^2 T^3 / 3 (the accelerometer's velocity random walk).
    200 flights of 3 s, both horizontal axes: the sample sd within 15 % (its own sd is 3.5 %)."""
    T, runs = 3.0, 200
    rng = np.random.default_rng(11)
    ends = []
    for _ in range(runs):
        est = Estimator(EstimatorConfig(), IMU_HZ)
        est.initialize(0.0, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
        _hover_dead_reckoning(est, rng, T)
        ends.append(est.p[:2])
    g_q = GRAVITY_MPS2 * GYRO_DENSITY
    theory = math.sqrt(g_q**2 * T**5 / 20 + ACC_DENSITY**2 * T**3 / 3)
    sd = float(np.sqrt(np.mean(np.square(ends))))
    assert abs(sd / theory - 1.0) < 0.15, (sd, theory)  # theory 0.035 m


def test_a_tilt_error_drifts_half_g_theta_t_squared():
    """The other term of the blind drift: a tilt error theta at the last fix, hovering, moves
    the estimate g theta T^2 / 2 (noiseless IMU; believed rolled by 3 mrad, level in truth,
    the estimate accelerates toward +y)."""
    theta, T = 3e-3, 3.0
    est = Estimator(EstimatorConfig(), IMU_HZ)
    est.initialize(0.0, (0.0, 0.0, 1.0), quat_from_rotvec((-theta, 0.0, 0.0)))
    for _ in range(round(T * IMU_HZ)):
        est.predict(DT, (0.0, 0.0, GRAVITY_MPS2), (0.0, 0.0, 0.0))
    expected = 0.5 * GRAVITY_MPS2 * math.sin(theta) * T**2
    assert est.p[1] == pytest.approx(expected, rel=0.01)
    assert abs(est.p[0]) < 1e-9
