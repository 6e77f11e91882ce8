"""`qr01 sim serve` answers as PX4 where MAVSDK's examples and QGroundControl's handshake
found it silent or different (hardening II, items 13-15). PX4's behaviour is read from its
source (PX4 main 02e73e3: commander, navigator/takeoff.cpp, mavlink_receiver.cpp,
mavlink_timesync.cpp, mavlink_parameters.cpp) and the MAVLink protocols; each test names it."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time

import numpy as np
from conftest import free_udp_port, mavlink_udpout
from mav_client import POS_YAW, Client, M, served, take_off

from qr01.px4like.autopilot import Mode
from qr01.sim.serve import Px4SimServer
from qr01.world import Scenario, parse_planes

EARTH_RADIUS_M = 6_371_000.0


# ------------------------------------------------------------------------- item 13
def test_rtl_from_hold_below_the_return_altitude_climbs_and_comes_home(cfg):
    """Before: the mode read AUTO.RTL and the vehicle hovered on Hold's set-point."""
    with served(cfg) as (server, c):
        _take_off(server, c, -2.0)
        c.stream = None
        assert c.set_mode(4, 3).result == M.MAV_RESULT_ACCEPTED  # AUTO.LOITER (Hold)
        time.sleep(1.0)
        ack = c.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        assert ack.result == M.MAV_RESULT_ACCEPTED and server.autopilot.mode is Mode.RETURN
        # PX4's RTL: climb to RTL_RETURN_ALT (5 m above home) first, then home and land
        rtl_alt = cfg.autopilot.return_altitude_m

        def above_home_m() -> float:
            return c.latest["GLOBAL_POSITION_INT"].relative_alt / 1000.0

        assert c.wait(lambda: above_home_m() > rtl_alt - 0.5, timeout=20.0), above_home_m()
        assert c.wait(lambda: not server.autopilot.armed, timeout=30.0)  # landed, disarmed


def test_arming_an_armed_vehicle_is_accepted_as_px4_does(cfg):
    """PX4's Commander::arm returns 'not changed' when armed, acknowledged ACCEPTED; a
    MAVSDK script started against a flying vehicle calls arm() first."""
    with served(cfg) as (server, c):
        _take_off(server, c, -1.0)
        home = server._home_world.copy()
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert server.autopilot.armed and (server._home_world == home).all()  # home kept


# ------------------------------------------------------------------------- item 14
def test_timesync_and_ping_are_answered_to_the_requester(cfg):
    with served(cfg) as (_, c):
        # the streamed requests would overwrite the reply in c.latest: stop them first
        stop = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_TIMESYNC, -1)
        assert stop.result == M.MAV_RESULT_ACCEPTED
        time.sleep(0.3)
        c.send("timesync_send", 0, 123456789)
        assert c.wait(lambda: _reply(c, "TIMESYNC", lambda m: m.ts1 == 123456789))
        reply = _reply(c, "TIMESYNC", lambda m: m.ts1 == 123456789)
        assert reply.tc1 > 0  # the stand-in's clock, ns since its boot
        c.send("ping_send", 42_000, 7, 0, 0)
        assert c.wait(lambda: _reply(c, "PING", lambda m: m.seq == 7))
        ping = _reply(c, "PING", lambda m: m.seq == 7)
        assert ping.time_usec == 42_000 and (ping.target_system, ping.target_component) == (
            255,
            190,
        )


def test_system_time_and_timesync_are_streamed_as_on_px4s_onboard_link(cfg):
    with served(cfg) as (_, c):
        time.sleep(2.0)  # 8 s simulated at speed 4
        assert c.counts.get("SYSTEM_TIME", 0) >= 4 and c.counts.get("TIMESYNC", 0) >= 20
        st = c.latest["SYSTEM_TIME"]
        assert abs(st.time_unix_usec / 1e6 - time.time()) < 60.0
        assert c.latest["TIMESYNC"].tc1 == 0  # a request the client may answer


def test_log_list_and_shell_requests_are_answered(cfg):
    with served(cfg) as (_, c):
        c.send("log_request_list_send", 1, 1, 0, 0xFFFF)
        assert c.wait(lambda: "LOG_ENTRY" in c.latest)
        e = c.latest["LOG_ENTRY"]
        assert (e.num_logs, e.id, e.last_log_num) == (0, 0, 0)  # the protocol's "no logs"
        data = list(b"ls\n") + [0] * 67
        c.send("serial_control_send", M.SERIAL_CONTROL_DEV_SHELL, 2, 0, 0, 3, data)
        assert c.wait(lambda: "SERIAL_CONTROL" in c.latest)
        reply = c.latest["SERIAL_CONTROL"]
        assert reply.flags & M.SERIAL_CONTROL_FLAG_REPLY and reply.count > 0


def test_a_global_position_target_is_flown(cfg):
    """SET_POSITION_TARGET_GLOBAL_INT (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT): 3 m north of the
    vehicle at 2.5 m above home. Before: ignored."""
    with served(cfg) as (server, c):
        _take_off(server, c, -1.5)
        start = c.latest["GLOBAL_POSITION_INT"]
        x0 = c.ned()[0]
        lat = start.lat + round(math.degrees(3.0 / EARTH_RADIUS_M) * 1e7)

        def target() -> None:
            c.conn.mav.set_position_target_global_int_send(
                0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_YAW, lat, start.lon, 2.5,
                0, 0, 0, 0, 0, 0, 0.0, 0.0,
            )  # fmt: skip

        c.stream = target
        ok = c.wait(lambda: abs(c.ned()[0] - x0 - 3.0) < 0.2, timeout=20.0)
        assert ok, c.ned()
        rel = c.latest["GLOBAL_POSITION_INT"].relative_alt / 1000.0
        assert c.wait(lambda: abs(c.latest["GLOBAL_POSITION_INT"].relative_alt / 1e3 - 2.5) < 0.2)
        assert rel > 1.5


def test_missions_are_advertised_then_refused_unsupported(cfg):
    """AUTOPILOT_VERSION without MISSION_INT made MAVSDK refuse missions locally with a
    misleading error; with it, the upload is asked and answered MISSION_ACK UNSUPPORTED."""
    with served(cfg) as (_, c):
        c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert c.wait(lambda: "AUTOPILOT_VERSION" in c.latest)
        caps = c.latest["AUTOPILOT_VERSION"].capabilities
        assert caps & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        c.send("mission_count_send", 1, 1, 2, 0)
        assert c.wait(lambda: "MISSION_ACK" in c.latest)
        assert c.latest["MISSION_ACK"].type == M.MAV_MISSION_UNSUPPORTED


def test_take_off_below_the_current_altitude_is_accepted_with_px4s_warning(cfg):
    """navigator/takeoff.cpp: 'Already higher than takeoff altitude', and no descent."""
    with served(cfg) as (server, c):
        _take_off(server, c, -3.0)
        c.stream = None
        home_amsl = c.latest["HOME_POSITION"].altitude / 1000.0
        ack = c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, home_amsl + 1)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert c.wait(lambda: any("Already higher" in t for t in c.texts), timeout=3.0)
        time.sleep(1.5)
        assert -c.ned()[2] > 2.6  # not the 1 m asked for
        assert server.autopilot.mode in (Mode.TAKEOFF, Mode.HOLD)


def test_an_unknown_parameter_index_is_answered_with_that_index(cfg):
    """PX4 (mavlink_parameters.cpp) sends PARAM_ERROR with the index asked for; the stand-in
    sent -1 and an empty name, which no client could match to its request."""
    with served(cfg) as (_, c):
        c.send("param_request_read_send", 1, 1, b"", 9999)
        assert c.wait(lambda: "PARAM_ERROR" in c.latest)
        err = c.latest["PARAM_ERROR"]
        assert err.param_index == 9999 and err.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST


def test_mpc_thr_hover_is_served_and_holds_the_vehicle(cfg):
    """A client flying attitude and thrust needs the hover thrust: 0.7 climbed this 4:1
    vehicle to 180 m. The served value, flown level, neither climbs nor sinks."""
    with served(cfg) as (server, c):
        _take_off(server, c, -3.0)
        c.send("param_request_read_send", 1, 1, b"MPC_THR_HOVER", -1)
        assert c.wait(lambda: "MPC_THR_HOVER" in c.params)
        hover = c.params["MPC_THR_HOVER"].param_value
        assert 0.1 < hover < 0.5

        aq = c.latest["ATTITUDE_QUATERNION"]  # hold the attitude it has (no yaw manoeuvre)
        q = [aq.q1, aq.q2, aq.q3, aq.q4]

        def vz_at(thrust: float) -> list[float]:
            c.stream = lambda: c.conn.mav.set_attitude_target_send(0, 1, 1, 7, q, 0, 0, 0, thrust)
            time.sleep(0.5)  # 2 s simulated
            vz = []
            for _ in range(5):
                time.sleep(0.1)
                vz.append(c.latest["LOCAL_POSITION_NED"].vz)
            return vz

        held = vz_at(hover)
        assert max(abs(v) for v in held) < 0.3, held
        climbing = vz_at(0.7)
        assert min(-v for v in climbing) > 2.0, climbing  # what 0.7 does: metres per second up


def _take_off(server: Px4SimServer, c: Client, z_ned: float) -> None:
    """take_off, with COM_OF_LOSS_T widened first: at 4x real time PX4's 1 s is 0.25 s of
    wall time, which a loaded machine can stall the client's stream for, and the failsafe
    that follows is not what these tests are about."""
    c.send("param_set_send", 1, 1, b"COM_OF_LOSS_T", 30.0, M.MAV_PARAM_TYPE_REAL32)
    assert c.wait(lambda: server.autopilot.cfg.offboard_loss_timeout_s == 30.0, 5)
    take_off(c, z_ned)


def _reply(c: Client, kind: str, match) -> object | None:
    msg = c.latest.get(kind)
    return msg if msg is not None and match(msg) else None


# ------------------------------------------------------------------------- item 15
def test_a_session_flown_only_by_a_third_party_client_judges_what_was_flown(cfg):
    """A MAVSDK-like client takes off and lands on the floor, never near the plane. Before:
    the plane was 'attempted, never came to rest' and the session failed (exit 1)."""
    mav, dev = free_udp_port(), free_udp_port()
    client = Client(mav)
    server = Px4SimServer(
        cfg, Scenario(planes=parse_planes("15:0")), f"udpout:127.0.0.1:{mav}", dev,
        speed=4.0, gear="kinematic",
    )  # fmt: skip
    thread = threading.Thread(target=lambda: server.run(max_time_s=300.0), daemon=True)
    thread.start()
    try:
        assert client.wait(lambda: "LOCAL_POSITION_NED" in client.latest)
        _take_off(server, client, -1.0)
        client.stream = None
        assert client.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        assert client.wait(lambda: not server.autopilot.armed, timeout=30.0)
    finally:
        server._stop = True
        thread.join(timeout=10)
        client.close()
    summary = server.summary()
    server.close()
    (plane,) = summary["landings"]
    assert summary["success"] is True and not plane["attempted"], plane
    # not flown: nothing refused, nothing failed
    assert plane["correctly_refused"] is None and plane["failure"] is None


def test_serve_with_no_planes_is_a_flat_floor(tmp_path):
    """`--planes ""` was refused ('give at least one'); a client may just want a floor."""
    res = subprocess.run(
        [sys.executable, "-m", "qr01.cli", "sim", "serve", "--planes", "", "--speed", "20",
         "--max-time-s", "2", "--mavlink", f"udpout:127.0.0.1:{free_udp_port()}",
         "--devices-port", str(free_udp_port()), "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["landings"] == [] and summary["success"] is True


def test_a_ground_station_beside_the_companion_on_one_udpin_endpoint(cfg):
    """The multi-client setup of docs/onboard.md: `sim serve --mavlink udpin:...` answers
    every client that speaks first, as PX4's ports 14540 and 14550 do (one link each there).
    qr01 fly's link (udpout) arms and flies while a ground station watches and is acked."""
    from qr01.hw.mavlink_link import MavlinkVehicle
    from qr01.ports import PositionSetpoint

    port, dev = free_udp_port(), free_udp_port()
    server = Px4SimServer(
        cfg, Scenario(planes=()), f"udpin:127.0.0.1:{port}", dev, speed=2.0, gear="kinematic"
    )
    thread = threading.Thread(target=lambda: server.run(max_time_s=300.0), daemon=True)
    thread.start()
    link = MavlinkVehicle(f"udpout:127.0.0.1:{port}", telemetry_timeout_s=0.8)
    gcs = mavlink_udpout(port, source_system=255, source_component=190)
    try:
        gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        link.wait_for_autopilot(30.0)
        here = link.odometry().position_m
        link.send_setpoint(PositionSetpoint(here + np.array([0.0, 0.0, 1.0]), 0.0), 0.0)
        time.sleep(0.3)
        assert link.set_offboard(0.0) and link.arm(), link.refusal
        # every client hears every ack (one endpoint); each ack names whom it answers. The
        # ground station has not read its socket while the companion armed: on a loaded
        # machine its receive buffer is full of telemetry and the kernel drops the ack, so it
        # reads what is waiting first and retries as the MAVLink command protocol does
        ack = None
        for attempt in range(3):
            while gcs.recv_match(blocking=False) is not None:
                pass
            gcs.mav.command_long_send(
                1, 1, M.MAV_CMD_REQUEST_MESSAGE, attempt, 148, 0, 0, 0, 0, 0, 0
            )
            ack = gcs.recv_match(
                type="COMMAND_ACK", condition="COMMAND_ACK.command == 512", blocking=True,
                timeout=5,
            )  # fmt: skip
            if ack is not None:
                break
        assert ack is not None and (ack.target_system, ack.target_component) == (255, 190)
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # it sees the companion's flight
    finally:
        server._stop = True
        thread.join(timeout=10)
        server.close()
        link.close()
        gcs.close()
