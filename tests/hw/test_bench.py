"""``qr01 fly --bench``: servo steps and ToF frames into a run folder that the calibrations
read, with the fake I2C sensor and gpiozero's mock pins, and against ``qr01 sim serve``."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from conftest import free_udp_port
from test_hw import FakeVL53L5CX

from qr01.calibration.servo import load_step_log
from qr01.calibration.tof import load_manifest
from qr01.hw.bench import BenchPlan, record_bench
from qr01.hw.devices import PwmServo, VL53L5CXSource


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += max(dt, 1e-4)


class _SimDevices:
    """The loopback devices as the bench sees them (devices.py API): the shaft angle arrives
    with each 15 Hz ToF frame, frame k sampled at k / 15 s and delivered ``delay(k)`` later
    on ``clock`` (which starts at 100 s), or only with the next one if ``k`` is ``late``."""

    PERIOD_S = 1.0 / 15.0
    measured_servo_rad = None

    def __init__(self, clock: FakeClock, delay, late=frozenset()):
        self.clock, self.delay, self.late, self.k = clock, delay, late, 0

    def command(self, rad):
        pass

    def _arrived(self, k: int) -> bool:
        now, period = self.clock.t - 100.0, self.PERIOD_S
        held = k in self.late and now < (k + 1) * period + self.delay(k + 1)
        return now >= k * period + self.delay(k) and not held

    def poll(self):
        from qr01.ports import ToFFrame

        newest = None
        while self._arrived(self.k):
            newest, self.k = self.k, self.k + 1
        if newest is None:
            return None
        self.measured_servo_rad = 0.01 * newest  # a shaft that moves every frame
        return ToFFrame.from_arrays(np.full(64, 500.0), np.full(64, 5), newest * self.PERIOD_S)


def test_a_simulated_shaft_angle_is_stamped_when_sampled_not_when_it_arrived(tmp_path):
    """The simulator samples the shaft with each 15 Hz ToF frame; a busy bench process
    receives some late, two at once. Each measured row must carry its sample's time on the
    bench clock (the frame's time plus the shortest delivery delay), so that the samples stay
    1/15 s apart; stamped on arrival they bunched up and servo-identify read a servo 40 %
    faster (tests/hw/test_bench.py's sim serve test, once in CI)."""
    from qr01.hw.bench import _servo_steps

    clock, delay = FakeClock(), 0.004
    # frames 5, 6 and 12 are delivered only with the next one (a stalled receiver)
    sim = _SimDevices(clock, lambda k: delay, late=frozenset({5, 6, 12}))
    rows = _servo_steps(sim, sim, BenchPlan(steps_deg=(0.0,), hold_s=1.5), clock, clock.sleep)
    t = np.array([float(r[0]) for r in rows if r[2] != ""])
    angle = np.array([float(r[2]) for r in rows if r[2] != ""])
    k = np.round(angle / 0.01)
    # every sample on its frame's time (delay 4 ms, the poll loop's 2 ms sleep): none bunched
    sampled = 100.0 + k * sim.PERIOD_S
    assert np.allclose(t - sampled, delay, atol=0.003), t - sampled


def test_step_log_times_never_decrease_when_deliveries_get_slower(tmp_path):
    """A sample is stamped with its frame's time plus the shortest delivery delay seen. When
    the machine gets busy, frames arrive later than that: a frame sampled just before a step's
    command but read just after it got a stamp before the command's row (stamped when it was
    sent), and servo-identify refused the whole log ("t_s must not decrease": the sim serve
    test under load). Rows stay in time order."""
    from qr01.calibration.servo import load_step_log
    from qr01.hw.bench import _servo_steps

    clock = FakeClock()
    sim = _SimDevices(clock, lambda k: 0.004 if k < 12 else 0.05)  # quiet first, then busy
    plan = BenchPlan(steps_deg=(0.0, 20.0, 0.0), hold_s=1.03)  # frame 15 just before a step
    rows = _servo_steps(sim, sim, plan, clock, clock.sleep)
    t = np.array([float(r[0]) for r in rows])
    assert np.all(np.diff(t) >= 0.0), np.diff(t).min()
    path = tmp_path / "servo_steps.csv"
    path.write_text("t_s,commanded_rad,measured_rad\n" + "".join(",".join(r) + "\n" for r in rows))
    assert len(load_step_log(path)[0]) == len(rows)  # servo-identify takes it


def test_records_steps_and_frames_with_the_pi_drivers(cfg, tmp_path):
    from gpiozero.pins.mock import MockFactory, MockPWMPin

    dist = np.full(64, 512)
    frames = [(dist + k, np.full(64, 5)) for k in range(2000)]  # a frame per poll
    clock = FakeClock()
    tof = VL53L5CXSource(cfg.tof, driver=FakeVL53L5CX(frames), clock=clock)
    servo = PwmServo(cfg.servo, pin_factory=MockFactory(pin_class=MockPWMPin))
    plan = BenchPlan((0.0, 30.0, -20.0), 0.05, 5, 0.5, 10.0, 90.0)
    try:
        summary = record_bench(cfg, tof, servo, tmp_path, plan, clock=clock, sleep=clock.sleep)
        summary2 = record_bench(cfg, tof, servo, tmp_path, plan, clock=clock, sleep=clock.sleep)
    finally:
        servo.close()
    assert summary["frames"] == 5 and summary2["frames_in_manifest"] == 5
    _, cmd, meas = np.loadtxt(
        tmp_path / "servo_steps.csv", delimiter=",", skiprows=1, dtype=str, ndmin=2
    ).T
    assert [float(c) for c in cmd] == pytest.approx([0.0, math.radians(30), math.radians(-20)])
    assert all(m == "" for m in meas)  # a PWM servo has no measurement: the column is the bench's
    samples = load_manifest(tmp_path / "manifest.yaml")
    assert len(samples) == 10  # the second recording appended
    assert samples[7].pose.tilt_deg == 10.0 and samples[7].pose.distance_m == 0.5
    # the frames as the driver gave them, in order (those during the steps were drained)
    d = [s.frame.distance_mm for s in samples]
    assert all(np.all(x == x[0]) for x in d)
    assert np.all(np.diff([x[0] for x in d]) > 0)


def test_bad_bench_flags_are_one_line_and_exit_2(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "qr01.cli",
            "fly",
            "--bench",
            "--devices",
            "sim",
            "--bench-steps-deg",
            "0,120",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "--bench-steps-deg" in out.stderr
    assert "Traceback" not in out.stderr


def test_bench_against_sim_serve_feeds_both_calibrations(cfg, tmp_path):
    mav, dev = free_udp_port(), free_udp_port()
    qr01 = [sys.executable, "-m", "qr01.cli"]
    server = subprocess.Popen(
        [
            *qr01,
            "sim",
            "serve",
            "--planes",
            "15:200",
            "--mavlink",
            f"udpout:127.0.0.1:{mav}",
            "--devices-port",
            str(dev),
            "--out",
            str(tmp_path / "serve"),
            "--max-time-s",
            "120",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        time.sleep(1.0)
        # the sensor above the floor at the start: the base's rest height plus the mount
        from qr01.sim.simulator import Simulator
        from qr01.world import Scenario

        height = Simulator(cfg, Scenario(planes=(), tof_noise=False)).rest_height_m()
        height += cfg.tof.position_body_m[2]
        bench = subprocess.run(
            [
                *qr01,
                "fly",
                "--bench",
                "--devices",
                "sim",
                "--devices-port",
                str(dev),
                "--bench-steps-deg",
                "0,50,-30,0",
                "--bench-hold-s",
                "1.5",
                "--bench-frames",
                "10",
                "--bench-distance-m",
                f"{height:.4f}",
                "--out",
                str(tmp_path / "bench"),
                "--json",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        server.terminate()
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
    assert bench.returncode == 0, bench.stderr
    summary = json.loads(bench.stdout)
    assert summary["frames"] == 10 and summary["servo_measured"] >= 40
    _, _, meas = load_step_log(tmp_path / "bench" / "servo_steps.csv")
    seen = np.isfinite(meas)
    # the simulated shaft followed the commands: 50 deg reached within a degree
    assert np.max(meas[seen]) == pytest.approx(math.radians(50.0), abs=math.radians(1.0))
    ident = subprocess.run(
        [*qr01, "servo-identify", str(tmp_path / "bench" / "servo_steps.csv"), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert ident.returncode == 0, ident.stderr
    limit = cfg.servo.max_torque_nm / cfg.servo.damping_nm_s_per_rad
    # 15 Hz samples of a servo pushing its legs on the floor: the speed limit within 20 %
    assert json.loads(ident.stdout)["speed_limit_rad_s"] == pytest.approx(limit, rel=0.2)
    manifest = yaml.safe_load((tmp_path / "bench" / "manifest.yaml").read_text())
    assert len(manifest["frames"]) == 10
    tof = subprocess.run(
        [*qr01, "tof-calibrate", str(tmp_path / "bench" / "manifest.yaml"), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert tof.returncode == 0, tof.stderr
