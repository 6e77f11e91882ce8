"""Flying on an estimate: the navigation sensors, the EKF in the loop, the vision sources, the
tag map's placement, and what the logs get."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from qr01.config import override
from qr01.px4like.estimator import nees
from qr01.sim import navigation as nav
from qr01.sim.run import run_mission
from qr01.sim.sensors import enu_to_geodetic
from qr01.sim.vision import (
    MAX_MAP_AREA_M2,
    LocalizationError,
    MapPlacement,
    VisionModelSource,
    map_for_scenario,
)
from qr01.world import Plane, Scenario, thesis_world

DATA = Path(__file__).parent / "data"
ONE_PLANE = Scenario(planes=(Plane(15.0, 60.0, (3.0, 0.0, 0.4)),), seed=3)


# What the reference protects, per column: a changed controller, model or sensor moves the
# trajectory by millimetres and milliradians within a tick or two; another CPU, BLAS or SIMD
# path moves it in the 10th-13th significant digit (measured: 2e-10 relative on the tilts at
# rest, 7e-8 on a 6 um slide, between two x86_64 machines with mujoco 4.1 and 4.2). The
# tolerances sit three or more decades above the second and below the first. The discrete
# columns (phase, armed, valid zones) must match exactly: a phase one tick earlier is a change.
SERIES_ATOL = {
    "t": 1e-9,
    **dict.fromkeys(("x", "y", "z", "pad_distance_est", "leg_left", "leg_right"), 1e-5),  # m
    **dict.fromkeys(("vx", "vy", "vz"), 1e-4),  # m/s
    **dict.fromkeys(("servo_target", "servo_actual"), 1e-5),  # rad
    **dict.fromkeys(("tilt_deg", "est_slope_deg", "true_slope_deg"), 1e-4),  # deg
    "thrust_n": 1e-3,
}
ANGLE_ATOL = {"yaw": 1e-5, "yaw_sp": 1e-5, "yaw_target": 1e-5}  # rad, compared modulo 2 pi
# deg, modulo 360; the estimated aspect is ill-posed on a nearly flat estimate
ASPECT_ATOL_DEG = {"est_aspect_deg": 1e-2, "true_aspect_deg": 1e-9}
EXACT = ("n_valid", "phase", "target", "armed")
SUMMARY_REL, SUMMARY_ABS = 1e-6, 1e-9  # abs: slides are micrometres


WALL_CLOCK_KEYS = ("wall_time_s", "real_time_factor", "time_split_s")


def _wrapped(a: np.ndarray, b: np.ndarray, period: float) -> np.ndarray:
    """|a - b| modulo ``period``; NaN where exactly one of them is NaN, 0 where both are."""
    both = np.isnan(a) & np.isnan(b)
    return np.where(both, 0.0, np.abs((a - b + period / 2) % period - period / 2))


def test_truth_mode_reproduces_the_reference_run(cfg):
    """The thesis world, seed 0, flown on the truth, against the recording in tests/sim/data
    (``make references`` re-records it, for an intended change only), within tolerances that
    hold across machines: see SERIES_ATOL."""
    ref = json.loads((DATA / "truth_thesis_seed0.json").read_text())
    r = run_mission(cfg, thesis_world(0), localization="truth")
    s = json.loads(json.dumps(r.summary()))
    assert "localization" not in s
    for key in ("success", "source", "gear", "seed", "aborted"):
        assert s[key] == ref[key], key
    assert s["sim_time_s"] == pytest.approx(ref["sim_time_s"], abs=1e-9)
    assert len(s["landings"]) == len(ref["landings"])
    for got, want in zip(s["landings"], ref["landings"], strict=True):
        assert got.keys() == want.keys()
        for key, value in want.items():
            if isinstance(value, float):
                assert got[key] == pytest.approx(value, rel=SUMMARY_REL, abs=SUMMARY_ABS), key
            else:
                assert got[key] == value, key
    with np.load(DATA / "truth_thesis_seed0_series.npz") as npz:
        series = {k: npz[k] for k in npz.files}
    covered = set(SERIES_ATOL) | set(ANGLE_ATOL) | set(ASPECT_ATOL_DEG) | set(EXACT)
    assert covered == set(series), "every reference column needs a stated tolerance"
    for col, want in series.items():
        got = np.asarray(r.series[col])
        assert got.shape == want.shape, col
        if col in EXACT:
            np.testing.assert_array_equal(got, want, err_msg=col)
        elif col in ANGLE_ATOL:
            assert _wrapped(got, want, 2 * math.pi).max() <= ANGLE_ATOL[col], col
        elif col in ASPECT_ATOL_DEG:
            assert _wrapped(got, want, 360.0).max() <= ASPECT_ATOL_DEG[col], col
        else:
            np.testing.assert_allclose(got, want, rtol=0, atol=SERIES_ATOL[col], err_msg=col)


def test_a_whole_mission_is_bit_exact_twice_in_one_process(cfg):
    """Determinism where it is owed: the same machine, the same process, the same seed. One
    plane on the truth and on vision-model (the camera and sensor noise draw from the seed)."""
    for localization in ("truth", "vision-model"):
        a, b = (run_mission(cfg, ONE_PLANE, localization=localization) for _ in range(2))
        sa, sb = (
            {k: v for k, v in x.summary().items() if k not in WALL_CLOCK_KEYS} for x in (a, b)
        )
        assert json.dumps(sa) == json.dumps(sb), localization
        assert a.series.keys() == b.series.keys()
        for col in a.series:
            np.testing.assert_array_equal(a.series[col], b.series[col], err_msg=col)


@pytest.fixture(scope="module")
def vision_run(cfg, tmp_path_factory):
    """The default ``qr01 simulate``: the thesis world on vision-model, with the MCAP log."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from qr01.log.mcap_log import McapRecorder

    out = tmp_path_factory.mktemp("vision")
    rec = McapRecorder(cfg, out / "run.mcap")
    result = run_mission(cfg, thesis_world(0), localization="vision-model", observers=[rec])
    msgs: dict[str, list] = defaultdict(list)
    with (out / "run.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            msgs[channel.topic].append(decoded)
    return result, msgs


def test_vision_model_lands_the_thesis_world(vision_run):
    result, _ = vision_run
    assert all(o.landed for o in result.landings), [o.failure for o in result.landings]
    loc = result.summary()["localization"]
    assert loc["mode"] == "vision-model"
    assert 0.3 < loc["camera_poses"] / loc["camera_frames"] < 0.8  # blind near the planes
    assert loc["fused"]["vision"] == loc["camera_poses"] and not loc["rejected"]


def test_the_estimate_is_close_while_the_camera_sees_tags(vision_run):
    s = vision_run[0].series
    err = np.hypot(s["x"] - s["true_x"], s["y"] - s["true_y"])
    seeing = s["vision_valid"] == 1.0
    assert seeing.sum() > 500
    assert np.percentile(err[seeing], 95) < 0.05  # EKF2_EVP_NOISE = 0.1 m keeps it loose
    assert np.nanmax(np.abs(s["z"] - s["true_z"])) < 0.1


def test_logs_have_the_estimate_beside_the_truth(vision_run):
    result, msgs = vision_run
    s = result.series
    est = np.array(
        [[m.pose.pose.position.x, m.pose.pose.position.y] for m in msgs["/odometry/estimate"]]
    )
    true = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in msgs["/odometry"]])
    np.testing.assert_allclose(est, np.c_[s["x"], s["y"]], atol=1e-12)
    np.testing.assert_allclose(true, np.c_[s["true_x"], s["true_y"]], atol=1e-12)
    cov = np.array(msgs["/odometry/estimate"][-1].pose.covariance)
    assert cov[0] == pytest.approx(s["est_sd_x"][-1] ** 2)
    assert "/camera/image_raw/compressed" not in msgs  # only when rendering


def test_the_run_folder_plots_the_localization_error(vision_run, tmp_path):
    from qr01.log.run_folder import write_run

    files = write_run(vision_run[0], tmp_path)
    assert tmp_path / "localization_error.png" in files
    html = (tmp_path / "report.html").read_text()
    assert "Localization: estimate minus truth" in html and "vision-model" in html


def test_same_seed_same_vision_model_run(cfg):
    a = run_mission(cfg, ONE_PLANE, "kinematic", localization="vision-model")
    b = run_mission(cfg, ONE_PLANE, "kinematic", localization="vision-model")
    for col in ("x", "true_x", "vision_valid", "servo_target"):
        np.testing.assert_array_equal(a.series[col], b.series[col])
    assert a.landings == b.landings


def _matched(cfg):
    """The estimator's noise set to the simulated sensors' (the IMU's densities at the
    prediction period, the baro's 1 Pa, vision as reported), biases nearly known."""
    n, T = cfg.px4.noise, 3 / cfg.autopilot.control_hz
    return override(
        cfg,
        estimator={
            "accel_noise_mps2": n.accel_noise_density_mps2_per_sqrt_hz / math.sqrt(T),
            "gyro_noise_radps": n.gyro_noise_density_radps_per_sqrt_hz / math.sqrt(T),
            "accel_bias_noise_mps3": 1e-5,
            "gyro_bias_noise_radps2": 1e-6,
            "accel_bias_init_mps2": 1e-3,
            "gyro_bias_init_radps": 1e-4,
            "angle_init_rad": 0.01,
            "baro_noise_m": n.baro_noise_pa / (9.81 * 1.17),  # 1 Pa at the ISA density here
            "ev_pos_noise_m": 1e-5,
            "ev_ang_noise_rad": 1e-5,
        },
    )


def _nees_of_flight(cfg, monkeypatch) -> dict[str, np.ndarray]:
    """NEES of position, velocity and both, once a second in the air (armed, not landed)."""
    samples: list[tuple] = []
    step = nav.Navigation.step

    def spy(self, t, landed):
        step(self, t, landed)
        if round(t / self.dt) % round(1.0 / self.dt) == 0 and not landed and t > 2.0:
            p, v, q, _ = self.sim.state_lists()
            samples.append((self.estimator.error_state(p, v, q), self.estimator.P[:6, :6].copy()))

    monkeypatch.setattr(nav.Navigation, "step", spy)
    result = run_mission(cfg, ONE_PLANE, "kinematic", localization="vision-model")
    assert result.landings[0].landed
    out = {}
    for name, sl in (("position", slice(0, 3)), ("velocity", slice(3, 6)), ("both", slice(0, 6))):
        out[name] = np.array([nees(e[sl], P[sl, sl]) for e, P in samples])
    return out


def test_nees_on_a_simulated_flight_is_within_the_chi_square_bound(cfg, monkeypatch):
    """With the filter's noise matched to the simulated sensors, the mean NEES of position,
    velocity and both over a whole landing flight (vision in transit, blind over the plane)
    lies inside the two-sided 95 % chi-square bound, for the three tests together
    (Bonferroni: 0.05 / 3 each; one flight is one realisation, and three tests at 95 % each
    would fail one flight in seven by chance)."""
    alpha = 0.05 / 3
    for name, vals in _nees_of_flight(_matched(cfg), monkeypatch).items():
        k, n = (6 if name == "both" else 3), len(vals)
        lo, hi = chi2.ppf(alpha / 2, k * n) / n, chi2.ppf(1 - alpha / 2, k * n) / n
        assert n >= 15
        assert lo < vals.mean() < hi, (name, vals.mean(), lo, hi)


def test_nees_with_ekf2_defaults_is_conservative(cfg, monkeypatch):
    """PX4's defaults (EKF2_ACC_NOISE 0.35 m/s^2, EKF2_EVP_NOISE 0.1 m, ...) are far wider than
    these sensors: the errors sit well inside the covariance, never outside it."""
    vals = _nees_of_flight(cfg, monkeypatch)["both"]
    assert vals.mean() < chi2.ppf(0.025, 6 * len(vals)) / len(vals)


def test_gps_mode_lands(cfg):
    r = run_mission(cfg, ONE_PLANE, "kinematic", localization="gps")
    assert r.landings[0].landed, r.landings[0].failure
    loc = r.summary()["localization"]
    assert loc["fused"]["gps"] > 100 and loc["fused"]["mag"] > 50
    err = np.hypot(r.series["x"] - r.series["true_x"], r.series["y"] - r.series["true_y"])
    assert np.nanmax(err) < 0.1


def test_geodetic_round_trip():
    from qr01.sim.sensors import geodetic_to_enu

    lat0, lon0, alt0 = 47.397742, 8.545594, 488.0
    for enu in ((0.0, 0.0, 0.0), (12.5, -7.25, 3.0), (-300.0, 450.0, -2.0)):
        got = geodetic_to_enu(*enu_to_geodetic(enu, lat0, lon0, alt0), lat0, lon0, alt0)
        np.testing.assert_allclose(got, enu, atol=1e-6)


def test_unknown_mode_is_refused(cfg):
    with pytest.raises(LocalizationError, match="one of"):
        run_mission(cfg, ONE_PLANE, localization="lidar")


def test_cli_knows_the_same_modes():
    from qr01.cli import simulate

    assert simulate.LOCALIZATION_MODES == nav.LOCALIZATION_MODES
    assert simulate.DEFAULT_LOCALIZATION == nav.DEFAULT_LOCALIZATION


# ------------------------------------------------------------------------------ the map


def test_the_map_covers_the_start_and_every_plane():
    sc = thesis_world(0)
    m = map_for_scenario(sc)
    assert m.width_m * m.height_m <= MAX_MAP_AREA_M2
    for x, y in [sc.start_m[:2]] + [p.centre_m[:2] for p in sc.planes]:
        r = 0.85
        assert m.contains(np.array([x - r, x + r]), np.array([y - r, y + r])).all()
    assert m.width_m % 0.5 == 0 and m.height_m % 0.5 == 0


def test_a_scenario_too_wide_for_the_tag_family_is_refused():
    far = Scenario(planes=(Plane(10.0, 0.0, (9.0, 0.0, 0.4)), Plane(10.0, 0.0, (0.0, 9.0, 0.4))))
    with pytest.raises(LocalizationError, match="2115 codes"):
        map_for_scenario(far)
    with pytest.raises(LocalizationError):
        nav.check_scenario(far, "vision-model")
    nav.check_scenario(far, "gps")  # no map needed


def _looking_down(cfg, x: float, y: float, z: float):
    return [x, y, z], [1.0, 0.0, 0.0, 0.0]


def test_vision_model_sees_tags_only_on_the_map_and_not_through_a_plane(cfg):
    sc = Scenario(planes=(Plane(0.0, 0.0, (2.0, 2.0, 0.5), (1.6, 1.6)),))
    src = VisionModelSource(cfg, sc, MapPlacement((0.0, 0.0), 4.0, 4.0), np.random.default_rng(0))
    ok = src.measure(0.0, *_looking_down(cfg, 1.0, 1.0, 1.0))
    assert ok.valid and ok.n_tags > 10
    assert np.linalg.norm(ok.position_m - [1.0, 1.0, 1.0]) < 0.01
    assert not src.measure(0.0, *_looking_down(cfg, 2.0, 2.0, 1.2)).valid  # only the plane
    assert not src.measure(0.0, *_looking_down(cfg, 8.0, 8.0, 1.0)).valid  # off the map
    assert not src.measure(0.0, *_looking_down(cfg, 1.0, 1.0, 0.12)).valid  # on the ground
    half = src.measure(0.0, *_looking_down(cfg, 2.0, 1.1, 1.5))  # plane edge in view
    assert half.valid and half.n_tags < ok.n_tags


# ------------------------------------------------------------------------------ rendering


def test_a_rendered_frame_localizes_to_the_true_pose(cfg, tmp_path):
    """The floor texture and the MuJoCo camera agree with map.yaml: a frame rendered at a known
    pose gives that pose back through localize, to a millimetre."""
    pytest.importorskip("moms_apriltag")
    from qr01.sim.gl import RenderError
    from qr01.sim.simulator import Simulator
    from qr01.sim.vision import VisionRenderSource, floor_map

    sc = Scenario(planes=(Plane(10.0, 0.0, (1.5, 0.0, 0.4), (1.0, 1.0)),))
    tag_map, placement, texture = floor_map(sc, cache_dir=tmp_path)
    assert (tmp_path / f"{placement.width_m:g}x{placement.height_m:g}-seed0" / "map.png").exists()
    sim = Simulator(cfg, sc, "kinematic", floor_texture=texture)
    try:
        src = VisionRenderSource(cfg, sim, tag_map, placement, np.random.default_rng(0))
    except RenderError as err:
        pytest.skip(f"no OpenGL here: {err}")
    try:
        for x, y, z, yaw in ((-0.3, 0.4, 1.2, 35.0), (0.2, -0.5, 2.5, -120.0)):
            sim.reset(position_m=(x, y, z), yaw_deg=yaw)
            pos, _, quat, _ = sim.state_lists()
            fix = src.measure(0.0, pos, quat)
            assert fix.valid, fix.reason
            assert np.linalg.norm(fix.position_m - pos) < 2e-3
            yaw_est = math.degrees(2 * math.atan2(fix.quat_wxyz[3], fix.quat_wxyz[0]))
            assert abs((yaw_est - yaw + 180) % 360 - 180) < 0.1
            assert fix.image is not None and fix.image.shape == (480, 640)
    finally:
        src.close()
