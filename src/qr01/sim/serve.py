"""``qr01 sim serve``: the simulation behind a PX4-like MAVLink interface, in real time.

A stand-in for PX4 SITL that third-party clients (MAVSDK, pymavlink scripts, MAVProxy) can fly,
answering as PX4 main (v1.17-dev) does for what it implements and refusing the rest as PX4
refuses an unknown request. docs/onboard.md has the table; in short:

- out: HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ATTITUDE, GLOBAL_POSITION_INT,
  GPS_RAW_INT, HOME_POSITION, SYS_STATUS (health bits, pre-arm check), BATTERY_STATUS (a 3S
  model, :mod:`qr01.sim.battery`), EXTENDED_SYS_STATE (PX4's landed states), SYSTEM_TIME,
  TIMESYNC requests, each at a rate SET_MESSAGE_INTERVAL can change;
  AUTOPILOT_VERSION on request;
- commands (COMMAND_LONG and COMMAND_INT, each acked to the requester): arm/disarm (force with
  param2 = 21196), DO_SET_MODE (custom mode: OFFBOARD, AUTO.LOITER, AUTO.TAKEOFF, AUTO.LAND,
  AUTO.RTL), NAV_TAKEOFF (MIS_TAKEOFF_ALT), NAV_LAND, NAV_RETURN_TO_LAUNCH, REQUEST_MESSAGE,
  REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION, SET_MESSAGE_INTERVAL; anything else
  UNSUPPORTED; commands for another system or component are ignored (no ack), as PX4;
- set-points: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED and MAV_FRAME_BODY_NED (the
  two frames PX4 main accepts; others get PX4's STATUSTEXT "coordinate frame N unsupported"),
  SET_POSITION_TARGET_GLOBAL_INT (global and relative-altitude frames), SET_ATTITUDE_TARGET;
  non-finite values never reach the autopilot;
- TIMESYNC and PING answered, LOG_REQUEST_LIST with "no logs", SERIAL_CONTROL with "no shell";
- parameters (PARAM_REQUEST_LIST / READ / SET) from :mod:`qr01.sim.px4_params`;
- missions and FTP are refused (MISSION_COUNT 0 / MISSION_ACK UNSUPPORTED, FTP NAK; MISSION_INT
  is announced so that clients ask).

The simulated ToF frames and the servo travel over the loopback transport of
:mod:`qr01.hw.devices`. The session ends on SIGINT/SIGTERM, at ``max_time_s``, or once the
client has sent nothing for COM_DL_LOSS_T (``serve.client_lost_s``) and the vehicle is
disarmed; until then the vehicle does what PX4 does (NAV_DLL_ACT 0: nothing; the offboard
stream's loss triggers COM_OBL_RC_ACT). The server then judges every plane from the physics
and returns the summary in the format of ``qr01 simulate``.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qr01.config import VehicleConfig
from qr01.geometry import GRAVITY_MPS2, euler_zyx
from qr01.hw.devices import DEVICES_PORT
from qr01.hw.frames import (
    enu_to_ned,
    frd_to_flu,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
    yaw_ned_to_enu,
)
from qr01.hw.mavlink_link import (
    SERVE_URL,
    exclusive_loopback,
    px4_custom_mode,
    pymavlink2,
)
from qr01.hw.signing import SignedLink, TimestampFile, signing_report
from qr01.log.summary import build_summary
from qr01.ports import PositionSetpoint
from qr01.px4 import (
    PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_OFFBOARD,
    PX4_SUB_MODE_AUTO_LAND,
    PX4_SUB_MODE_AUTO_LOITER,
    PX4_SUB_MODE_AUTO_RTL,
    PX4_SUB_MODE_AUTO_TAKEOFF,
)
from qr01.px4like.autopilot import AttitudeTarget, Autopilot, LandedState, Mode
from qr01.px4like.flight import FlightGains
from qr01.sim import px4_params
from qr01.sim.battery import Battery
from qr01.sim.device_server import DeviceServer
from qr01.sim.rates import Every
from qr01.sim.sensors import geodetic_to_enu, geodetic_wire
from qr01.sim.sim_world import SimWorld
from qr01.sim.simulator import Simulator, airframe_of
from qr01.world import Scenario

PX4_SYSID, PX4_COMPID = 1, 1
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air (PX4: a kill)
FORCE_DISARM_MAGIC = 21196
#: v1.17.0 as PX4 encodes it (major, minor, patch, type 0 = dev)
FLIGHT_SW_VERSION = (1 << 24) | (17 << 16)
STATUSTEXT_EVERY_S = 1.0  # the same warning at most once per second (wall)

#: default stream rates (Hz, simulated time); SET_MESSAGE_INTERVAL changes them
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "LOCAL_POSITION_NED": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "ATTITUDE": 20.0,
    "GLOBAL_POSITION_INT": 10.0,
    "GPS_RAW_INT": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "SYS_STATUS": 2.0,
    "BATTERY_STATUS": 1.0,
    "HOME_POSITION": 0.5,
    "SYSTEM_TIME": 1.0,  # PX4's onboard-mode rates (mavlink_main.cpp)
    "TIMESYNC": 10.0,
}
#: served landed states (MAV_LANDED_STATE)
_LANDED = {
    LandedState.ON_GROUND: 1,
    LandedState.IN_AIR: 2,
    LandedState.TAKEOFF: 3,
    LandedState.LANDING: 4,
}


def _mode_of(autopilot: Autopilot) -> int:
    if autopilot.mode == Mode.OFFBOARD:
        return px4_custom_mode(PX4_MAIN_MODE_OFFBOARD)
    if autopilot.mode == Mode.LAND:
        return px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LAND)
    if autopilot.mode == Mode.RETURN:
        return px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_RTL)
    if autopilot.mode == Mode.TAKEOFF:
        return px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_TAKEOFF)
    return px4_custom_mode(PX4_MAIN_MODE_AUTO, PX4_SUB_MODE_AUTO_LOITER)


def _finite_or_nan(v: ArrayLike) -> NDArray[np.float64]:
    """``v`` with every non-finite entry as NaN, "not controlled" (the frame maps of
    :mod:`qr01.hw.frames` keep each NaN on its own axis)."""
    v = np.asarray(v, dtype=float)
    return np.where(np.isfinite(v), v, math.nan)


class _LocalTarget:
    """A SET_POSITION_TARGET_GLOBAL_INT seen as the local-frame message it stands for."""

    def __init__(self, msg: Any, frame: int, ned: NDArray[np.float64]):
        self.coordinate_frame, self.type_mask = frame, msg.type_mask
        self.x, self.y, self.z = (float(c) for c in ned)
        self.vx, self.vy, self.vz = msg.vx, msg.vy, msg.vz
        self.afx, self.afy, self.afz = msg.afx, msg.afy, msg.afz
        self.yaw, self.yaw_rate = msg.yaw, msg.yaw_rate


class _GuardedServo:
    """The simulator as the device server's servo sink: non-finite targets are dropped."""

    def __init__(self, sim: Simulator):
        self._sim = sim

    def command(self, servo_rad: float) -> None:
        if math.isfinite(servo_rad) and abs(servo_rad) < 10.0:
            self._sim.command(servo_rad)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sim, name)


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
    client_timeout_s : float, optional
        No MAVLink from the client for this long (wall s) counts as the client gone (default:
        ``cfg.serve.client_lost_s``, PX4's COM_DL_LOSS_T).
    gear : str, optional
    signing_key : bytes, optional
        MAVLink 2 signing key, as PX4 with a provisioned key: everything sent is signed, and
        messages not signed with it are refused (PX4's unsigned exceptions aside). None: no
        key until a client provisions one with SETUP_SIGNING, as PX4.
    signing_timestamps : TimestampFile, optional
        Where the key's last signing timestamp is kept across sessions, so that traffic
        captured in an earlier session is refused (:class:`qr01.hw.signing.TimestampFile`).
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        scenario: Scenario,
        url: str = SERVE_URL,
        devices_port: int = DEVICES_PORT,
        speed: float = 1.0,
        client_timeout_s: float | None = None,
        gear: str | None = None,
        signing_key: bytes | None = None,
        signing_timestamps: TimestampFile | None = None,
    ):
        if not (0.1 <= speed <= 20.0):
            raise ValueError(f"speed must be in [0.1, 20], got {speed}")
        mavutil = pymavlink2()
        self.m = mavutil.mavlink
        self.cfg, self.scenario, self.speed = cfg, scenario, speed
        self.world = SimWorld(cfg, scenario, gear)  # type: ignore[arg-type]
        self.sim = self.world.sim
        self.judge = self.world.judge
        self.autopilot = Autopilot(cfg, airframe_of(self.sim))
        self.battery = Battery(capacity_mah=cfg.serve.battery_capacity_mah)
        self.conn = mavutil.mavlink_connection(
            url, source_system=PX4_SYSID, source_component=PX4_COMPID
        )
        self.conn.mav.robust_parsing = True  # bad bytes are BAD_DATA, never an exception
        exclusive_loopback(self.conn)  # replies come to 127.0.0.1 only, not every interface
        self.signed = (
            None
            if signing_key is None
            else SignedLink(self.conn, signing_key, timestamps=signing_timestamps)
        )
        self.devices = DeviceServer(_GuardedServo(self.sim), devices_port, len(scenario.planes))
        self._origin = np.asarray(cfg.serve.local_origin_m, dtype=float)
        self._home_world = np.asarray(self.sim.odometry().position_m, dtype=float)
        self._requester = (0, 0)
        self.client_timeout_s = (
            float(cfg.serve.client_lost_s) if client_timeout_s is None else client_timeout_s
        )
        self.client_seen_wall: float | None = None
        # each served stream's schedule; None: stopped by SET_MESSAGE_INTERVAL -1
        self._streams: dict[str, Every | None] = {
            name: Every(hz) for name, hz in DEFAULT_RATES_HZ.items()
        }
        self._texts: dict[str, float] = {}
        self._text_id = 0
        self.bad_messages = 0  # messages that could not be handled (never fatal)
        self.messages_in = 0  # every decoded message, BAD_DATA included
        self._stop = False
        self._t0_wall = time.monotonic()
        self._t0_ns = time.monotonic_ns() - round(cfg.serve.boot_time_s * 1e9)  # PX4's boot

    # ------------------------------------------------------------------ parameters
    def apply_config(self, cfg: VehicleConfig) -> None:
        """Use ``cfg`` from now on: the autopilot's rules, the cascade's gains and limits."""
        self.cfg = cfg
        self.autopilot.cfg = cfg.autopilot
        self.autopilot.controller.gains = FlightGains.from_config(cfg.flight)

    def _send_param(self, index: int) -> None:
        p = px4_params.PARAMS[index]
        kind = self.m.MAV_PARAM_TYPE_INT32 if p.type == "INT32" else self.m.MAV_PARAM_TYPE_REAL32
        derived = {"hover_thrust": self._hover_thrust()}
        value = px4_params.encode(p, px4_params.get_value(self.cfg, p, derived))
        self.conn.mav.param_value_send(p.name.encode(), value, kind, len(px4_params.PARAMS), index)

    def _param_error(self, name: str, error: int, index: int = -1) -> None:
        """PARAM_ERROR to the requester: PX4 names the parameter asked for, or (asked by
        index) the index with an empty name, so that the client can match it."""
        to = self._requester
        self.conn.mav.param_error_send(to[0], to[1], name.encode()[:16], index, error)

    def _handle_param(self, msg: Any, kind: str) -> None:
        if kind == "PARAM_REQUEST_LIST":
            for i in range(len(px4_params.PARAMS)):
                self._send_param(i)
            return
        name = msg.param_id.split("\x00")[0] if isinstance(msg.param_id, str) else ""
        p = px4_params.BY_NAME.get(name)
        if kind == "PARAM_REQUEST_READ":
            idx = msg.param_index
            if 0 <= idx < len(px4_params.PARAMS):
                self._send_param(idx)
            elif idx < 0 and p is not None:
                self._send_param(px4_params.PARAMS.index(p))
            elif idx >= 0:
                self._param_error("", self.m.MAV_PARAM_ERROR_DOES_NOT_EXIST, idx)
            else:
                self._param_error(name, self.m.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        # PARAM_SET: always answered with the value held, as PX4 does
        if p is None:
            self._param_error(name, self.m.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        want = self.m.MAV_PARAM_TYPE_INT32 if p.type == "INT32" else self.m.MAV_PARAM_TYPE_REAL32
        if p.read_only:
            self._param_error(name, self.m.MAV_PARAM_ERROR_READ_ONLY)
        elif msg.param_type != want:
            self._statustext(f"param type mismatch: {name}", self.m.MAV_SEVERITY_ERROR)
        else:
            new = px4_params.with_value(self.cfg, p, px4_params.decode(p, msg.param_value))
            if new is None:
                self._statustext(f"param {name}: value refused", self.m.MAV_SEVERITY_WARNING)
            else:
                self.apply_config(new)
        self._send_param(px4_params.PARAMS.index(p))

    # ------------------------------------------------------------------ MAVLink in
    def _send_ack(self, command: int, result: int, copies: int = 1) -> None:
        """COMMAND_ACK addressed to the requester, as PX4 does (``copies``: PX4 acks a mode
        change twice)."""
        to = self._requester
        for _ in range(copies):
            self.conn.mav.command_ack_send(command, result, 0, 0, to[0], to[1])

    def _statustext(self, text: str, severity: int) -> None:
        """PX4's mavlink_log: a STATUSTEXT, the same one at most once per second."""
        now = time.monotonic()
        if now - self._texts.get(text, -math.inf) < STATUSTEXT_EVERY_S:
            return
        self._texts[text] = now
        data = text.encode()[:200]
        if len(data) <= 50:
            self.conn.mav.statustext_send(severity, data)
            return
        self._text_id = self._text_id % 0xFFFF + 1  # MAVLink 2 chunks share an id
        for seq, k in enumerate(range(0, len(data), 50)):
            self.conn.mav.statustext_send(severity, data[k : k + 50], self._text_id, seq)

    @staticmethod
    def _for_us(msg: Any) -> bool:
        """Addressed to this autopilot: system 1 or broadcast, component 1 or broadcast."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, PX4_SYSID) and tc in (0, PX4_COMPID)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA" or (msg.get_srcSystem() == PX4_SYSID and msg.get_srcComponent() == 1):
            return
        self.client_seen_wall = time.monotonic()  # any message: the client is there
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(msg):
                return  # PX4 ignores commands for other systems: no ack
            self._requester = (msg.get_srcSystem(), msg.get_srcComponent())
            if kind == "COMMAND_LONG":
                params = [msg.param1, msg.param2, msg.param3, msg.param4]
                params += [msg.param5, msg.param6, msg.param7]
            else:
                params = [msg.param1, msg.param2, msg.param3, msg.param4]
                params += [msg.x * 1e-7, msg.y * 1e-7, msg.z]
            self._command(msg.command, [float(p) for p in params])
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(msg):
                self._position_target(msg)
        elif kind == "SET_POSITION_TARGET_GLOBAL_INT":
            if self._for_us(msg):
                self._global_target(msg)
        elif kind == "SET_ATTITUDE_TARGET":
            if self._for_us(msg):
                self._attitude_target(msg)
        elif kind in ("TIMESYNC", "PING", "LOG_REQUEST_LIST", "SERIAL_CONTROL"):
            self._answer(msg, kind)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            if msg.target_system == PX4_SYSID and msg.target_component in (0, PX4_COMPID):
                self._requester = (msg.get_srcSystem(), msg.get_srcComponent())
                self._handle_param(msg, kind)
        elif kind == "MISSION_REQUEST_LIST" and self._for_us(msg):
            # no mission stored: PX4 answers an empty list
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            self.conn.mav.mission_count_send(*src, 0, getattr(msg, "mission_type", 0))
        elif kind in ("MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT"):
            if self._for_us(msg):
                src = (msg.get_srcSystem(), msg.get_srcComponent())
                self.conn.mav.mission_ack_send(
                    *src, self.m.MAV_MISSION_UNSUPPORTED, getattr(msg, "mission_type", 0)
                )
                self._statustext("missions are not supported", self.m.MAV_SEVERITY_WARNING)
        elif kind == "FILE_TRANSFER_PROTOCOL" and msg.target_system in (0, PX4_SYSID):
            self._ftp_nak(msg)
        elif kind in ("MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE") and self._for_us(msg):
            self._statustext("manual control not supported", self.m.MAV_SEVERITY_WARNING)
        elif kind == "SETUP_SIGNING" and self._for_us(msg):
            self._setup_signing(bytes(msg.secret_key), int(msg.initial_timestamp))

    def _answer(self, msg: Any, kind: str) -> None:
        """The requests PX4 answers whatever it flies (``mavlink_timesync.cpp``,
        ``mavlink_receiver.cpp``, ``mavlink_log_handler.cpp``)."""
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mav = self.conn.mav
        if kind == "TIMESYNC" and msg.tc1 == 0:  # a request: our clock (ns), their stamp
            # (PX4 also fills target_system/component, which pymavlink's common.xml lacks)
            mav.timesync_send(time.monotonic_ns() - self._t0_ns, msg.ts1)
        elif kind == "PING" and msg.target_system == 0 and msg.target_component == 0:
            mav.ping_send(msg.time_usec, msg.seq, *src)
        elif kind == "LOG_REQUEST_LIST" and self._for_us(msg):
            # the log protocol's answer when there is none: one entry, id 0, num_logs 0
            mav.log_entry_send(0, 0, 0, 0, 0)
        elif kind == "SERIAL_CONTROL" and self._for_us(msg):
            m = self.m
            if (
                msg.device == m.SERIAL_CONTROL_DEV_SHELL
                and not msg.flags & m.SERIAL_CONTROL_FLAG_REPLY
            ):
                text = list(b"qr01 sim serve has no shell\n")
                mav.serial_control_send(
                    m.SERIAL_CONTROL_DEV_SHELL,
                    m.SERIAL_CONTROL_FLAG_REPLY,
                    0,
                    0,
                    len(text),
                    text + [0] * (70 - len(text)),
                )

    def _setup_signing(self, key: bytes, initial_timestamp: int) -> None:
        """PX4's SETUP_SIGNING rule: unsigned it provisions a first key; once a key is set it
        arrives only signed (anything else was refused before here) and replaces the key, or
        with an all-zero key turns signing off; never while armed. The new key starts above
        the old one's timestamp and the message's."""
        if self.autopilot.armed:
            self._statustext("MAVLink signing: rejected while armed", self.m.MAV_SEVERITY_WARNING)
            return
        old = self.signed
        if old is not None:
            old.close()
        if not any(key):
            if old is not None:
                self.conn.disable_signing()
                self.signed = None
            return
        floor = max(old.timestamp if old is not None else 0, initial_timestamp - 1)
        self.signed = SignedLink(self.conn, key, floor=floor)

    def _ftp_nak(self, msg: Any) -> None:
        """FTP is not served (not announced in AUTOPILOT_VERSION): NAK every request."""
        req = bytes(msg.payload)
        if len(req) < 12:
            return
        seq = (int.from_bytes(req[0:2], "little") + 1) & 0xFFFF
        nak = bytearray(251)
        nak[0:2] = seq.to_bytes(2, "little")
        nak[2], nak[3], nak[4], nak[5] = req[2], 129, 1, req[3]  # session, NAK, size, req op
        nak[12] = 1  # error: Fail
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self.conn.mav.file_transfer_protocol_send(0, src[0], src[1], list(nak))

    def _command(self, command: int, p: list[float]) -> None:
        m, ap = self.m, self.autopilot
        ok = m.MAV_RESULT_ACCEPTED
        denied = m.MAV_RESULT_DENIED
        if command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] > 0.5:
                was_armed = ap.armed
                res = ok if ap.arm() else denied  # armed already: ACCEPTED, as PX4
                if res == ok and not was_armed:
                    self._home_world = np.asarray(self.sim.odometry().position_m, dtype=float)
            else:
                force = round(p[1]) == FORCE_DISARM_MAGIC if math.isfinite(p[1]) else False
                res = ok if ap.disarm(force=force) else denied
                if res == denied:
                    self._statustext("Disarming denied: not landed", m.MAV_SEVERITY_CRITICAL)
            self._send_ack(command, res)
        elif command == m.MAV_CMD_DO_SET_MODE:
            # PX4's commander: a mode change it cannot make is TEMPORARILY_REJECTED
            res = ok if self._set_mode(p) else m.MAV_RESULT_TEMPORARILY_REJECTED
            self._send_ack(command, res, self.cfg.serve.mode_change_acks)
        elif command == m.MAV_CMD_NAV_TAKEOFF:
            # param7: altitude AMSL (m); NaN: MIS_TAKEOFF_ALT above home, as PX4
            rel = self.cfg.serve.takeoff_alt_m
            if math.isfinite(p[6]):
                rel = p[6] - (self.cfg.px4.home_alt_m + float(self._home_world[2]))
            self._send_ack(command, ok if self._takeoff(rel) else denied)
        elif command == m.MAV_CMD_NAV_LAND:
            ap.land()
            self._send_ack(command, ok)
        elif command == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._send_ack(command, ok if ap.return_to_launch() else denied)
        elif command in (
            m.MAV_CMD_REQUEST_MESSAGE,
            m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            m.MAV_CMD_GET_HOME_POSITION,
        ):
            msg_id = {
                m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: m.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                m.MAV_CMD_GET_HOME_POSITION: m.MAVLINK_MSG_ID_HOME_POSITION,
            }.get(command, round(p[0]) if math.isfinite(p[0]) else -1)
            self._send_ack(
                command, ok if self._send_requested(msg_id) else m.MAV_RESULT_UNSUPPORTED
            )
        elif command == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._send_ack(command, ok if self._set_interval(p[0], p[1]) else m.MAV_RESULT_FAILED)
        else:
            self._send_ack(command, m.MAV_RESULT_UNSUPPORTED)

    def _set_mode(self, p: list[float]) -> bool:
        """MAV_CMD_DO_SET_MODE: only with the custom-mode flag in param1, as PX4 needs."""
        ap, t = self.autopilot, self.sim.time_s
        if not all(math.isfinite(v) for v in p[:3]):
            return False
        if not int(p[0]) & self.m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            # PX4 reads the base mode then (AUTO_ENABLED: mission, MANUAL_INPUT: manual
            # modes), none of which the stand-in flies; with neither it says this
            self._statustext("Unsupported base mode", self.m.MAV_SEVERITY_CRITICAL)
            return False
        main, sub = int(p[1]), int(p[2])
        if main == PX4_MAIN_MODE_OFFBOARD:
            return ap.set_offboard(t)
        if main != PX4_MAIN_MODE_AUTO:
            self._statustext("Unsupported main mode", self.m.MAV_SEVERITY_CRITICAL)
            return False
        if sub == PX4_SUB_MODE_AUTO_LOITER:
            return ap.hold()
        if sub == PX4_SUB_MODE_AUTO_LAND:
            ap.land()
            return True
        if sub == PX4_SUB_MODE_AUTO_TAKEOFF:
            return self._takeoff(self.cfg.serve.takeoff_alt_m)
        if sub == PX4_SUB_MODE_AUTO_RTL:
            return ap.return_to_launch()
        return False

    def _takeoff(self, rel_m: float) -> bool:
        """AUTO.TAKEOFF to ``rel_m`` above home. Above that already: PX4's navigator does not
        descend; it warns and takes off to where the vehicle is (``takeoff.cpp``)."""
        ap = self.autopilot
        here = float(self.sim.odometry().position_m[2] - self._home_world[2])
        if ap.armed and not ap.landed and math.isfinite(rel_m) and rel_m < here:
            self._statustext("Already higher than takeoff altitude", self.m.MAV_SEVERITY_CRITICAL)
            rel_m = here
        return ap.takeoff(rel_m)

    def _send_requested(self, msg_id: int) -> bool:
        m = self.m
        senders: dict[int, Callable[[], None]] = {
            m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._send_autopilot_version,
            m.MAVLINK_MSG_ID_HOME_POSITION: self._send_home,
        }
        for name in self._streams:
            senders.setdefault(getattr(m, f"MAVLINK_MSG_ID_{name}"), self._sender(name))
        send = senders.get(msg_id)
        if send is None:
            return False
        send()
        return True

    def _set_interval(self, msg_id: float, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: -1 stops a stream, 0 restores its default; ours only."""
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return False
        names = {getattr(self.m, f"MAVLINK_MSG_ID_{n}"): n for n in DEFAULT_RATES_HZ}
        name = names.get(round(msg_id))
        if name is None:
            return False
        if interval_us < 0:
            hz = 0.0
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ[name]
        else:
            hz = min(1e6 / interval_us, self.cfg.autopilot.control_hz)
        # the new rate starts now: its first message at this tick
        self._streams[name] = Every(hz) if hz > 0.0 else None
        return True

    def _position_target(self, msg: Any) -> None:
        """SET_POSITION_TARGET_LOCAL_NED as PX4's mavlink_receiver reads it."""
        m, mask = self.m, msg.type_mask
        if msg.coordinate_frame not in (m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_NED):
            self._statustext(
                f"SET_POSITION_TARGET_LOCAL_NED coordinate frame {msg.coordinate_frame} "
                "unsupported",
                m.MAV_SEVERITY_CRITICAL,
            )
            return

        def pick(bits: tuple[int, int, int], vals: tuple[float, float, float]) -> NDArray:
            return np.array(
                [math.nan if mask & b else v for b, v in zip(bits, vals, strict=True)], float
            )

        pos = pick((1, 2, 4), (msg.x, msg.y, msg.z))
        vel = pick((8, 16, 32), (msg.vx, msg.vy, msg.vz))
        acc = pick((64, 128, 256), (msg.afx, msg.afy, msg.afz))
        for v in (pos, vel, acc):
            v[~np.isfinite(v)] = math.nan  # Inf is no more usable than NaN
        if msg.coordinate_frame == m.MAV_FRAME_BODY_NED:
            # PX4: velocity rotated by the heading only; position not used
            if mask & (8 | 16 | 32):
                vel[:] = math.nan
            else:
                yaw = euler_zyx(quat_enu_flu_to_ned_frd(self.sim.odometry().quat_wxyz))[2]
                c, s = math.cos(yaw), math.sin(yaw)
                vel = np.array([c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2]])
            pos[:] = math.nan
        if np.isfinite(acc).any() and mask & 512:
            self._statustext(
                "SET_POSITION_TARGET_LOCAL_NED force not supported", m.MAV_SEVERITY_CRITICAL
            )
            return
        if not (np.isfinite(pos).any() or np.isfinite(vel).any()):
            text = "SET_POSITION_TARGET_LOCAL_NED invalid"
            if np.isfinite(acc).any():
                text = "acceleration set-points not supported"
            self._statustext(text, m.MAV_SEVERITY_CRITICAL)
            return
        yaw_ned = math.nan if mask & 1024 else float(msg.yaw)
        yaw = yaw_ned_to_enu(yaw_ned) if math.isfinite(yaw_ned) else math.nan
        rate = math.nan if mask & 2048 else float(msg.yaw_rate)
        yaw_rate_enu = float(ned_to_enu([0.0, 0.0, rate])[2]) if math.isfinite(rate) else math.nan
        world = ned_to_enu(_finite_or_nan(pos)) + self._origin  # served local -> simulator world
        vel_enu = ned_to_enu(_finite_or_nan(vel))
        self.autopilot.send_setpoint(
            PositionSetpoint(world, yaw, vel_enu), self.sim.time_s, yaw_rate_enu
        )

    def _global_target(self, msg: Any) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: latitude and longitude (1e-7 deg) and an altitude
        AMSL (MAV_FRAME_GLOBAL_INT) or above home (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) become
        the local set-point of :meth:`_position_target`; PX4 refuses the terrain frame here
        without a distance sensor's terrain estimate, and so does the stand-in."""
        m = self.m
        frames = (m.MAV_FRAME_GLOBAL_INT, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        if msg.coordinate_frame not in frames:
            self._statustext(
                f"SET_POSITION_TARGET_GLOBAL_INT coordinate frame {msg.coordinate_frame} "
                "unsupported",
                m.MAV_SEVERITY_CRITICAL,
            )
            return
        world = self._world_of(msg.lat_int * 1e-7, msg.lon_int * 1e-7, float(msg.alt))
        if msg.coordinate_frame == m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
            world[2] = float(self._home_world[2]) + float(msg.alt)
        ned = enu_to_ned(world - self._origin)
        self._position_target(_LocalTarget(msg, m.MAV_FRAME_LOCAL_NED, ned))

    def _world_of(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> NDArray[np.float64]:
        """World ENU (m) of a geodetic point: the inverse of :meth:`_geodetic`."""
        px4 = self.cfg.px4
        return geodetic_to_enu(
            lat_deg, lon_deg, alt_amsl_m, px4.home_lat_deg, px4.home_lon_deg, px4.home_alt_m
        )

    def _attitude_target(self, msg: Any) -> None:
        """SET_ATTITUDE_TARGET: attitude (NED/FRD) or body rates (FRD) and thrust [0, 1]."""
        mask = msg.type_mask
        q = None
        if not mask & 128:
            q_ned = [float(c) for c in msg.q]
            if not all(math.isfinite(c) for c in q_ned) or sum(c * c for c in q_ned) < 0.5:
                self._statustext("SET_ATTITUDE_TARGET invalid", self.m.MAV_SEVERITY_CRITICAL)
                return
            q = tuple(float(c) for c in quat_ned_frd_to_enu_flu(q_ned))
        raw = [
            math.nan if mask & b else float(r)
            for b, r in zip(
                (1, 2, 4), (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), strict=True
            )
        ]
        rates = tuple(float(r) for r in frd_to_flu(_finite_or_nan(raw)))
        if q is None and not all(math.isfinite(r) for r in rates):
            rates = tuple(0.0 if math.isnan(r) else r for r in rates)
        thrust = float(msg.thrust)
        if mask & 64 or not math.isfinite(thrust):
            thrust = self._hover_thrust()
        target = AttitudeTarget(q, rates, thrust)  # type: ignore[arg-type]
        if not self.autopilot.send_attitude_target(target, self.sim.time_s):
            self._statustext("SET_ATTITUDE_TARGET invalid", self.m.MAV_SEVERITY_CRITICAL)

    def _hover_thrust(self) -> float:
        """The collective thrust [0, 1] that holds this vehicle in a hover (MPC_THR_HOVER)."""
        air = self.autopilot.controller.air
        return air.mass_kg * GRAVITY_MPS2 / (4 * air.max_thrust_n)

    def _poll_mavlink(self) -> None:
        for _ in range(2000):  # bounded: a flood cannot stall the simulation
            try:
                msg = self.conn.recv_match(blocking=False)
            except Exception:
                self.bad_messages += 1
                continue
            if msg is None:
                return
            self.messages_in += 1
            try:
                self._handle(msg)
            except Exception:
                self.bad_messages += 1

    # ------------------------------------------------------------------ MAVLink out
    def _sender(self, name: str) -> Callable[[], None]:
        return {
            "HEARTBEAT": self._send_heartbeat,
            "LOCAL_POSITION_NED": self._send_local_position,
            "ATTITUDE_QUATERNION": self._send_attitude_quaternion,
            "ATTITUDE": self._send_attitude,
            "GLOBAL_POSITION_INT": self._send_global_position,
            "GPS_RAW_INT": self._send_gps_raw,
            "EXTENDED_SYS_STATE": self._send_sys_state,
            "SYS_STATUS": self._send_sys_status,
            "BATTERY_STATUS": self._send_battery,
            "HOME_POSITION": self._send_home,
            "SYSTEM_TIME": self._send_system_time,
            "TIMESYNC": self._send_timesync,
        }[name]

    def _send_system_time(self) -> None:
        self.conn.mav.system_time_send(int(time.time() * 1e6), self._time_boot_ms())

    def _send_timesync(self) -> None:
        """A TIMESYNC request (tc1 = 0) with PX4's clock in ns: clients answer it."""
        self.conn.mav.timesync_send(0, time.monotonic_ns() - self._t0_ns)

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

    def _send_autopilot_version(self) -> None:
        m = self.m
        caps = (
            m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            | m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
            | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            # so that MAVSDK asks (and hears MISSION_ACK UNSUPPORTED) instead of refusing
            # locally with a misleading error
            | m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        )
        self.conn.mav.autopilot_version_send(
            caps, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5152303153494D
        )

    def _local(self) -> tuple[NDArray, NDArray]:
        o = self.sim.odometry()
        return enu_to_ned(o.position_m - self._origin), enu_to_ned(o.velocity_mps)

    def _send_local_position(self) -> None:
        p, v = self._local()
        self.conn.mav.local_position_ned_send(
            self._time_boot_ms(), *(float(x) for x in p), *(float(x) for x in v)
        )

    def _send_attitude_quaternion(self) -> None:
        o = self.sim.odometry()
        q = quat_enu_flu_to_ned_frd(o.quat_wxyz)
        w = o.angular_velocity_radps  # FLU -> FRD: y and z change sign
        self.conn.mav.attitude_quaternion_send(
            self._time_boot_ms(), *(float(x) for x in q), float(w[0]), -float(w[1]), -float(w[2])
        )

    def _send_attitude(self) -> None:
        o = self.sim.odometry()
        roll, pitch, yaw = euler_zyx(quat_enu_flu_to_ned_frd(o.quat_wxyz))
        w = o.angular_velocity_radps
        self.conn.mav.attitude_send(
            self._time_boot_ms(), roll, pitch, yaw, float(w[0]), -float(w[1]), -float(w[2])
        )

    def _geodetic(self, world_enu: ArrayLike) -> tuple[int, int, int]:
        """Latitude, longitude (1e-7 deg) and altitude AMSL (mm) of a world ENU point, as the
        PX4 bridge's HIL_GPS places it (:func:`qr01.sim.sensors.geodetic_wire`)."""
        return geodetic_wire(world_enu, self.cfg.px4)

    def _send_global_position(self) -> None:
        o = self.sim.odometry()
        lat, lon, alt = self._geodetic(o.position_m)
        v = enu_to_ned(o.velocity_mps)
        rel = round((o.position_m[2] - self._home_world[2]) * 1000)
        yaw = euler_zyx(quat_enu_flu_to_ned_frd(o.quat_wxyz))[2]
        hdg = round(math.degrees(yaw) * 100) % 36000
        self.conn.mav.global_position_int_send(
            self._time_boot_ms(), lat, lon, alt, rel, *(round(float(c) * 100) for c in v), hdg
        )

    def _send_gps_raw(self) -> None:
        o = self.sim.odometry()
        lat, lon, alt = self._geodetic(o.position_m)
        v = enu_to_ned(o.velocity_mps)
        speed = math.hypot(float(v[0]), float(v[1]))
        cog = round(math.degrees(math.atan2(float(v[1]), float(v[0]))) * 100) % 36000
        self.conn.mav.gps_raw_int_send(
            int(self._time_boot_ms() * 1000),
            self.m.GPS_FIX_TYPE_3D_FIX,
            lat,
            lon,
            alt,
            70,
            100,
            round(speed * 100),
            cog,
            14,
        )

    def _send_home(self) -> None:
        lat, lon, alt = self._geodetic(self._home_world)
        p = enu_to_ned(self._home_world - self._origin)
        self.conn.mav.home_position_send(
            lat,
            lon,
            alt,
            *(float(c) for c in p),
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self._time_boot_ms() * 1000),
        )

    def _send_sys_status(self) -> None:
        m, b = self.m, self.battery
        sensors = (
            m.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | m.MAV_SYS_STATUS_SENSOR_3D_MAG
            | m.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | m.MAV_SYS_STATUS_SENSOR_GPS
            | m.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | m.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | m.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | m.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | m.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | m.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | m.MAV_SYS_STATUS_AHRS
            | m.MAV_SYS_STATUS_SENSOR_BATTERY
            | m.MAV_SYS_STATUS_PREARM_CHECK
        )
        health = sensors
        if b.remaining < 0.1 or (not self.autopilot.landed and not self.autopilot.armed):
            health &= ~m.MAV_SYS_STATUS_PREARM_CHECK  # not armable: empty, or not at rest
        self.conn.mav.sys_status_send(
            sensors,
            sensors,
            health,
            100,
            round(b.voltage_v * 1000),
            round(b.current_a * 100),
            round(b.remaining * 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _send_battery(self) -> None:
        m, b = self.m, self.battery
        cell = round(b.cell_voltage_v * 1000)
        self.conn.mav.battery_status_send(
            0,
            m.MAV_BATTERY_FUNCTION_ALL,
            m.MAV_BATTERY_TYPE_LIPO,
            32767,
            [cell] * b.cells + [65535] * (10 - b.cells),
            round(b.current_a * 100),
            round(b.consumed_mah),
            -1,
            round(b.remaining * 100),
        )

    def _time_boot_ms(self) -> int:
        """PX4's clock: time since boot, which did not start with the simulation."""
        return int((self.cfg.serve.boot_time_s + self.sim.time_s) * 1000) & 0xFFFFFFFF

    def _send_sys_state(self) -> None:
        landed = _LANDED[self.autopilot.landed_state]
        self.conn.mav.extended_sys_state_send(self.m.MAV_VTOL_STATE_UNDEFINED, landed)

    def _send_due(self) -> None:
        t_us = self.world.time_us
        for name, every in self._streams.items():
            if every is None or not every.due(t_us):
                continue
            try:
                self._sender(name)()
            except OSError:
                pass  # nobody listening yet (udpout before the client binds)

    # ------------------------------------------------------------------ loop
    def run(self, max_time_s: float = 3600.0) -> dict[str, Any]:
        """Serve until the client leaves (or a signal, or ``max_time_s``); return the summary."""
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: setattr(self, "_stop", True))
        world = self.world
        while not self._stop and world.time_s < max_time_s:
            self._poll_mavlink()
            self.devices.poll()
            self._send_due()
            frame = world.poll_tof()
            if frame is not None:
                self.devices.send_frame(frame)
            armed = self.autopilot.armed
            p, v, q, w = self.sim.state_lists()
            thrust = self.autopilot.update(world.time_s, p, v, q, w)
            self.battery.step(sum(thrust), world.tick_s)
            world.advance(thrust, armed)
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
        """The client sent nothing for ``client_timeout_s`` and the vehicle is disarmed (while
        armed, the autopilot's failsafes fly it down first, as PX4 with NAV_DLL_ACT 0)."""
        seen = self.client_seen_wall
        lost = seen is not None and time.monotonic() - seen > self.client_timeout_s
        return lost and not self.autopilot.armed

    def summary(self) -> dict[str, Any]:
        """Physics-judged landings, built as ``qr01 simulate`` builds its summary."""
        attempts = self.devices.attempts  # the client mission's record, as last sent
        # judge what was flown: a third-party client may never have gone near a plane
        landings = self.judge.outcomes(
            self.cfg, self.scenario.planes, attempts, judge_untouched=False
        )
        return build_summary(
            landings,
            source="sim serve",
            gear=self.sim.gear,
            seed=self.scenario.seed,
            sim_time_s=self.sim.time_s,
            wall_time_s=time.monotonic() - self._t0_wall,
            interrupted=self._stop,
            link=self.link_report(),
            devices=self.devices.channel_report(),
        )

    def link_report(self) -> dict[str, Any]:
        """What the MAVLink side refused: signing counts, undecodable messages."""
        report = signing_report(self.signed)
        return report | {"messages_in": self.messages_in, "bad_messages": self.bad_messages}

    def close(self) -> None:
        if self.signed is not None:
            self.signed.close()  # the key's last timestamp: the next session starts above it
        self.conn.close()
        self.devices.close()
