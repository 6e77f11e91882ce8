"""Onboard drivers behind their ports, with fakes that follow the real drivers' APIs, and the
MAVLink link against a bare pymavlink autopilot."""

from __future__ import annotations

import ctypes
import itertools
import math
import os
import time

import numpy as np
import pytest
from conftest import free_udp_port, mavlink_udpout

from qr01.hw.devices import HardwareError, PwmServo, VL53L5CXSource, pulse_width_s
from qr01.ports import PositionSetpoint, RunObserver


class _ResultsData(ctypes.Structure):
    """The layout of vl53l5cx-ctypes' VL53L5CX_ResultsData (one target per zone)."""

    _fields_ = [
        ("silicon_temp_degc", ctypes.c_int8),
        ("ambient_per_spad", ctypes.c_uint32 * 64),
        ("nb_target_detected", ctypes.c_uint8 * 64),
        ("nb_spads_enabled", ctypes.c_uint32 * 64),
        ("signal_per_spad", ctypes.c_uint32 * 64 * 1),
        ("range_sigma_mm", ctypes.c_uint16 * 64 * 1),
        ("distance_mm", ctypes.c_int16 * 64 * 1),
        ("reflectance", ctypes.c_uint8 * 64 * 1),
        ("target_status", ctypes.c_uint8 * 64 * 1),
    ]


class FakeVL53L5CX:
    """Follows ``vl53l5cx_ctypes.VL53L5CX``: resolution, frequency, ranging, data_ready,
    get_data (which raises RuntimeError on an I2C error, as the real one does)."""

    def __init__(self, frames, fail_on=()):
        self.frames, self.fail_on = list(frames), set(fail_on)
        self.calls: list[tuple] = []
        self.n = 0

    def set_resolution(self, r):
        self.calls.append(("set_resolution", r))

    def set_ranging_frequency_hz(self, hz):
        self.calls.append(("set_ranging_frequency_hz", hz))

    def start_ranging(self):
        self.calls.append(("start_ranging",))

    def data_ready(self):
        return self.n < len(self.frames)

    def get_data(self):
        self.n += 1
        if self.n - 1 in self.fail_on:
            raise RuntimeError("Error reading data.")
        dist, stat = self.frames[self.n - 1]
        d = _ResultsData()
        for i in range(64):
            d.distance_mm[0][i] = dist[i]
            d.target_status[0][i] = stat[i]
        return d


def test_vl53l5cx_source_converts_driver_arrays(cfg):
    dist = np.arange(64) * 10 + 100
    stat = np.full(64, 5)
    stat[3] = 255
    fake = FakeVL53L5CX([(dist, stat), (dist, stat)], fail_on={1})
    src = VL53L5CXSource(cfg.tof, driver=fake, clock=lambda: 12.5)
    assert ("set_resolution", 64) in fake.calls and ("set_ranging_frequency_hz", 15) in fake.calls
    f = src.poll()
    np.testing.assert_array_equal(f.distance_mm, dist)
    np.testing.assert_array_equal(f.target_status, stat)
    assert f.timestamp_s == 12.5 and f.reason is None
    bad = src.poll()  # an I2C error is data, not an exception
    assert bad.reason and "driver error" in bad.reason
    assert src.poll() is None  # nothing ready


class _Grounded:
    """A vehicle standing on the ground that never arms (the mission streams and retries)."""

    armed, landed, offboard, lost, lost_reason = False, True, False, False, None
    mode, refusal, link_report = "POSCTL", "test: not arming", None

    def odometry(self):
        from qr01.ports import Odometry

        z = np.zeros(3)
        return Odometry(0.0, z, np.array([1.0, 0.0, 0.0, 0.0]), z, z, z)

    def send_setpoint(self, sp, time_s):
        pass

    def set_offboard(self, time_s):
        return False

    def arm(self):
        return False

    def disarm(self):
        return True


class _ThreadedFake(FakeVL53L5CX):
    """The fake driver, noting which thread reads it; a read blocks like a slow bus."""

    def __init__(self, n, read_s):
        dist, stat = np.full(64, 500), np.full(64, 5)
        super().__init__([(dist, stat)] * n)
        self.read_s, self.readers = read_s, set()

    def get_data(self):
        import threading

        self.readers.add(threading.current_thread().name)
        time.sleep(self.read_s)
        return super().get_data()


class _Watch(RunObserver):
    def __init__(self):
        import threading

        self.main = threading.main_thread()
        self.frame_times, self.threads = [], set()

    def on_frame(self, t, frame, leg):
        import threading

        self.frame_times.append(frame.timestamp_s)
        self.threads.add(threading.current_thread() is self.main)

    def on_record(self, *args):
        import threading

        self.threads.add(threading.current_thread() is self.main)


def test_the_control_thread_never_reads_the_sensor_nor_writes_the_log(cfg):
    from qr01.hw.fly import fly
    from qr01.world import parse_planes

    fake = _ThreadedFake(n=10, read_s=0.05)
    watch = _Watch()

    class _Servo:
        def command(self, rad):
            pass

    res = fly(
        cfg,
        _Grounded(),
        VL53L5CXSource(cfg.tof, driver=fake),
        _Servo(),
        parse_planes("10:0"),
        max_time_s=1.5,
        observers=[watch],
    )
    assert fake.n == 10 and fake.readers == {"qr01-tof-reader"}  # never the loop's thread
    assert watch.threads == {False}  # the observers ran in the writer thread only
    # frames reach the node in order, stamped on the loop's clock when their read began
    times = watch.frame_times
    assert len(times) >= 2 and all(b > a for a, b in itertools.pairwise(times))
    o = res.onboard
    assert o["threads"] and o["tof_reader"]["frames_read"] == 10
    assert o["tof_reader"]["frames_handed"] + o["tof_reader"]["frames_superseded"] == 10
    assert all(0.0 <= t <= 1.6 for t in times) and o["frame_age_s"]["median"] >= 0.0
    assert o["log_writer"]["dropped"] == 0 and o["log_writer"]["errors"] == []
    assert res.aborted.startswith("mission took longer")


def test_a_link_lost_before_px4_was_heard_still_aborts_with_a_reason(cfg):
    """LinkLossLatch reports ``lost`` with no ``lost_reason`` while PX4 was never heard: the
    run must still end as aborted (once it ended with none, so it looked complete)."""
    from qr01.hw.fly import fly
    from qr01.world import parse_planes

    class _NeverHeard(_Grounded):
        lost, lost_reason = True, None

    class _Servo:
        def command(self, rad):
            pass

    res = fly(
        cfg,
        _NeverHeard(),
        VL53L5CXSource(cfg.tof, driver=FakeVL53L5CX([])),
        _Servo(),
        parse_planes("10:0"),
        max_time_s=5.0,
        threads=False,
    )
    assert res.aborted == "link lost"
    assert res.events[0]["what"] == "link lost"
    assert not any(a.landed for a in res.landings)


def test_a_driver_exception_in_the_reader_is_a_frame_with_a_reason(cfg):
    from qr01.hw.realtime import ToFReader

    class _Broken:
        def poll(self):
            raise ValueError("I2C callback failed")

    reader = ToFReader(_Broken(), time.monotonic)
    try:
        deadline = time.monotonic() + 10.0
        frame = None
        while frame is None and time.monotonic() < deadline:
            frame = reader.poll()
            time.sleep(0.01)
    finally:
        reader.close()
    assert frame is not None and "I2C callback failed" in frame.reason
    assert reader.errors >= 1


def test_vl53l5cx_missing_hardware_is_a_clear_error(cfg):
    with pytest.raises(HardwareError, match=r"vl53l5cx|VL53L5CX|I2C"):
        VL53L5CXSource(cfg.tof)


@pytest.mark.parametrize(("deg", "pulse_ms"), [(-90.0, 1.0), (0.0, 1.5), (90.0, 2.0), (45.0, 1.75)])
def test_pwm_mapping(cfg, deg, pulse_ms):
    pulse, clamped = pulse_width_s(cfg.servo, math.radians(deg))
    assert pulse == pytest.approx(pulse_ms * 1e-3) and not clamped


def test_pwm_clamps_and_reports(cfg):
    for bad in (math.radians(120.0), -math.radians(95.0), math.nan):
        pulse, clamped = pulse_width_s(cfg.servo, bad)
        assert clamped and 1e-3 - 1e-12 <= pulse <= 2e-3 + 1e-12
    assert pulse_width_s(cfg.servo, math.nan)[0] == pytest.approx(1.5e-3)


def test_pwm_servo_on_gpiozero_mock_pins(cfg):
    from gpiozero.pins.mock import MockFactory, MockPWMPin

    factory = MockFactory(pin_class=MockPWMPin)
    servo = PwmServo(cfg.servo, pin_factory=factory)
    try:
        pin = factory.pin(cfg.servo.gpio)
        assert pin.frequency == pytest.approx(cfg.servo.pwm_frame_hz)
        servo.command(math.radians(90.0))
        assert pin.state * 20e-3 == pytest.approx(2.0e-3, rel=1e-6)  # duty x frame = pulse
        servo.command(-math.radians(90.0))
        assert pin.state * 20e-3 == pytest.approx(1.0e-3, rel=1e-6)
        servo.command(math.radians(200.0))
        assert servo.clamped == 1 and pin.state * 20e-3 == pytest.approx(2.0e-3, rel=1e-6)
    finally:
        servo.close()


# ------------------------------------------------------------------------- MAVLink link


@pytest.fixture
def bare_px4():
    """A minimal MAVLink peer that sends PX4 heartbeats and records what it receives."""
    os.environ.setdefault("MAVLINK20", "1")

    port = free_udp_port()
    px4 = mavlink_udpout(port, source_system=1, source_component=1)
    yield px4, port
    px4.close()


def _pump(px4, seconds, received, ack=None):
    from pymavlink import mavutil

    m = mavutil.mavlink
    end = time.monotonic() + seconds
    next_hb = 0.0
    while time.monotonic() < end:
        if time.monotonic() >= next_hb:
            px4.mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 0, 0, 0)
            px4.mav.local_position_ned_send(1000, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0)
            next_hb = time.monotonic() + 0.2
        msg = px4.recv_match(blocking=True, timeout=0.01)
        if msg is not None:
            received.append((time.monotonic(), msg))
            if ack is not None and msg.get_type() == "COMMAND_LONG":
                px4.mav.command_ack_send(msg.command, ack)


def test_setpoint_stream_rate_and_frames(bare_px4):
    from qr01.hw.mavlink_link import MavlinkVehicle

    px4, port = bare_px4
    link = MavlinkVehicle(f"udpin:127.0.0.1:{port}")
    try:
        received: list = []
        _pump(px4, 0.5, received)
        link.send_setpoint(PositionSetpoint(np.array([1.0, 2.0, 3.0]), yaw_rad=0.0), 0.0)
        received.clear()
        _pump(px4, 2.0, received)
        sps = [(t, m) for t, m in received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert len(sps) / 2.0 >= 10.0  # PX4 wants > 2 Hz; we promise >= 10 Hz
        _, sp = sps[-1]
        # ENU (1 east, 2 north, 3 up) must arrive as NED (2 north, 1 east, -3 down)
        assert (sp.x, sp.y, sp.z) == pytest.approx((2.0, 1.0, -3.0))
        assert sp.yaw == pytest.approx(math.pi / 2)  # ENU yaw 0 (east) is NED yaw +90 deg
        odom = link.odometry()
        np.testing.assert_allclose(odom.position_m, [2.0, 1.0, 3.0])  # NED (1,2,-3) -> ENU
        assert any(m.get_type() == "HEARTBEAT" for _, m in received)
        assert not link.lost
    finally:
        link.close()


def test_commands_wait_for_ack(bare_px4):
    from pymavlink import mavutil

    from qr01.hw.mavlink_link import MavlinkVehicle

    px4, port = bare_px4
    link = MavlinkVehicle(f"udpin:127.0.0.1:{port}")
    try:
        import threading

        received: list = []
        t = threading.Thread(
            target=_pump, args=(px4, 3.0, received, mavutil.mavlink.MAV_RESULT_DENIED)
        )
        t.start()
        time.sleep(0.5)
        assert link.arm() is False  # denied is reported as a refusal, not success
        t.join()
        cmds = [m for _, m in received if m.get_type() == "COMMAND_LONG"]
        assert cmds and cmds[0].command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        assert cmds[0].param1 == 1.0
    finally:
        link.close()


def test_link_loss_is_detected(bare_px4):
    from qr01.hw.mavlink_link import MavlinkVehicle

    px4, port = bare_px4
    link = MavlinkVehicle(f"udpin:127.0.0.1:{port}", heartbeat_timeout_s=0.5)
    try:
        _pump(px4, 0.4, [])
        assert not link.lost
        time.sleep(0.8)  # the autopilot goes silent
        assert link.lost
    finally:
        link.close()
