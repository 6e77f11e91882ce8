"""The onboard client against what real PX4 SITL does (issue: real PX4 in the loop).

Each test is one defect seen with PX4 main (v1.17-dev) and pins the fixed behaviour: the
MAVLink client against a bare pymavlink peer that plays PX4's side, the mission against a
scripted vehicle (tests/control/test_node.py's world). The touchdown speed that PX4's land
detector needs is pinned in tests/control/test_autopilot.py.
"""

from __future__ import annotations

import math
import os
import threading
import time

import numpy as np
import pytest
from conftest import free_udp_port, loopback_udp, mavlink_udpout

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from qr01.hw.mavlink_link import (
    COMPANION_COMPID,
    COMPANION_SYSID,
    LinkError,
    MavlinkVehicle,
    px4_custom_mode,
    px4_mode_name,
)
from qr01.px4 import PX4_MAIN_MODE_AUTO, PX4_MAIN_MODE_OFFBOARD, PX4_SUB_MODE_AUTO_RTL

M = mavutil.mavlink


class Peer:
    """PX4's side: heartbeats (from any system/component asked), scripted answers."""

    def __init__(self, port: int, sysid: int = 1, compid: int = 1):
        self.conn = mavlink_udpout(port, source_system=sysid, source_component=compid)
        self.received: list = []
        self.answer = None  # callable(msg) -> None, run for every COMMAND_LONG
        self.custom_mode = 0
        self.armed = False
        self.extended = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def heartbeat(self, conn=None, mav_type=M.MAV_TYPE_QUADROTOR, armed=None):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed if armed is None else armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        (conn or self.conn).mav.heartbeat_send(
            mav_type, M.MAV_AUTOPILOT_PX4, base, self.custom_mode, M.MAV_STATE_STANDBY
        )

    def ack(self, command, result, target=(COMPANION_SYSID, COMPANION_COMPID)):
        self.conn.mav.command_ack_send(command, result, 0, 0, target[0], target[1])

    def _run(self):
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                self.heartbeat()
                self.conn.mav.local_position_ned_send(1000, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0)
                if self.extended:
                    self.conn.mav.extended_sys_state_send(0, M.MAV_LANDED_STATE_ON_GROUND)
                next_hb = time.monotonic() + 0.2
            msg = self.conn.recv_match(blocking=True, timeout=0.01)
            if msg is None:
                continue
            self.received.append(msg)
            if msg.get_type() == "COMMAND_LONG" and self.answer is not None:
                self.answer(msg)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()


@pytest.fixture
def px4():
    port = free_udp_port()
    peer = Peer(port)
    link = MavlinkVehicle(f"udpin:127.0.0.1:{port}")
    yield peer, link, port
    link.close()
    peer.close()


def _settle(link, seconds=0.6):
    time.sleep(seconds)
    return link


def test_refusals_are_shown_with_px4s_reason(px4):
    # defect 4: PX4 denies arming and says why in a STATUSTEXT; the client must show it
    peer, link, _ = px4

    def deny(msg):
        peer.ack(msg.command, M.MAV_RESULT_DENIED)
        peer.conn.mav.statustext_send(
            M.MAV_SEVERITY_CRITICAL, b"Arming denied: Resolve system health failures first"
        )

    peer.answer = deny
    _settle(link)
    assert link.arm() is False
    assert link.refusal.startswith("MAV_RESULT_DENIED")
    assert "Resolve system health failures" in link.refusal


def test_acks_for_another_system_and_in_progress_do_not_answer(px4):
    # defect 6: an ack addressed elsewhere, or IN_PROGRESS, is not the answer
    peer, link, _ = px4

    def answer(msg):
        peer.ack(msg.command, M.MAV_RESULT_ACCEPTED, target=(42, 1))  # someone else's
        peer.ack(msg.command, M.MAV_RESULT_IN_PROGRESS)
        time.sleep(0.2)
        peer.ack(msg.command, M.MAV_RESULT_DENIED)

    peer.answer = answer
    _settle(link)
    assert link.set_offboard(0.0) is False
    assert link.refusal.startswith("MAV_RESULT_DENIED")


def test_a_stale_second_ack_does_not_answer_the_next_request(px4):
    # defect 6: PX4 acks a mode change twice; the late copy must not answer the next one
    peer, link, _ = px4
    calls = []

    def answer(msg):
        calls.append(msg)
        if len(calls) == 1:
            peer.ack(msg.command, M.MAV_RESULT_ACCEPTED)
            peer.custom_mode = px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)
            time.sleep(0.05)
            peer.ack(msg.command, M.MAV_RESULT_ACCEPTED)  # the second copy, late
        # the second request is not answered at all

    peer.answer = answer
    _settle(link)
    assert link.set_offboard(0.0) is True
    time.sleep(0.3)
    assert link.set_offboard(0.0) is False and link.refusal == "no answer"


def test_only_the_chosen_autopilot_counts(px4):
    # defect 7: heartbeats from another system or a ground station change nothing
    peer, link, port = px4
    _settle(link)
    gcs = mavlink_udpout(port, source_system=255, source_component=190)
    other = mavlink_udpout(port, source_system=99, source_component=1)
    try:
        for _ in range(10):
            peer.heartbeat(gcs, mav_type=M.MAV_TYPE_GCS, armed=True)
            peer.heartbeat(other, armed=True)
            other.mav.extended_sys_state_send(0, M.MAV_LANDED_STATE_IN_AIR)
            time.sleep(0.02)
        time.sleep(0.2)
        assert link.armed is False and link.landed is True
    finally:
        gcs.close()
        other.close()


def test_landed_is_unknown_until_px4_says_so():
    # defect 8: before the first EXTENDED_SYS_STATE the vehicle is not known to be landed,
    # and the wait for the autopilot names what is missing
    port = free_udp_port()
    peer = Peer(port)
    peer.extended = False
    link = MavlinkVehicle(f"udpin:127.0.0.1:{port}")
    try:
        _settle(link)
        assert link.landed is False
        with pytest.raises(LinkError, match="EXTENDED_SYS_STATE"):
            link.wait_for_autopilot(timeout_s=0.5)
        peer.extended = True
        link.wait_for_autopilot(timeout_s=3.0)
        assert link.landed is True
    finally:
        link.close()
        peer.close()


def test_mode_names_as_px4_calls_them():
    assert px4_mode_name(px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)) == "OFFBOARD"
    assert px4_mode_name(px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_RTL)) == "AUTO.RTL"


# ------------------------------------------------------------------ the mission's side


@pytest.fixture
def scripted(cfg):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from control import test_node

    return test_node


def _fly(cfg, node, vehicle, world, scripted, seconds, on_step=None):

    from qr01.perception.zones import ZoneGeometry

    zones = ZoneGeometry.from_config(cfg.tof)
    dt = scripted.DT
    k0 = getattr(node, "_k", 0)
    for k in range(k0, k0 + round(seconds / dt)):
        t = k * dt
        frame = scripted.cast_frame(vehicle, world, zones, t) if k % 10 == 0 else None
        node.step(t, vehicle.odometry(t), frame)
        if on_step is not None:
            on_step(t)
        vehicle.step(dt)
        if node.done:
            break
    node._k = k + 1


def test_a_mode_change_qr01_did_not_ask_for_ends_the_attempt_at_once(cfg, scripted):
    # defect 2: PX4 went to a failsafe; QR01 kept streaming 5 m set-points for 240 s
    world = scripted.World(10.0, 0.0)
    vehicle = scripted.FakeVehicle(cfg, world)
    node = scripted.LandingNode(cfg, [scripted.Target(*scripted.CENTRE)], vehicle, vehicle)
    _fly(cfg, node, vehicle, world, scripted, 6.0)
    assert node.mission.phase.value in ("takeoff", "transit")
    vehicle.offboard = False  # PX4 switched to a failsafe by itself
    _fly(cfg, node, vehicle, world, scripted, 0.1)
    a = node.mission.s.attempts[0]
    assert node.done and a.outcome == "aborted" and "left offboard" in a.reason
    assert node.mission.s.ended == a.reason


def test_arming_is_retried_with_back_off_and_the_reason_kept(cfg, scripted):
    # defect 4: 91 arming attempts in 2.2 s, each refused; the reason never shown
    world = scripted.World(10.0, 0.0)
    vehicle = scripted.FakeVehicle(cfg, world)
    tries = []

    def refuse():
        tries.append(vehicle.pos.copy())
        return False

    vehicle.arm = refuse
    vehicle.refusal = "MAV_RESULT_DENIED: Arming denied: Resolve system health failures first"
    node = scripted.LandingNode(cfg, [scripted.Target(*scripted.CENTRE)], vehicle, vehicle)
    _fly(cfg, node, vehicle, world, scripted, 3.2)
    assert 3 <= len(tries) <= 4  # once a second (mission.arm_retry_s), not at 25 Hz
    assert node.mission.s.arm_refusals[-1] == vehicle.refusal


def test_arming_requests_nobody_answers_end_the_mission_with_the_reason(cfg, scripted):
    """Hardening II item 4: a signed autopilot ignores what it cannot verify; qr01 fly kept
    asking until --max-time-s (1800 s). Now mission.unanswered_requests_max in a row end it."""
    from qr01.ports import NO_ANSWER

    world = scripted.World(10.0, 0.0)
    vehicle = scripted.FakeVehicle(cfg, world)
    tries = []

    def unanswered():
        tries.append(1)
        return False

    vehicle.arm = unanswered
    vehicle.refusal = NO_ANSWER
    node = scripted.LandingNode(cfg, [scripted.Target(*scripted.CENTRE)], vehicle, vehicle)
    _fly(cfg, node, vehicle, world, scripted, 30.0)
    n = cfg.mission.unanswered_requests_max
    assert len(tries) == n and node.done
    a = node.mission.s.attempts[0]
    assert a.outcome == "aborted" and f"answered none of {n}" in a.reason


def test_no_take_off_without_tof_frames(cfg, scripted):
    # defect 8: a run took off without frames and aborted at the plane: "no plane estimate"
    import numpy as np

    world = scripted.World(10.0, 0.0)
    vehicle = scripted.FakeVehicle(cfg, world)
    node = scripted.LandingNode(cfg, [scripted.Target(*scripted.CENTRE)], vehicle, vehicle)
    for k in range(300):
        node.step(k * scripted.DT, vehicle.odometry(k * scripted.DT), None)
    assert not vehicle.armed and node.mission.phase.value == "arm"
    assert np.isfinite(vehicle.pos).all()


def test_heights_are_relative_to_where_the_vehicle_armed(cfg, scripted):
    # defect 5: PX4's local z at rest was +0.52, -0.18, -0.50 m: not the ground
    import numpy as np

    world = scripted.World(10.0, 0.0)
    vehicle = scripted.FakeVehicle(cfg, world)
    offset = np.array([0.3, -0.2, -0.5])
    inner = vehicle.odometry

    def shifted(t):
        o = inner(t)
        return type(o)(t, o.position_m + offset, *list(vars(o).values())[2:])

    vehicle.odometry = shifted
    seen = []
    send = vehicle.send_setpoint

    def record(sp, t):
        seen.append(sp.position_m.copy())
        send(type(sp)(sp.position_m - offset, sp.yaw_rad, sp.velocity_mps), t)

    vehicle.send_setpoint = record
    node = scripted.LandingNode(cfg, [scripted.Target(*scripted.CENTRE)], vehicle, vehicle)
    _fly(cfg, node, vehicle, world, scripted, 40.0)
    # the cruise set-point went out in the vehicle's frame: cruise height plus its offset
    cruise = [p for p in seen if abs(p[2] - (cfg.mission.cruise_altitude_m + offset[2])) < 1e-9]
    assert cruise, "no set-point at cruise height in the vehicle's frame"
    assert node.mission.s.frame_offset_m == pytest.approx(tuple(offset), abs=1e-3)


def test_the_frame_is_tied_only_once_the_estimate_stands_still_on_the_floor(cfg, scripted):
    # real PX4 on vision: EKF2's height ran away at 0.23 m/s while the vehicle stood on the
    # floor (a start-up velocity error learnt as an accelerometer bias), 0.29 m off at the
    # arming; a still vehicle has a still estimate, so the mission waits for one and ties its
    # frame to the estimate then
    import numpy as np

    world = scripted.World(10.0, 0.0)
    vehicle = scripted.FakeVehicle(cfg, world)
    drift_vz, settled_s = 0.23, 3.0  # EKF2's vertical drift, and when it has died out
    inner = vehicle.odometry
    arm = vehicle.arm
    armed_at: list[float] = []

    def drifting(t):
        clock[0] = t  # the node arms within the step that read this sample
        o = inner(t)
        dz = drift_vz * min(t, settled_s)
        vz = drift_vz if t < settled_s else 0.0
        pos = o.position_m + np.array([0.0, 0.0, dz])
        vel = o.velocity_mps + np.array([0.0, 0.0, vz])
        return type(o)(t, pos, o.quat_wxyz, vel, *list(vars(o).values())[4:])

    def arming():
        armed_at.append(clock[0])
        return arm()

    clock = [0.0]
    vehicle.odometry = drifting
    vehicle.arm = arming
    node = scripted.LandingNode(cfg, [scripted.Target(*scripted.CENTRE)], vehicle, vehicle)
    _fly(cfg, node, vehicle, world, scripted, 12.0)
    assert armed_at and armed_at[0] >= settled_s  # no arming request while the estimate ran
    # the frame holds the estimate's settled offset: the world's floor is the floor
    assert node.mission.s.frame_offset_m[2] == pytest.approx(drift_vz * settled_s, abs=1e-3)


def test_an_estimate_that_never_stands_still_ends_the_mission_unarmed(cfg, scripted):
    import numpy as np

    from qr01.config import override

    cfg = override(cfg, mission={"phase_timeout_s": 2.0})
    world = scripted.World(10.0, 0.0)
    vehicle = scripted.FakeVehicle(cfg, world)
    inner = vehicle.odometry

    def drifting(t):
        o = inner(t)
        pos = o.position_m + np.array([0.0, 0.0, 0.23 * t])
        vel = o.velocity_mps + np.array([0.0, 0.0, 0.23])
        return type(o)(t, pos, o.quat_wxyz, vel, *list(vars(o).values())[4:])

    vehicle.odometry = drifting
    node = scripted.LandingNode(cfg, [scripted.Target(*scripted.CENTRE)], vehicle, vehicle)
    _fly(cfg, node, vehicle, world, scripted, 8.0)
    assert node.done and not vehicle.armed
    assert node.mission.s.frame_offset_m is None  # never tied to a running estimate
    why = node.mission.s.ended
    assert why is not None and why.startswith("the estimate moves at 0.23 m/s"), why


# ------------------------------------------------------------------ link loss and bad input


def test_link_loss_is_seen_within_a_second_from_the_telemetry(px4):
    # PX4 streams its position at 30-50 Hz; heartbeats come at 1 Hz, too slow to wait for
    peer, link, _ = px4
    _settle(link)
    assert not link.lost
    peer.close()
    start = time.monotonic()
    while not link.lost and time.monotonic() - start < 3.0:
        time.sleep(0.01)
    assert time.monotonic() - start < 1.0
    assert "telemetry" in link.lost_reason


def test_a_dead_reader_thread_is_a_lost_link(px4):
    _, link, _ = px4
    _settle(link)

    def explode(*_a, **_k):
        raise ValueError("a bug, not a socket error")

    link.conn.mav.parse_buffer = explode  # what the udpin reader parses each datagram with
    time.sleep(0.3)
    assert link.lost and "reader thread died: ValueError" in link.lost_reason


def test_devices_survive_absurdly_nested_json(cfg):

    from qr01.hw.devices import SimDevices
    from qr01.sim.device_server import DeviceServer

    class Servo:
        def __init__(self):
            self.got = []

        def command(self, rad):
            self.got.append(rad)

    servo = Servo()
    server = DeviceServer(servo, 0, n_planes=1)
    client = SimDevices(port=server.port)
    attacker = loopback_udp()
    try:
        attacker.sendto(b"[" * 5000, ("127.0.0.1", server.port))
        attacker.sendto(b'{"servo_rad": ' + b"[" * 5000, ("127.0.0.1", server.port))
        client.command(0.25)
        time.sleep(0.1)
        server.poll()  # must not raise
        assert servo.got == [0.25]
        # and the client side of the channel
        attacker.sendto(b"[" * 5000, client.sock.getsockname())
        assert client.poll() is None
    finally:
        attacker.close()
        client.close()
        server.close()


def test_many_peers_on_the_udpin_port_neither_crash_nor_get_the_setpoints(px4):
    # hardening: "Set changed size during iteration" from pymavlink's peer set, and every
    # peer that sent a datagram received QR01's set-points

    import numpy as np

    from qr01.ports import PositionSetpoint

    peer, link, port = px4
    _settle(link)
    others = [loopback_udp() for _ in range(20)]
    try:
        for _ in range(30):
            for s in others:
                s.sendto(b"\xfd\x00", ("127.0.0.1", port))  # junk: enough to join the set
            link.send_setpoint(PositionSetpoint(np.array([1.0, 2.0, 3.0])), 0.0)
            time.sleep(0.01)
        time.sleep(0.3)
        assert link.error is None and not link.lost
        for s in others:
            s.setblocking(False)
            with pytest.raises(BlockingIOError):
                s.recv(4096)  # nothing was sent to a peer that is not the autopilot
        assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in peer.received)
    finally:
        for s in others:
            s.close()


def test_nobody_else_can_bind_the_udpin_port(px4):
    # a second socket with SO_REUSEADDR on 14540 took 60 % of the telemetry
    import socket

    _, _, port = px4
    thief = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    thief.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        with pytest.raises(OSError):
            thief.bind(("127.0.0.1", port))
    finally:
        thief.close()


def test_a_udpout_link_listens_on_loopback_only():
    port = free_udp_port()
    link = MavlinkVehicle(f"udpout:127.0.0.1:{port}")
    try:
        assert link.conn.port.getsockname()[0] == "127.0.0.1"
    finally:
        link.close()


def test_a_failsafe_land_after_px4_says_landed_does_not_abort_the_landing(cfg, scripted):
    """Real PX4 on AprilTag vision: the pads on the plane, PX4's land detector says landed,
    and 0.6 s later EKF2's fake position on the ground makes the local position invalid and
    PX4 switches to AUTO.LAND. The attempt is a landing (PX4 then disarms), not an abort."""
    world = scripted.World(10.0, 0.0)
    vehicle = scripted.FakeVehicle(cfg, world)
    node = scripted.LandingNode(cfg, [scripted.Target(*scripted.CENTRE)], vehicle, vehicle)
    switched = {}

    def failsafe_once_landed(t):
        if node.mission.phase.value == "touchdown" and vehicle.landed and not switched:
            switched["t"] = t
            vehicle.offboard = False  # PX4's failsafe: AUTO.LAND
        if switched and t > switched["t"] + 2.0:
            vehicle.armed = False  # COM_DISARM_LAND

    _fly(cfg, node, vehicle, world, scripted, 90.0, on_step=failsafe_once_landed)
    a = node.mission.s.attempts[0]
    assert switched and a.outcome == "landed", a.reason


def test_the_plane_it_landed_on_is_known_until_it_takes_off(cfg, scripted):
    """Vision-only PX4 has no position on a plain plane and refused to arm for the next one
    (416 times on the thesis world); the mission says where that plane is, for a fix."""
    world = scripted.World(10.0, 0.0)
    vehicle = scripted.FakeVehicle(cfg, world)
    targets = [scripted.Target(*scripted.CENTRE), scripted.Target(*scripted.CENTRE)]
    node = scripted.LandingNode(cfg, targets, vehicle, vehicle)
    seen = []

    def watch(t):
        seen.append((node.mission.phase.value, node.mission.standing_on_local_xy()))

    _fly(cfg, node, vehicle, world, scripted, 120.0, on_step=watch)
    assert node.mission.s.attempts[0].outcome == "landed"
    on_plane = {p for p, xy in seen if xy is not None}
    assert on_plane and on_plane <= {"rest", "stream", "arm", "takeoff"}
    off = node.mission.s.frame_offset_m
    xy = next(xy for p, xy in seen if xy is not None)
    assert xy == pytest.approx((targets[0].x_m + off[0], targets[0].y_m + off[1]))
    assert all(xy is None for p, xy in seen if p in ("transit", "descend", "touchdown"))


def test_a_plane_fix_is_the_planes_centre_with_the_estimates_height_and_attitude(cfg):
    from pymavlink.dialects.v20 import common as mavlink

    from qr01.hw.vision_link import plane_fix_message
    from qr01.ports import Odometry

    odom = Odometry(
        3.0,
        np.array([2.9, 0.1, 0.55]),
        np.array([math.cos(0.2), 0.0, 0.0, math.sin(0.2)]),
        np.zeros(3),
        np.zeros(3),
        np.zeros(3),
    )
    msg = plane_fix_message(3_000_000, (3.0, 0.0), odom, cfg)
    mav = mavlink.MAVLink(None)
    got = mav.parse_char(bytearray(msg.pack(mav)))
    assert [got.x, got.y, got.z] == pytest.approx([0.0, 3.0, -0.55], abs=1e-6)  # NED
    sd = 2.0 * cfg.mission.arrive_xy_m
    assert got.pose_covariance[0] == pytest.approx(sd**2, rel=1e-5)
    assert got.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION
