"""``qr01 sim serve`` behaves like the PX4 SITL measured here, where the mission depends on it:
a boot clock that is not 0, a local frame whose zero is not the ground, two acks per mode
change addressed to the requester, and Return (then land) when the offboard stream stops."""

from __future__ import annotations

import os
import threading
import time

import pytest
from conftest import free_udp_port

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from qr01.hw.mavlink_link import (
    PX4_MAIN_MODE_OFFBOARD,
    px4_mode_name,
)
from qr01.sim.serve import Px4SimServer
from qr01.world import Scenario

M = mavutil.mavlink


@pytest.fixture
def served(cfg):
    mav, dev = free_udp_port(), free_udp_port()
    client = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{mav}", source_system=7, source_component=191
    )
    server = Px4SimServer(
        cfg, Scenario(planes=()), f"udpout:127.0.0.1:{mav}", dev, speed=4.0, gear="kinematic"
    )
    thread = threading.Thread(target=server.run, kwargs={"max_time_s": 60.0}, daemon=True)
    thread.start()
    yield server, client
    server._stop = True
    thread.join(timeout=10)
    server.close()
    client.close()


def _collect(client, seconds, hb=True):
    out = []
    end = time.monotonic() + seconds
    next_hb = 0.0
    while time.monotonic() < end:
        if hb and time.monotonic() >= next_hb:
            client.mav.heartbeat_send(
                M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            next_hb = time.monotonic() + 0.25
        msg = client.recv_match(blocking=True, timeout=0.02)
        if msg is not None:
            out.append(msg)
    return out


def _stream(client, z_ned, seconds):
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.mav.set_position_target_local_ned_send(
            0,
            1,
            1,
            M.MAV_FRAME_LOCAL_NED,
            64 | 128 | 256 | 2048,
            0.0,
            0.0,
            z_ned,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        out += _collect(client, 0.05)
    return out


def test_clock_and_local_frame_are_not_the_simulators(cfg, served):
    _, client = served
    msgs = _collect(client, 1.5)
    pos = [m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"]
    assert pos, "no LOCAL_POSITION_NED"
    assert pos[0].time_boot_ms >= 1000 * cfg.serve.boot_time_s
    # at rest on the floor: the body is 0.125 m up, the served zero 0.45 m up (NED z > 0)
    want = -(0.125 - cfg.serve.local_origin_m[2])
    assert pos[-1].z == pytest.approx(want, abs=0.01)


def test_mode_changes_are_acked_twice_to_the_requester(cfg, served):
    _, client = served
    _stream(client, 0.0, 0.5)
    client.mav.command_long_send(
        1,
        1,
        M.MAV_CMD_DO_SET_MODE,
        0,
        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        PX4_MAIN_MODE_OFFBOARD,
        0,
        0,
        0,
        0,
        0,
    )
    acks = [m for m in _stream(client, 0.0, 0.6) if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == cfg.serve.mode_change_acks == 2
    assert all((a.target_system, a.target_component) == (7, 191) for a in acks)
    assert all(a.result == M.MAV_RESULT_ACCEPTED for a in acks)


def test_offboard_loss_returns_as_px4_without_rc(cfg, served):
    _, client = served
    _stream(client, -1.0, 0.4)
    client.mav.command_long_send(
        1,
        1,
        M.MAV_CMD_DO_SET_MODE,
        0,
        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        PX4_MAIN_MODE_OFFBOARD,
        0,
        0,
        0,
        0,
        0,
    )
    client.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    _stream(client, -1.5, 1.5)  # climbing (4x real time)
    msgs = _collect(client, 1.5)  # the stream stops: COM_OF_LOSS_T, then COM_OBL_RC_ACT
    modes = [px4_mode_name(m.custom_mode) for m in msgs if m.get_type() == "HEARTBEAT"]
    assert "AUTO.RTL" in modes, modes
