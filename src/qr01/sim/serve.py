"""``qr01 sim serve``: the simulation behind a PX4-like MAVLink interface, in real time.

What it answers, as PX4 does for what QR01 uses:

- HEARTBEAT at 1 Hz with MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, the armed flag and PX4's
  custom mode (main mode in bits 16-23: OFFBOARD 6, AUTO 4 with LOITER 3 for the failsafe hold);
- COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM and MAV_CMD_DO_SET_MODE, each with a COMMAND_ACK
  (accepted or denied by the same :class:`~qr01.control.autopilot.Autopilot` the in-process
  simulation uses: offboard needs a set-point stream, COM_OF_LOSS_T failsafe, no disarm in
  the air);
- SET_POSITION_TARGET_LOCAL_NED (NED converted to ENU in :mod:`qr01.hw.frames`);
- LOCAL_POSITION_NED and ATTITUDE_QUATERNION at 50 Hz, EXTENDED_SYS_STATE at 5 Hz.

The simulated ToF frames and the servo travel over the loopback transport of
:mod:`qr01.hw.devices`. When the client stops sending heartbeats for ``client_timeout_s``
(or on SIGINT/SIGTERM) the server judges every plane from the physics, writes
``OUT/summary.json`` in the format of ``qr01 simulate``, and exits.
"""

from __future__ import annotations

import math
import os
import signal
import threading
import time
from typing import Any

import numpy as np

from qr01.config import VehicleConfig
from qr01.control.autopilot import Autopilot, Mode
from qr01.hw.devices import DEVICES_PORT
from qr01.hw.frames import enu_to_ned, ned_to_enu, quat_enu_flu_to_ned_frd, yaw_ned_to_enu
from qr01.hw.mavlink_link import (
    PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD,
    PX4_SUB_MODE_AUTO_LAND,
    PX4_SUB_MODE_AUTO_LOITER,
    PX4_SUB_MODE_AUTO_RTL,
    SERVE_URL,
    px4_custom_mode,
)
from qr01.log.summary import build_summary
from qr01.ports import PositionSetpoint
from qr01.sim.device_server import DeviceServer
from qr01.sim.judge import PhysicsJudge
from qr01.sim.simulator import Simulator, airframe_of
from qr01.world import Scenario

TELEMETRY_HZ = 50.0
SYS_STATE_HZ = 5.0
PX4_SYSID, PX4_COMPID = 1, 1


def _mode_of(autopilot: Autopilot) -> int:
    if autopilot.mode == Mode.OFFBOARD:
        return px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)
    if autopilot.mode == Mode.LAND:
        return px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LAND)
    if autopilot.mode == Mode.RETURN:
        return px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_RTL)
    return px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LOITER)


class Px4SimServer:
    """One simulated vehicle answering MAVLink as PX4 would.

    Parameters
    ----------
    cfg : VehicleConfig
    scenario : Scenario
    url : str
        pymavlink connection string the server uses (default: send to 127.0.0.1:14540).
    devices_port : int
        UDP port of the loopback transport (ToF frames out, servo commands in).
    speed : float
        Simulated seconds per wall second (1 = real time, as PX4 SITL in lockstep-off mode).
    client_timeout_s : float
        No client heartbeat for this long, after the first one, ends the session.
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        scenario: Scenario,
        url: str = SERVE_URL,
        devices_port: int = DEVICES_PORT,
        speed: float = 1.0,
        client_timeout_s: float = 3.0,
        gear: str | None = None,
    ):
        if not (0.1 <= speed <= 20.0):
            raise ValueError(f"speed must be in [0.1, 20], got {speed}")
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self.m = mavutil.mavlink
        self.cfg, self.scenario, self.speed = cfg, scenario, speed
        self.sim = Simulator(cfg, scenario, gear)  # type: ignore[arg-type]
        self.autopilot = Autopilot(cfg, airframe_of(self.sim))
        self.judge = PhysicsJudge(cfg, scenario)
        self.conn = mavutil.mavlink_connection(
            url, source_system=PX4_SYSID, source_component=PX4_COMPID
        )
        self.devices = DeviceServer(self.sim, devices_port, len(scenario.planes))
        self._origin = np.asarray(cfg.serve.local_origin_m, dtype=float)
        self._requester = (0, 0)
        self.client_timeout_s = client_timeout_s
        self.client_seen_wall: float | None = None
        self._stop = False
        self._t0_wall = time.monotonic()

    # ------------------------------------------------------------------ MAVLink in
    def _ack(self, command: int, ok: bool) -> None:
        result = self.m.MAV_RESULT_ACCEPTED if ok else self.m.MAV_RESULT_DENIED
        self._send_ack(command, result)

    def _send_ack(self, command: int, result: int, copies: int = 1) -> None:
        """COMMAND_ACK addressed to the requester, as PX4 does (``copies``: PX4 acks a mode
        change twice)."""
        to = self._requester
        for _ in range(copies):
            self.conn.mav.command_ack_send(command, result, 0, 0, to[0], to[1])

    def _handle(self, msg: Any) -> None:
        kind, t = msg.get_type(), self.sim.time_s
        if kind == "HEARTBEAT":
            self.client_seen_wall = time.monotonic()
        elif kind == "COMMAND_LONG":
            self._requester = (msg.get_srcSystem(), msg.get_srcComponent())
            if msg.command == self.m.MAV_CMD_COMPONENT_ARM_DISARM:
                ok = self.autopilot.arm() if msg.param1 > 0.5 else self.autopilot.disarm()
                self._ack(msg.command, ok)
            elif msg.command == self.m.MAV_CMD_DO_SET_MODE:
                main = int(msg.param2) if math.isfinite(msg.param2) else -1
                sub = int(msg.param3) if math.isfinite(msg.param3) else -1
                if main == PX4_MAIN_MODE_OFFBOARD:
                    ok = self.autopilot.set_offboard(t)
                elif main == PX4_MAIN_MODE_AUTO and sub == PX4_SUB_MODE_AUTO_LAND:
                    self.autopilot.land()
                    ok = True
                else:
                    ok = False
                result = self.m.MAV_RESULT_ACCEPTED if ok else self.m.MAV_RESULT_DENIED
                self._send_ack(msg.command, result, self.cfg.serve.mode_change_acks)
            else:
                self._send_ack(msg.command, self.m.MAV_RESULT_UNSUPPORTED)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.autopilot.send_setpoint(self._setpoint(msg), t)

    def _setpoint(self, msg: Any) -> PositionSetpoint:
        mask = msg.type_mask
        pos = [math.nan if mask & bit else v for bit, v in ((1, msg.x), (2, msg.y), (4, msg.z))]
        vel = [0.0 if mask & bit else v for bit, v in ((8, msg.vx), (16, msg.vy), (32, msg.vz))]
        yaw = 0.0 if mask & 1024 else yaw_ned_to_enu(msg.yaw)
        world = ned_to_enu(pos) + self._origin  # served local frame -> the simulator's world
        return PositionSetpoint(world, yaw, ned_to_enu(vel))

    def _poll_mavlink(self) -> None:
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            self._handle(msg)

    # ------------------------------------------------------------------ MAVLink out
    def _send_heartbeat(self) -> None:
        base = self.m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.autopilot.armed:
            base |= self.m.MAV_MODE_FLAG_SAFETY_ARMED
        state = self.m.MAV_STATE_ACTIVE if self.autopilot.armed else self.m.MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(
            self.m.MAV_TYPE_QUADROTOR,
            self.m.MAV_AUTOPILOT_PX4,
            base,
            _mode_of(self.autopilot),
            state,
        )

    def _send_state(self) -> None:
        o = self.sim.odometry()
        ms = self._time_boot_ms()
        p, v = enu_to_ned(o.position_m - self._origin), enu_to_ned(o.velocity_mps)
        self.conn.mav.local_position_ned_send(ms, *(float(x) for x in p), *(float(x) for x in v))
        q = quat_enu_flu_to_ned_frd(o.quat_wxyz)
        w = o.angular_velocity_radps
        self.conn.mav.attitude_quaternion_send(
            ms, *(float(x) for x in q), float(w[0]), -float(w[1]), -float(w[2])
        )

    def _time_boot_ms(self) -> int:
        """PX4's clock: time since boot, which did not start with the simulation."""
        return int((self.cfg.serve.boot_time_s + self.sim.time_s) * 1000) & 0xFFFFFFFF

    def _send_sys_state(self) -> None:
        landed = (
            self.m.MAV_LANDED_STATE_ON_GROUND
            if self.autopilot.landed
            else self.m.MAV_LANDED_STATE_IN_AIR
        )
        self.conn.mav.extended_sys_state_send(self.m.MAV_VTOL_STATE_UNDEFINED, landed)

    # ------------------------------------------------------------------ loop
    def _every(self, hz: float, dt: float) -> int:
        return max(1, round(1.0 / hz / dt))

    def run(self, max_time_s: float = 3600.0) -> dict[str, Any]:
        """Serve until the client leaves (or a signal, or ``max_time_s``); return the summary."""
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: setattr(self, "_stop", True))
        ctrl_dt = 1.0 / self.cfg.autopilot.control_hz
        nstep = max(1, round(ctrl_dt / self.sim.timestep_s))
        ctrl_dt = nstep * self.sim.timestep_s
        rates = {
            "hb": 1.0,
            "state": TELEMETRY_HZ,
            "sys": SYS_STATE_HZ,
            "tof": self.cfg.tof.rate_hz,
            "judge": self.cfg.judge.rate_hz,
        }
        every = {name: self._every(hz, ctrl_dt) for name, hz in rates.items()}
        k = 0
        while not self._stop and self.sim.time_s < max_time_s:
            self._poll_mavlink()
            self.devices.poll()
            if k % every["hb"] == 0:
                self._send_heartbeat()
            if k % every["state"] == 0:
                self._send_state()
            if k % every["sys"] == 0:
                self._send_sys_state()
            if k % every["tof"] == 0:
                self.devices.send_frame()
            if k % every["judge"] == 0:
                self.judge.observe_sim(self.sim, self.autopilot.armed)
            p, v, q, w = self.sim.state_lists()
            self.sim.set_rotor_thrusts(self.autopilot.update(self.sim.time_s, p, v, q, w))
            self.sim.step(nstep)
            k += 1
            self._pace()
            if self._client_gone():
                break
        return self.summary()

    def _pace(self) -> None:
        """Hold simulated time to ``speed`` x wall time (sleep when ahead)."""
        ahead = self.sim.time_s / self.speed - (time.monotonic() - self._t0_wall)
        if ahead > 0.002:
            time.sleep(ahead)

    def _client_gone(self) -> bool:
        seen = self.client_seen_wall
        return seen is not None and time.monotonic() - seen > self.client_timeout_s

    def summary(self) -> dict[str, Any]:
        """Physics-judged landings, built as ``qr01 simulate`` builds its summary."""
        attempts = self.devices.attempts  # the client mission's record, as last sent
        landings = self.judge.outcomes(self.cfg, self.scenario.planes, attempts)
        return build_summary(
            landings,
            source="sim serve",
            gear=self.sim.gear,
            seed=self.scenario.seed,
            sim_time_s=self.sim.time_s,
            wall_time_s=time.monotonic() - self._t0_wall,
            interrupted=self._stop,
        )

    def close(self) -> None:
        self.conn.close()
        self.devices.close()
