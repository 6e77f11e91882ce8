"""DdsVehicle against a stand-in for PX4's uxrce_dds_client on a real DDS bus.

The stand-in is a second cyclonedds participant with PX4's topic names, types and QoS: it
publishes odometry, status and land detector at 50 Hz and answers VehicleCommand the way
PX4's commander does (ack to the sender; the state changes with it or, with ``mode_lag_s``,
a mode one commander cycle after its ack, as in PX4 main 02e73e3). Opt in with ``-m dds``
inside a loopback-only network namespace: Cyclone binds its receive sockets to every
interface (only the interface it sends on can be chosen).
"""

from __future__ import annotations

import copy
import math
import random
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from qr01.hw.dds import px4_msgs as px
from qr01.hw.dds.link import COMPANION_COMPID, COMPANION_SYSID, Bus, DdsLinkError, DdsVehicle
from qr01.ports import PositionSetpoint

pytestmark = pytest.mark.dds

ACCEPTED = px.VehicleCommandAckConstants.VEHICLE_CMD_RESULT_ACCEPTED
DENIED = px.VehicleCommandAckConstants.VEHICLE_CMD_RESULT_DENIED
ARMED = px.VehicleStatusConstants.ARMING_STATE_ARMED
DISARMED = px.VehicleStatusConstants.ARMING_STATE_DISARMED
OFFBOARD = px.VehicleStatusConstants.NAVIGATION_STATE_OFFBOARD
LOITER = px.VehicleStatusConstants.NAVIGATION_STATE_AUTO_LOITER


def _now_us() -> int:
    """The stand-in's clock (PX4's timestamps, us)."""
    return int(time.monotonic() * 1e6)


class StandInPx4:
    """PX4's side of the bus, as its uxrce_dds_client shows it."""

    def __init__(self, domain: int, namespace: str = ""):
        self.bus = Bus(domain, multicast=False, namespace=namespace)
        self.w = {k: self.bus.writer(k) for k in px.TOPIC if "/out/" in px.TOPIC[k]}
        self.r = {k: self.bus.reader(k) for k in px.TOPIC if "/in/" in px.TOPIC[k]}
        self.status = px.VehicleStatus(
            arming_state=DISARMED,
            nav_state=LOITER,
            nav_state_user_intention=LOITER,
            system_id=1,
            component_id=1,
        )
        # PX4's commander: a mode request takes effect one cycle after its ack, and the status
        # of the ack's cycle (stamped at the ack's time) still shows the old mode. None: at once
        self.mode_lag_s: float | None = None
        self._stale: tuple[float, Any] | None = None  # (until, the stale status)
        self.status.pre_flight_checks_pass = True
        self.odom = px.VehicleOdometry(
            pose_frame=1, position=[1.0, 2.0, -3.0], q=[1.0, 0.0, 0.0, 0.0], velocity_frame=1
        )
        self.commands: list[Any] = []
        self.setpoints: list[Any] = []
        self.modes: list[Any] = []
        self.answer: dict[int, int] = {}  # command -> result other than ACCEPTED
        self.silent: set[int] = set()  # commands carried out without an ack
        self.publishing = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.publishing:
                self.w[px.VehicleOdometry].write(self.odom)
                if self._stale is not None and time.monotonic() < self._stale[0]:
                    self.w[px.VehicleStatus].write(self._stale[1])  # the ack's cycle, late
                else:
                    self._stale = None
                    self.status.timestamp = _now_us()
                    self.w[px.VehicleStatus].write(self.status)
                self.w[px.VehicleLandDetected].write(px.VehicleLandDetected(landed=True))
            for c in self.r[px.VehicleCommand].take(N=16):
                self._execute(c)
            self.setpoints += self.r[px.TrajectorySetpoint].take(N=16)
            self.modes += self.r[px.OffboardControlMode].take(N=16)
            time.sleep(0.02)

    def _execute(self, c: Any) -> None:
        self.commands.append(c)
        result = self.answer.get(c.command, ACCEPTED)
        ack_us = _now_us()
        if result == ACCEPTED:
            if c.command == 400:
                self.status.arming_state = ARMED if c.param1 == 1.0 else DISARMED
            elif c.command == 176 and c.param2 == 6.0:
                if self.mode_lag_s is not None:
                    stale = copy.copy(self.status)
                    stale.timestamp = ack_us
                    self._stale = (time.monotonic() + self.mode_lag_s, stale)
                self.status.nav_state = self.status.nav_state_user_intention = OFFBOARD
        if c.command in self.silent:
            return
        self.w[px.VehicleCommandAck].write(
            px.VehicleCommandAck(
                timestamp=ack_us,
                command=c.command,
                result=result,
                target_system=c.source_system,
                target_component=c.source_component,
            )
        )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.close()


@pytest.fixture
def pair() -> Iterator[tuple[StandInPx4, DdsVehicle]]:
    domain = random.randint(100, 200)  # apart from other runs on the same loopback
    peer = StandInPx4(domain)
    link = DdsVehicle(domain, multicast=False, heartbeat_timeout_s=1.0, telemetry_timeout_s=0.5)
    try:
        link.wait_for_autopilot(30.0)
        yield peer, link
    finally:
        link.close()
        peer.close()


def _until(cond: Any, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return bool(cond())


def test_odometry_is_converted_to_enu_flu(pair: tuple[StandInPx4, DdsVehicle]) -> None:
    _, link = pair
    odom = link.odometry()
    assert odom is not None
    np.testing.assert_allclose(odom.position_m, [2.0, 1.0, 3.0])  # NED (1, 2, -3) in ENU
    # PX4's identity attitude faces north: 90 deg from east in ENU, level
    assert odom.yaw_rad == pytest.approx(math.pi / 2, abs=1e-6)
    assert odom.tilt_rad == pytest.approx(0.0, abs=1e-6)
    assert link.landed and not link.armed and link.mode == "AUTO_LOITER"


def test_arm_and_offboard_are_vehicle_commands(pair: tuple[StandInPx4, DdsVehicle]) -> None:
    peer, link = pair
    assert link.arm() and link.armed
    assert link.set_offboard(0.0) and link.offboard and link.mode == "OFFBOARD"
    arm, mode = peer.commands[0], peer.commands[-1]
    assert (arm.command, arm.param1) == (400, 1.0)
    assert (mode.command, mode.param1, mode.param2) == (176, 1.0, 6.0)
    assert (arm.source_system, arm.source_component) == (COMPANION_SYSID, COMPANION_COMPID)
    assert arm.from_external and (arm.target_system, arm.target_component) == (1, 1)
    assert link.resent == 0


def test_setpoint_reaches_px4_in_ned(pair: tuple[StandInPx4, DdsVehicle]) -> None:
    peer, link = pair
    link.send_setpoint(PositionSetpoint(np.array([1.0, 2.0, 3.0]), yaw_rad=0.0), 0.0)
    assert _until(lambda: len(peer.setpoints) > 0 and len(peer.modes) > 0)
    sp = peer.setpoints[-1]
    np.testing.assert_allclose(sp.position, [2.0, 1.0, -3.0])
    assert sp.yaw == pytest.approx(math.pi / 2)  # east, from north clockwise
    assert all(math.isnan(a) for a in sp.acceleration)
    m = peer.modes[-1]
    assert m.position and m.velocity and not m.attitude


def test_refusal_names_px4s_result(pair: tuple[StandInPx4, DdsVehicle]) -> None:
    peer, link = pair
    peer.answer[400] = DENIED
    assert not link.arm()
    assert link.refusal == "VEHICLE_CMD_RESULT_DENIED"
    assert not link.armed


def test_a_lost_ack_is_made_good_by_the_state(pair: tuple[StandInPx4, DdsVehicle]) -> None:
    peer, link = pair
    peer.silent.add(400)  # PX4's ack writer not discovered yet: the effect is the answer
    assert link.arm()
    assert link.acked_by_state == 1


def test_silence_is_a_lost_link(pair: tuple[StandInPx4, DdsVehicle]) -> None:
    peer, link = pair
    assert not link.lost
    peer.publishing = False
    assert _until(lambda: link.lost)
    assert link.lost_reason is not None
    assert "vehicle_odometry" in link.lost_reason or "nothing from PX4" in link.lost_reason
    peer.publishing = True
    time.sleep(0.3)
    assert link.lost  # latched


def test_the_status_of_the_acks_own_cycle_is_not_a_mode_change(
    pair: tuple[StandInPx4, DdsVehicle],
) -> None:
    """PX4 acks DO_SET_MODE, then publishes that cycle's status with the old mode; arriving
    after the ack it once read as "left offboard for AUTO_LOITER" and ended a real-PX4 trial."""
    peer, link = pair
    peer.mode_lag_s = 0.15  # the stale status keeps coming for 150 ms after the ack
    assert link.set_offboard(0.0)
    seen = []
    deadline = time.monotonic() + 0.4
    while time.monotonic() < deadline:
        seen.append((link.offboard, link.mode))
        time.sleep(0.005)
    assert all(s == (True, "OFFBOARD") for s in seen), sorted(set(seen))
    assert link.state.status.nav_state == OFFBOARD  # PX4's own word came after the lag


def test_a_failsafe_after_the_mode_change_is_news(pair: tuple[StandInPx4, DdsVehicle]) -> None:
    peer, link = pair
    assert link.set_offboard(0.0) and link.offboard
    peer.status.nav_state = LOITER  # the request taken (intention OFFBOARD), then a failsafe
    assert _until(lambda: not link.offboard, 5.0)
    assert link.mode == "AUTO_LOITER"


def test_a_mode_change_by_someone_else_is_news(pair: tuple[StandInPx4, DdsVehicle]) -> None:
    peer, link = pair
    assert link.set_offboard(0.0) and link.offboard
    peer.status.nav_state = peer.status.nav_state_user_intention = LOITER
    assert _until(lambda: not link.offboard, 5.0)  # once a status period younger than the ack
    assert link.mode == "AUTO_LOITER"


def test_px4_under_a_namespace_is_reached_only_there() -> None:
    """PX4 SITL instance 6 names its topics rt/px4_6/fmu/...: a link on that namespace flies
    it, a link without one (what DdsVehicle was before) hears nothing of it."""
    domain = random.randint(100, 200)
    peer = StandInPx4(domain, namespace="px4_6")
    plain = DdsVehicle(domain, multicast=False, heartbeat_timeout_s=1.0)
    spaced = DdsVehicle(domain, multicast=False, heartbeat_timeout_s=1.0, namespace="px4_6")
    try:
        spaced.wait_for_autopilot(30.0)
        assert spaced.arm() and peer.commands[-1].command == 400
        odom = spaced.odometry()
        assert odom is not None
        np.testing.assert_allclose(odom.position_m, [2.0, 1.0, 3.0])
        with pytest.raises(DdsLinkError):
            plain.wait_for_autopilot(3.0)  # spaced heard PX4 within this long already
        assert plain.odometry() is None and not plain.samples
    finally:
        plain.close()
        spaced.close()
        peer.close()
