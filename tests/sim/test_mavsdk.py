"""MAVSDK-Python (the real client, its bundled mavsdk_server) flies ``qr01 sim serve``.

Each test walks the flow of one of MAVSDK-Python's own examples (takeoff_and_land,
offboard_position_ned, offboard_velocity_body, telemetry, all_params) through MAVSDK's API,
shortened in time, and asserts where the vehicle went. The server runs in a thread at 4x real
time; MAVSDK listens on loopback only (``udpin://127.0.0.1:PORT``) and its gRPC server on a free
port. That gRPC server binds every interface (``ss -ltnp`` shows ``*:PORT`` for mavsdk_server
3.x, which has no option for its host): a limit of MAVSDK's, for the seconds a test runs.
"""

from __future__ import annotations

import asyncio
import math
import socket
import threading
import warnings
from collections.abc import Awaitable, Callable
from typing import Any

import pytest
from conftest import free_udp_port

with warnings.catch_warnings():  # mavsdk 3.x announces its rename to mavsdk-grpc
    warnings.simplefilter("ignore", FutureWarning)
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk import System
    from mavsdk.offboard import PositionNedYaw, VelocityBodyYawspeed

from qr01.sim.serve import Px4SimServer
from qr01.world import Scenario

SPEED = 4.0


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fly(cfg, flow: Callable[[System, Px4SimServer], Awaitable[Any]], timeout_s: float = 40.0):
    """Run ``flow(drone, server)`` against a fresh server; return what it returns."""
    mav, dev = free_udp_port(), free_udp_port()
    server = Px4SimServer(
        cfg, Scenario(planes=()), f"udpout:127.0.0.1:{mav}", dev, speed=SPEED, gear="kinematic"
    )
    thread = threading.Thread(target=server.run, kwargs={"max_time_s": 400.0}, daemon=True)
    thread.start()
    drone = System(port=_free_tcp_port())

    async def main() -> Any:
        await drone.connect(system_address=f"udpin://127.0.0.1:{mav}")
        async for state in drone.core.connection_state():
            if state.is_connected:
                break
        async for health in drone.telemetry.health():  # what the examples wait for
            if health.is_global_position_ok and health.is_home_position_ok:
                break
        return await flow(drone, server)

    try:
        return asyncio.run(asyncio.wait_for(main(), timeout_s))
    finally:
        drone._stop_mavsdk_server()
        server._stop = True
        thread.join(timeout=10)
        server.close()


async def _until(gen, pred: Callable[[Any], bool], timeout_s: float = 15.0) -> Any:
    async def first():
        async for value in gen:
            if pred(value):
                return value

    return await asyncio.wait_for(first(), timeout_s)


async def _sleep_sim(seconds: float) -> None:
    await asyncio.sleep(seconds / SPEED)


def test_takeoff_and_land(cfg):
    async def flow(drone: System, server: Px4SimServer):
        await drone.action.arm()
        await drone.action.takeoff()
        up = await _until(
            drone.telemetry.position(),
            lambda p: abs(p.relative_altitude_m - cfg.serve.takeoff_alt_m) < 0.15,
        )
        mode = await _until(drone.telemetry.flight_mode(), lambda m: m.name == "HOLD")
        await drone.action.land()
        await _until(drone.telemetry.in_air(), lambda a: not a, 20)
        await _until(drone.telemetry.armed(), lambda a: not a, 10)
        return up, mode

    up, mode = _fly(cfg, flow)
    assert mode.name == "HOLD"  # AUTO.TAKEOFF ends in AUTO.LOITER
    assert up.relative_altitude_m == pytest.approx(cfg.serve.takeoff_alt_m, abs=0.15)
    assert abs(up.latitude_deg - cfg.px4.home_lat_deg) < 1e-5


def test_offboard_position_ned(cfg):
    async def flow(drone: System, server: Px4SimServer):
        await drone.action.arm()
        await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
        await drone.offboard.start()
        await drone.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -5.0, 0.0))
        await _until(drone.telemetry.position_velocity_ned(), lambda p: p.position.down_m < -4.8)
        await drone.offboard.set_position_ned(PositionNedYaw(5.0, 0.0, -5.0, 90.0))

        def there(p) -> bool:
            return math.hypot(p.position.north_m - 5.0, p.position.east_m) < 0.2

        at = await _until(drone.telemetry.position_velocity_ned(), there, 20)
        heading = await _until(drone.telemetry.heading(), lambda h: abs(h.heading_deg - 90) < 3)
        await drone.offboard.stop()
        mode = await _until(drone.telemetry.flight_mode(), lambda m: m.name == "HOLD")
        return at, heading, mode

    at, heading, _ = _fly(cfg, flow)
    assert at.position.down_m == pytest.approx(-5.0, abs=0.3)
    assert heading.heading_deg == pytest.approx(90.0, abs=3.0)


def test_offboard_velocity_body(cfg):
    async def flow(drone: System, server: Px4SimServer):
        await drone.action.arm()
        await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await drone.offboard.start()
        h0 = (await _until(drone.telemetry.heading(), lambda h: True)).heading_deg
        # climb and turn clockwise at 30 deg/s for 3 s simulated: a quarter turn
        await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, -1.0, 30.0))
        await _until(
            drone.telemetry.heading(),
            lambda h: abs(math.remainder(h.heading_deg - h0 - 90.0, 360.0)) < 10.0,
        )
        await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0))
        await _sleep_sim(2.0)
        start = await _until(drone.telemetry.position_velocity_ned(), lambda p: True)
        heading = await _until(drone.telemetry.heading(), lambda h: True)
        await drone.offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
        await _sleep_sim(3.0)
        end = await _until(drone.telemetry.position_velocity_ned(), lambda p: True)
        await drone.offboard.stop()
        return start, heading, end

    start, heading, end = _fly(cfg, flow)
    assert start.position.down_m < -1.0  # it climbed
    north = end.position.north_m - start.position.north_m
    east = end.position.east_m - start.position.east_m
    moved = math.degrees(math.atan2(east, north))
    assert math.hypot(north, east) > 1.5  # forward, ~1 m/s for 3 s
    assert abs(math.remainder(moved - heading.heading_deg, 360.0)) < 20.0  # along the nose


def test_telemetry(cfg):
    async def flow(drone: System, server: Px4SimServer):
        battery = await _until(drone.telemetry.battery(), lambda b: b.voltage_v > 0)
        gps = await _until(drone.telemetry.gps_info(), lambda g: True)
        in_air = await _until(drone.telemetry.in_air(), lambda a: True)
        position = await _until(drone.telemetry.position(), lambda p: True)
        euler = await _until(drone.telemetry.attitude_euler(), lambda e: True)
        version = await drone.info.get_version()
        return battery, gps, in_air, position, euler, version

    battery, gps, in_air, position, euler, version = _fly(cfg, flow)
    assert 12.0 < battery.voltage_v <= 12.6 and battery.remaining_percent > 95
    assert gps.num_satellites > 6 and gps.fix_type.name == "FIX_3D"
    assert in_air is False
    assert position.latitude_deg == pytest.approx(cfg.px4.home_lat_deg, abs=1e-6)
    assert position.absolute_altitude_m == pytest.approx(cfg.px4.home_alt_m + 0.125, abs=0.05)
    assert abs(euler.roll_deg) < 2 and abs(euler.pitch_deg) < 2
    assert (version.flight_sw_major, version.flight_sw_minor) == (1, 17)


def test_params(cfg):
    from qr01.sim.px4_params import PARAMS

    async def flow(drone: System, server: Px4SimServer):
        every = await drone.param.get_all_params()
        await drone.param.set_param_float("MPC_XY_VEL_MAX", 1.5)
        await drone.param.set_param_int("COM_OBL_RC_ACT", 4)  # Land
        back = await drone.param.get_param_float("MPC_XY_VEL_MAX")
        return every, back, server

    every, back, server = _fly(cfg, flow)
    floats = {p.name: p.value for p in every.float_params}
    ints = {p.name: p.value for p in every.int_params}
    assert len(floats) + len(ints) == len(PARAMS)
    assert floats["MPC_XY_VEL_MAX"] == pytest.approx(cfg.flight.vel_xy_max_mps)
    assert ints["COM_OBL_RC_ACT"] == 3 and ints["COM_DL_LOSS_T"] == cfg.serve.client_lost_s
    assert back == pytest.approx(1.5)
    assert server.autopilot.controller.gains.vel_xy_max == pytest.approx(1.5)
    assert server.autopilot.cfg.offboard_loss_action == "land"
