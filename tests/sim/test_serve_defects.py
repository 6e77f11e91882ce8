"""Issue 14, one pymavlink test per defect: what third-party clients met in ``qr01 sim serve``
and what it does now (PX4 main's behaviour as the reference)."""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from mav_client import POS_YAW, M, served, speed_xy, take_off

from qr01.ports import PositionSetpoint
from qr01.px4like.autopilot import Autopilot, Mode
from qr01.sim.simulator import Simulator, airframe_of
from qr01.world import Scenario

VEL_ONLY = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048  # velocity only, yaw and rate ignored


# ------------------------------------------------------------------------- safety (1-6)
def test_1_nan_setpoints_are_ignored_and_the_vehicle_keeps_flying(cfg):
    with served(cfg) as (server, c):
        take_off(c, -3.0)
        z_ground = -(0.125 - cfg.serve.local_origin_m[2])
        nan = math.nan
        c.stream = c.position_target(
            mask=64 | 128 | 256 | 2048, pos=(0, 0, -3.0), vel=(nan, nan, nan)
        )  # unmasked NaN velocity
        time.sleep(0.5 / 4 + 0.5)  # well over 0.5 s simulated (4x)
        c.stream = c.position_target(
            mask=64 | 128 | 256 | 2048, pos=(nan, nan, nan), vel=(nan, nan, nan)
        )  # nothing usable at all
        time.sleep(0.3)
        assert c.ned()[2] < z_ground - 2.5  # still 2.5 m above the ground
        assert "SET_POSITION_TARGET_LOCAL_NED invalid" in c.texts
        c.stream = c.position_target(pos=(0.0, 0.0, -4.0))
        assert c.wait(lambda: abs(c.ned()[2] + 4.0) < 0.2, 10), c.ned()
        thrust = server.autopilot.controller.last_thrust_sp
        assert all(math.isfinite(v) for v in thrust)


def test_1_in_process_autopilot_never_hands_mujoco_a_nan(cfg):
    sim = Simulator(cfg, Scenario(planes=()), "kinematic")
    ap = Autopilot(cfg, airframe_of(sim))
    ap.send_setpoint(PositionSetpoint(np.array([0.0, 0.0, 3.0])), 0.0)
    assert ap.set_offboard(0.0) and ap.arm()
    dt = 1.0 / cfg.autopilot.control_hz
    n = max(1, round(dt / sim.timestep_s))
    for k in range(int(8.0 / dt)):
        t = sim.time_s
        if 4.0 < t < 4.5:
            bad = PositionSetpoint(
                np.array([math.inf, 0.0, math.nan]),
                math.nan,
                np.array([math.nan, math.inf, math.nan]),
            )
            ap.send_setpoint(bad, t, math.nan)
        elif k % 10 == 0:
            ap.send_setpoint(PositionSetpoint(np.array([0.0, 0.0, 3.0])), t)
        thrust = ap.update(t, *sim.state_lists())
        assert all(math.isfinite(v) for v in thrust)
        sim.set_rotor_thrusts(thrust)
        sim.step(n)
    assert sim.odometry().position_m[2] > 2.5 and ap.armed and ap.mode == Mode.OFFBOARD


def test_2_body_ned_velocity_is_flown_in_the_heading(cfg):
    with served(cfg) as (_, c):
        # face east (PX4 yaw 90 deg), hover, then 1 m/s forward in the body frame
        c.stream = c.position_target(pos=(0.0, 0.0, -3.0), yaw=math.pi / 2)
        take_off(c, -3.0)
        c.stream = c.position_target(pos=(0.0, 0.0, -3.0), yaw=math.pi / 2)
        assert c.wait(lambda: abs(c.yaw() - math.pi / 2) < 0.1, 10)
        x0, y0, _ = c.ned()
        c.stream = c.position_target(frame=M.MAV_FRAME_BODY_NED, mask=VEL_ONLY, vel=(1, 0, 0))
        time.sleep(1.0)
        x1, y1, _ = c.ned()
        assert y1 - y0 > 1.5 and abs(x1 - x0) < 0.5  # east, not north


def test_2_offset_frames_are_refused_as_px4_main_does(cfg):
    with served(cfg) as (_, c):
        take_off(c, -3.0)
        before = c.ned()
        for frame in (M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, 3):
            c.stream = c.position_target(frame=frame, pos=(1.0, 0.0, 0.0))
            time.sleep(0.15)  # the offboard stream lapses: COM_OF_LOSS_T, as PX4
        assert any(
            t == "SET_POSITION_TARGET_LOCAL_NED coordinate frame 9 unsupported" for t in c.texts
        )
        assert any("coordinate frame 7 unsupported" in t for t in c.texts)
        assert c.ned()[2] < before[2] + 0.5  # not flown into the ground


def _simulate(server, seconds: float) -> None:
    """Wait until the server's simulation has advanced ``seconds``: on a loaded machine 4x
    real time is not kept, and what is tested here is behaviour over simulated time."""
    start = server.sim.time_s
    deadline = time.monotonic() + 60.0 + 10.0 * seconds
    while server.sim.time_s < start + seconds:
        assert time.monotonic() < deadline, "the simulation stalled"
        time.sleep(0.01)


def test_3_masked_or_nan_yaw_holds_the_heading_and_yaw_rate_turns(cfg):
    with served(cfg) as (server, c):
        c.stream = c.position_target(pos=(0.0, 0.0, -3.0), yaw=1.0)
        take_off(c, -3.0)
        c.stream = c.position_target(pos=(0.0, 0.0, -3.0), yaw=1.0)
        assert c.wait(lambda: abs(c.yaw() - 1.0) < 0.05, 10)
        c.stream = c.position_target(mask=POS_YAW | 1024, pos=(0.0, 0.0, -3.0))  # yaw masked
        _simulate(server, 2.4)
        assert abs(c.yaw() - 1.0) < 0.1
        c.stream = c.position_target(pos=(0.0, 0.0, -3.0), yaw=math.nan)
        _simulate(server, 2.4)
        assert abs(c.yaw() - 1.0) < 0.1
        # yaw-rate set-point, yaw ignored: 0.5 rad/s clockwise (NED) for 2.4 s simulated
        c.stream = c.position_target(
            mask=8 | 16 | 32 | 64 | 128 | 256 | 1024, pos=(0.0, 0.0, -3.0), yaw_rate=0.5
        )
        _simulate(server, 2.4)
        assert math.remainder(c.yaw() - 1.0, math.tau) > 0.4


def test_4_commands_for_another_system_are_ignored(cfg):
    with served(cfg) as (server, c):
        ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(42, 1), timeout=1.0)
        assert ack is None and not server.autopilot.armed
        ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(1, 100), timeout=1.0)
        assert ack is None and not server.autopilot.armed
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=(0, 0)).result == 0


def test_5_armed_on_the_ground_is_on_ground_and_disarms(cfg):
    with served(cfg) as (server, c):
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        time.sleep(1.0)  # 4 s simulated, armed, no take-off
        on_ground = M.MAV_LANDED_STATE_ON_GROUND
        assert c.wait(lambda: c.latest["EXTENDED_SYS_STATE"].landed_state == on_ground, 2)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
        assert not server.autopilot.armed


def test_5_force_disarm_in_the_air_kills(cfg):
    with served(cfg) as (server, c):
        take_off(c, -3.0)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_DENIED
        assert any("Disarming denied" in t for t in c.texts)
        ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
        assert ack.result == M.MAV_RESULT_ACCEPTED and not server.autopilot.armed
        z_ground = -(0.125 - cfg.serve.local_origin_m[2])
        assert c.wait(lambda: c.ned()[2] > z_ground - 0.3, 5)  # it fell: a kill


def test_6_a_heartbeat_pause_does_not_end_the_session(cfg):
    with served(cfg, client_timeout_s=3.0) as (server, c):
        take_off(c, -3.0)
        c.heartbeats = False  # set-points still streaming, past the client timeout
        time.sleep(4.0)
        assert server.thread.is_alive() and server.autopilot.mode == Mode.OFFBOARD
        assert abs(c.ned()[2] + 3.0) < 0.3
        c.heartbeats = True


def test_6_client_gone_while_flying_returns_lands_then_ends(cfg):
    with served(cfg, speed=8.0, client_timeout_s=1.0) as (server, c):
        take_off(c, -2.0)
        c.stream, c.heartbeats = None, False  # the client is gone
        server.thread.join(timeout=40)  # Return, land, disarm; then the session ends
        assert not server.thread.is_alive()
        assert server.autopilot.events.offboard_losses == 1
        assert server.result["summary"]["source"] == "sim serve"


# ------------------------------------------------------------------------ protocol (7-13)
def test_7_autopilot_version_intervals_and_home(cfg):
    with served(cfg) as (_, c):
        ack = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert c.wait(lambda: "AUTOPILOT_VERSION" in c.latest, 2)
        caps = c.latest["AUTOPILOT_VERSION"].capabilities
        assert caps & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert not caps & M.MAV_PROTOCOL_CAPABILITY_FTP
        ack = c.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        assert c.command(M.MAV_CMD_GET_HOME_POSITION).result == M.MAV_RESULT_ACCEPTED
        home = c.latest["HOME_POSITION"]
        assert home.latitude == pytest.approx(cfg.px4.home_lat_deg * 1e7, abs=20)
        ack = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        time.sleep(0.1)
        n = c.counts["ATTITUDE"]
        time.sleep(0.5)
        assert c.counts["ATTITUDE"] == n  # stopped
        ack = c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 1e6)
        time.sleep(0.1)
        n = c.counts["ATTITUDE"]
        time.sleep(1.0)  # 4 s simulated at 1 Hz
        assert 2 <= c.counts["ATTITUDE"] - n <= 6
        ack = c.command(M.MAV_CMD_REQUEST_MESSAGE, 9999)
        assert ack.result == M.MAV_RESULT_UNSUPPORTED


def _int32(raw: float) -> int:
    return struct.unpack("<i", struct.pack("<f", raw))[0]


def test_8_parameters_are_served_and_a_set_changes_the_flight(cfg):
    from qr01.sim.px4_params import PARAMS

    with served(cfg) as (server, c):
        c.send("param_request_list_send", 1, 1)
        assert c.wait(lambda: len(c.params) == len(PARAMS), 5), sorted(c.params)
        v = c.params["MPC_XY_VEL_MAX"]
        assert v.param_type == M.MAV_PARAM_TYPE_REAL32 and v.param_count == len(PARAMS)
        assert v.param_value == pytest.approx(cfg.flight.vel_xy_max_mps)
        obl = c.params["COM_OBL_RC_ACT"]
        assert obl.param_type == M.MAV_PARAM_TYPE_INT32 and _int32(obl.param_value) == 3
        c.params.clear()
        c.send("param_request_read_send", 1, 1, b"MIS_TAKEOFF_ALT", -1)
        assert c.wait(lambda: "MIS_TAKEOFF_ALT" in c.params, 2)
        c.params.clear()
        c.send("param_set_send", 1, 1, b"MPC_XY_VEL_MAX", 1.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait(lambda: "MPC_XY_VEL_MAX" in c.params, 2)
        assert c.params["MPC_XY_VEL_MAX"].param_value == pytest.approx(1.0)
        assert server.autopilot.controller.gains.vel_xy_max == pytest.approx(1.0)
        c.params.clear()  # refused: out of the config's range; the value held is answered
        c.send("param_set_send", 1, 1, b"MPC_XY_VEL_MAX", -5.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait(lambda: "MPC_XY_VEL_MAX" in c.params, 2)
        assert c.params["MPC_XY_VEL_MAX"].param_value == pytest.approx(1.0)
        c.send("param_set_send", 1, 1, b"NAV_DLL_ACT", 0.0, M.MAV_PARAM_TYPE_INT32)
        assert c.wait(lambda: "PARAM_ERROR" in c.latest, 2)
        assert c.latest["PARAM_ERROR"].error == M.MAV_PARAM_ERROR_READ_ONLY
        c.send("param_set_send", 1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait(lambda: c.latest["PARAM_ERROR"].param_id == "NO_SUCH_PARAM", 2)
        assert c.latest["PARAM_ERROR"].error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST
        take_off(c, -3.0)
        c.stream = c.position_target(pos=(20.0, 0.0, -3.0))
        time.sleep(1.5)
        assert speed_xy(c) < 1.15  # the new limit, not 3 m/s


def test_9_command_int_is_acked(cfg):
    with served(cfg) as (server, c):
        n = len(c.acks)
        c.send(
            "command_int_send", 1, 1, 0, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 1, 0, 0, 0, 0, 0, 0
        )
        assert c.wait(lambda: len(c.acks) > n, 2)
        assert c.acks[n].result == M.MAV_RESULT_ACCEPTED and server.autopilot.armed
        c.send("command_int_send", 1, 1, 0, 31000, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        assert c.wait(lambda: len(c.acks) > n + 1, 2)
        assert c.acks[n + 1].result == M.MAV_RESULT_UNSUPPORTED


def test_10_takeoff_hold_and_land_with_landed_states(cfg):
    with served(cfg) as (server, c):
        states: set[int] = set()
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        nan = math.nan
        ack = c.command(M.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)
        assert ack.result == M.MAV_RESULT_ACCEPTED
        z0 = -(0.125 - cfg.serve.local_origin_m[2])

        def at(h: float) -> bool:
            states.add(c.latest["EXTENDED_SYS_STATE"].landed_state)
            return abs(c.ned()[2] - (z0 - h)) < 0.2

        assert c.wait(lambda: at(cfg.serve.takeoff_alt_m), 10), c.ned()
        assert M.MAV_LANDED_STATE_TAKEOFF in states
        assert c.wait(lambda: server.autopilot.mode == Mode.HOLD, 3)
        assert c.set_mode(4, 3).result == M.MAV_RESULT_ACCEPTED  # Hold (AUTO.LOITER)
        assert c.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        assert c.wait(lambda: at(0.0) and not server.autopilot.armed, 15), c.ned()
        assert M.MAV_LANDED_STATE_LANDING in states
        on_ground = M.MAV_LANDED_STATE_ON_GROUND
        assert c.wait(lambda: c.latest["EXTENDED_SYS_STATE"].landed_state == on_ground, 2)


def test_11_telemetry_health_battery_and_geodetic_position(cfg):
    with served(cfg) as (_, c):
        kinds = (
            "ATTITUDE",
            "GLOBAL_POSITION_INT",
            "HOME_POSITION",
            "SYS_STATUS",
            "BATTERY_STATUS",
            "GPS_RAW_INT",
        )
        assert c.wait(lambda: all(k in c.latest for k in kinds), 5), sorted(c.latest)
        s = c.latest["SYS_STATUS"]
        for bit in (M.MAV_SYS_STATUS_PREARM_CHECK, M.MAV_SYS_STATUS_SENSOR_GPS):
            assert s.onboard_control_sensors_health & bit
        b = c.latest["BATTERY_STATUS"]
        pack = sum(v for v in b.voltages if v != 65535) / 1000
        assert 12.0 < pack <= 12.6 and b.battery_remaining > 95
        g = c.latest["GLOBAL_POSITION_INT"]
        assert g.lat == pytest.approx(cfg.px4.home_lat_deg * 1e7, abs=20)
        assert abs(g.relative_alt) < 50  # mm: on the home spot
        assert c.latest["GPS_RAW_INT"].fix_type == M.GPS_FIX_TYPE_3D_FIX


def test_12_attitude_target_offboard_and_mode_zero_refused(cfg):
    with served(cfg) as (server, c):
        rejected = M.MAV_RESULT_TEMPORARILY_REJECTED  # PX4's commander's answer
        assert c.set_mode(6, 0, flags=0).result == rejected  # param1 = 0
        assert c.set_mode(4, 3, flags=0).result == rejected
        assert "Unsupported base mode" in c.texts
        assert c.set_mode(6).result == rejected  # offboard without a set-point stream

        def att() -> None:
            c.conn.mav.set_attitude_target_send(0, 1, 1, 1 | 2 | 4, [1, 0, 0, 0], 0, 0, 0, 0.6)

        c.stream = att
        # offboard is taken once the set-points stream (> 2 Hz): ask until it is, as a client
        # does, instead of sleeping a fixed 0.3 s that a loaded machine outlasted
        assert c.wait(lambda: c.set_mode(6).result == M.MAV_RESULT_ACCEPTED, 10)
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        z0 = c.ned()[2]
        assert c.wait(lambda: c.ned()[2] < z0 - 1.0, 5)  # 60 % thrust climbs
        assert server.autopilot.mode == Mode.OFFBOARD
        nan = math.nan
        c.send("set_attitude_target_send", 0, 1, 1, 0, [nan, 0, 0, 0], nan, 0, 0, nan)
        assert c.wait(lambda: "SET_ATTITUDE_TARGET invalid" in c.texts, 2)
        thrust = server.autopilot.controller.last_rate_sp
        assert all(math.isfinite(v) for v in thrust)


def test_13_refusals_of_what_is_not_implemented(cfg):
    with served(cfg) as (_, c):
        c.send("mission_request_list_send", 1, 1, 0)
        assert c.wait(lambda: "MISSION_COUNT" in c.latest, 2)
        assert c.latest["MISSION_COUNT"].count == 0
        c.send("mission_count_send", 1, 1, 3, 0)
        assert c.wait(lambda: "MISSION_ACK" in c.latest, 2)
        assert c.latest["MISSION_ACK"].type == M.MAV_MISSION_UNSUPPORTED
        c.send("file_transfer_protocol_send", 0, 1, 1, [0] * 251)
        assert c.wait(lambda: "FILE_TRANSFER_PROTOCOL" in c.latest, 2)
        assert c.latest["FILE_TRANSFER_PROTOCOL"].payload[3] == 129  # NAK
        assert c.command(M.MAV_CMD_MISSION_START).result == M.MAV_RESULT_UNSUPPORTED
