"""PX4 over MAVLink (pymavlink): the :class:`~qr01.control.mission.VehicleLink` of the real
drone, and of ``qr01 sim serve``.

- heartbeats both ways (ours at 1 Hz as an onboard controller; the autopilot's tell us armed
  state and mode, and their absence for ``heartbeat_timeout_s`` means the link is lost);
- arming (MAV_CMD_COMPONENT_ARM_DISARM) and offboard (MAV_CMD_DO_SET_MODE, param1 = 1
  custom-mode flag, param2 = 6 PX4 main mode OFFBOARD) wait for COMMAND_ACK;
- the last set-point is re-sent at ``stream_hz`` (>= 10 Hz) by a background thread, before and
  during offboard, as SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED;
- LOCAL_POSITION_NED, ATTITUDE_QUATERNION and EXTENDED_SYS_STATE come in and are converted to
  ENU/FLU in :mod:`qr01.hw.frames`, the only place that knows PX4's frames.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from qr01.control.flight import PositionSetpoint
from qr01.hw.frames import (
    enu_to_ned,
    frd_to_flu,
    ned_to_enu,
    quat_ned_frd_to_enu_flu,
    yaw_enu_to_ned,
)
from qr01.ports import Odometry

PX4_MAIN_MODE_OFFBOARD = 6
PX4_MAIN_MODE_AUTO = 4
PX4_SUB_MODE_AUTO_LOITER = 3
PX4_SUB_MODE_AUTO_LAND = 6
# ignore acceleration and yaw rate; position (NaN allowed), velocity and yaw are used
SETPOINT_TYPE_MASK = 64 | 128 | 256 | 2048
#: PX4 SITL's offboard API port: ``qr01 fly`` listens there (udpin), the stand-in sends there.
SITL_OFFBOARD_PORT = 14540
SERVE_URL = f"udpout:127.0.0.1:{SITL_OFFBOARD_PORT}"
FLY_URL = f"udpin:127.0.0.1:{SITL_OFFBOARD_PORT}"
COMPANION_SYSID = 1
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER


class LinkError(RuntimeError):
    """The autopilot could not be reached, or the link was lost."""


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's 32-bit custom mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


def px4_main_mode(custom_mode: int) -> int:
    """Main mode out of PX4's custom mode."""
    return (custom_mode >> 16) & 0xFF


@dataclass
class _State:
    last_heartbeat: float = -math.inf
    armed: bool = False
    custom_mode: int = 0
    landed: bool = True
    position_ned: tuple[float, float, float] | None = None
    velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_ned_frd: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rates_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    time_boot_s: float = 0.0


class MavlinkVehicle:
    """A PX4 autopilot over MAVLink.

    Parameters
    ----------
    url : str
        pymavlink connection string, e.g. ``udpin:127.0.0.1:14540`` (PX4 SITL's offboard
        port) or ``/dev/serial0,921600`` on the Pi.
    stream_hz : float
        Set-point stream rate (PX4 needs more than 2 Hz; we default to 20 Hz).
    heartbeat_timeout_s : float
        No autopilot heartbeat for this long means the link is lost.
    """

    def __init__(self, url: str, stream_hz: float = 20.0, heartbeat_timeout_s: float = 3.0):
        if stream_hz < 10.0:
            raise ValueError(f"stream_hz must be >= 10 (PX4 offboard rule), got {stream_hz}")
        # pymavlink reads MAVLINK20 at import: speak MAVLink 2 like PX4
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self._mavutil = mavutil
        self.url = url
        self.conn = mavutil.mavlink_connection(
            url, source_system=COMPANION_SYSID, source_component=COMPANION_COMPID
        )
        self.stream_hz, self.heartbeat_timeout_s = stream_hz, heartbeat_timeout_s
        self.state = _State()
        self._lock = threading.Lock()
        self._acks: dict[int, int] = {}
        self._setpoint: PositionSetpoint | None = None
        self._target = (1, 1)
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._reader, daemon=True),
            threading.Thread(target=self._writer, daemon=True),
        ]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ threads
    def _reader(self) -> None:
        m = self._mavutil.mavlink
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except OSError:
                continue
            if msg is None:
                continue
            kind = msg.get_type()
            s = self.state
            if kind == "HEARTBEAT" and msg.autopilot != m.MAV_AUTOPILOT_INVALID:
                s.last_heartbeat = time.monotonic()
                s.armed = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
                s.custom_mode = msg.custom_mode
                self._target = (msg.get_srcSystem(), msg.get_srcComponent())
            elif kind == "LOCAL_POSITION_NED":
                s.position_ned = (msg.x, msg.y, msg.z)
                s.velocity_ned = (msg.vx, msg.vy, msg.vz)
                s.time_boot_s = msg.time_boot_ms / 1000.0
            elif kind == "ATTITUDE_QUATERNION":
                s.quat_ned_frd = (msg.q1, msg.q2, msg.q3, msg.q4)
                s.rates_frd = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            elif kind == "EXTENDED_SYS_STATE":
                s.landed = msg.landed_state == m.MAV_LANDED_STATE_ON_GROUND
            elif kind == "COMMAND_ACK":
                self._acks[msg.command] = msg.result

    def _writer(self) -> None:
        m = self._mavutil.mavlink
        next_hb = 0.0
        period = 1.0 / self.stream_hz
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                if now >= next_hb:
                    self.conn.mav.heartbeat_send(
                        m.MAV_TYPE_ONBOARD_CONTROLLER,
                        m.MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        m.MAV_STATE_ACTIVE,
                    )
                    next_hb = now + 1.0
                if self._setpoint is not None:
                    self._send_setpoint(self._setpoint)
            self._stop.wait(period)

    def _send_setpoint(self, sp: PositionSetpoint) -> None:
        m = self._mavutil.mavlink
        pos = enu_to_ned(sp.position_m)
        vel = enu_to_ned(sp.velocity_mps)
        self.conn.mav.set_position_target_local_ned_send(
            int(self.state.time_boot_s * 1000) & 0xFFFFFFFF,
            self._target[0],
            self._target[1],
            m.MAV_FRAME_LOCAL_NED,
            SETPOINT_TYPE_MASK,
            float(pos[0]),
            float(pos[1]),
            float(pos[2]),
            float(vel[0]),
            float(vel[1]),
            float(vel[2]),
            0.0,
            0.0,
            0.0,
            yaw_enu_to_ned(sp.yaw_rad),
            0.0,
        )

    # ------------------------------------------------------------------ state
    @property
    def lost(self) -> bool:
        """True once the autopilot's heartbeats stopped for ``heartbeat_timeout_s``."""
        return time.monotonic() - self.state.last_heartbeat > self.heartbeat_timeout_s

    @property
    def armed(self) -> bool:
        return self.state.armed

    @property
    def landed(self) -> bool:
        return self.state.landed

    @property
    def offboard(self) -> bool:
        """Whether PX4 reports the OFFBOARD main mode."""
        return px4_main_mode(self.state.custom_mode) == PX4_MAIN_MODE_OFFBOARD

    def wait_for_autopilot(self, timeout_s: float = 30.0) -> None:
        """Block until the autopilot's heartbeat and local position arrive.

        Raises
        ------
        LinkError
            If nothing arrives within ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not self.lost and self.state.position_ned is not None:
                return
            time.sleep(0.05)
        raise LinkError(
            f"no PX4 heartbeat and local position on {self.url} within {timeout_s:.0f} s"
        )

    def odometry(self) -> Odometry | None:
        """Latest state in ENU/FLU, or None before the first LOCAL_POSITION_NED."""
        s = self.state
        if s.position_ned is None:
            return None
        return Odometry(
            time_s=s.time_boot_s,
            position_m=ned_to_enu(s.position_ned),
            quat_wxyz=quat_ned_frd_to_enu_flu(s.quat_ned_frd),
            velocity_mps=ned_to_enu(s.velocity_ned),
            angular_velocity_radps=frd_to_flu(s.rates_frd),
            acceleration_mps2=np.zeros(3),
        )

    # ------------------------------------------------------------------ commands
    def send_setpoint(self, sp: PositionSetpoint, time_s: float) -> None:
        """Replace the streamed set-point (sent at once and then at ``stream_hz``)."""
        with self._lock:
            self._setpoint = sp
            self._send_setpoint(sp)

    def _command(self, command: int, *params: float, timeout_s: float = 1.5) -> bool:
        m = self._mavutil.mavlink
        p = list(params) + [0.0] * (7 - len(params))
        self._acks.pop(command, None)
        with self._lock:
            self.conn.mav.command_long_send(self._target[0], self._target[1], command, 0, *p)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if command in self._acks:
                return self._acks.pop(command) == m.MAV_RESULT_ACCEPTED
            time.sleep(0.01)
        return False

    def set_offboard(self, time_s: float) -> bool:
        """MAV_CMD_DO_SET_MODE to PX4's OFFBOARD; True if acknowledged as accepted."""
        m = self._mavutil.mavlink
        return self._command(
            m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_MODE_OFFBOARD
        )

    def arm(self) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM with param1 = 1."""
        return self._command(self._mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def disarm(self) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM with param1 = 0 (PX4 refuses it in the air)."""
        return self._command(self._mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    def close(self) -> None:
        """Stop the threads and close the connection."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self.conn.close()
