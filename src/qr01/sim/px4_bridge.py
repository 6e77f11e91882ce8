"""MuJoCo as PX4 SITL's simulator: the role of Gazebo's mavlink_interface plugin.

PX4's ``simulator_mavlink`` module (PX4 SITL without SIH) is a TCP *client*: it connects to
the simulator on port 4560 + instance and then, in lockstep,

- takes each HIL_SENSOR (sensor id 0) as the clock: ``time_usec`` becomes PX4's time;
- answers with one HIL_ACTUATOR_CONTROLS once its controllers have run on that sample
  (``time_usec`` = the sensor's; ``controls`` = the ``actuator_outputs_sim`` of
  ``pwm_out_sim``, motors in [0, 1], all zero while disarmed; ``mode`` bit 7 = armed;
  ``flags`` bit 0 = lockstep). It also answers while disarmed, but not before its
  controllers have started: the startup script waits for the first HIL_SENSOR, then starts
  the modules (with PX4 main 02e73e3 the first answer came on tick 17-23, 70-90 ms);
- reads HIL_GPS, DISTANCE_SENSOR (and others) whenever they come;
- asks for HIL_STATE_QUATERNION (ground truth for its log) with MAV_CMD_SET_MESSAGE_INTERVAL.

It needs no HEARTBEAT or SYSTEM_TIME from the simulator (Gazebo sends heartbeats only in HITL).

The bridge's loop, one :meth:`Px4Bridge.step_once` per sensor period (4 ms = 2 MuJoCo steps)::

    bridge                                      PX4 (simulator_mavlink)
      |-- HIL_SENSOR t_k (+ HIL_GPS every 100 ms) -->|  clock := t_k, sensors, EKF2,
      |                                              |  rate control, allocation
      |<------------- HIL_ACTUATOR_CONTROLS t_k -----|
      |  controls -> QR01 motor model -> rotor thrusts
      |  devices: servo commands in, ToF frames out (loopback UDP)
      |  MuJoCo: 2 steps, t_{k+1} = t_k + 4 ms
      |-- HIL_SENSOR t_{k+1} ----------------------->|  ...

Before PX4's first HIL_ACTUATOR_CONTROLS the bridge does not wait (PX4's boot needs its clock
to move) and paces itself at ``speed`` x real time, as Gazebo does. From the first answer on,
each tick waits for the answer to its own sensor message; after ``answer_timeout_s`` of wall
time without one (PX4 may skip a cycle, e.g. around arming), it advances once with the last
controls and counts a missed answer, as Gazebo's plugin does, so that neither side can
deadlock. Sensor timestamps are ``(k + 1) x 4000`` us: strictly increasing, never zero.

Companion devices (the ToF sensor and the gear servo of ``qr01 fly --devices sim``) are served
from the same loop over the loopback transport of :mod:`qr01.hw.devices`.
"""

from __future__ import annotations

import select
import signal
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from qr01.config import VehicleConfig
from qr01.hw.devices import DEVICES_PORT
from qr01.hw.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd
from qr01.hw.mavlink_link import mavlink2_common
from qr01.log.series import column_arrays
from qr01.log.summary import build_summary
from qr01.sim.device_server import DeviceServer
from qr01.sim.model import RAY_GEOMGROUP
from qr01.sim.px4_airframe import command_to_thrust_n
from qr01.sim.px4_sitl import SIMULATOR_TCP_PORT
from qr01.sim.rates import Every
from qr01.sim.sensor_suite import SENSORS, SensorSample
from qr01.sim.sensors import GpsFix, geodetic_wire
from qr01.sim.sim_world import SimWorld
from qr01.world import Scenario

BRIDGE_LOCALIZATION = ("gps", "vision-model")
#: The world's sensors the bridge sends PX4, per localization. Vision has no GNSS, as the
#: thesis's indoor setup: EKF2 would not fuse it (EKF2_GPS_CTRL 0), but PX4's sensors module
#: recalibrates the barometer to a GNSS altitude once it has a fix (SENS_BAR_AUTOCAL, about 4 s
#: after the first one); with the barometer as EKF2's height reference (EKF2_HGT_REF 0, as the
#: airframe had it) EKF2 then reset its height by that offset: 0.18-0.27 m while the vehicle
#: stood armed on the floor (docs/px4.md, section 11).
BRIDGE_SENSORS: dict[str, frozenset[str]] = {
    "gps": SENSORS,
    "vision-model": SENSORS - {"gps"},
}
VISION_SEED_TAG = 1  # the camera's noise stream, apart from the four sensors'
# HIL_SENSOR.fields_updated bits, as PX4's SimulatorMavlink.hpp SensorSource reads them
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111000
FIELDS_MAG = 0b111000000
FIELDS_BARO = 0b1101000000000  # abs_pressure (9), pressure_alt (11), temperature (12)
MAV_MODE_FLAG_SAFETY_ARMED = 128
SIM_SYSID, SIM_COMPID = 1, 200  # what Gazebo's plugin uses
GPS_FIX_3D = 3
GRAVITY_STD = 9.80665  # for HIL_STATE_QUATERNION's mG
UTC_START_US = 1_767_225_600_000_000  # 2026-01-01T00:00:00Z: GPS time at t = 0, fixed
#: columns of :meth:`Px4Bridge.truth_series`
TRUTH_COLUMNS = (
    "t", "wall", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz",
    "wx", "wy", "wz", "tilt_deg", "armed", "thrust_n",
)  # fmt: skip


class BridgeError(RuntimeError):
    """The bridge cannot go on (no PX4 connected, bad rates); the message says why."""


# ------------------------------------------------------------------------------ devices


# ------------------------------------------------------------------------------ bridge


@dataclass
class BridgeStats:
    """Counters of a session (sensor ticks are HIL_SENSOR messages).

    Attributes
    ----------
    ticks : int
        HIL_SENSOR messages sent = sensor periods simulated.
    answered : int
        Ticks whose own HIL_ACTUATOR_CONTROLS (time_usec >= the sensor's) came before the
        physics advanced.
    missed : int
        Lockstep ticks that advanced after ``answer_timeout_s`` without an answer.
    free_run : int
        Unanswered ticks before PX4's first answer (not waited for).
    actuator_msgs : int
        Every HIL_ACTUATOR_CONTROLS received, late ones included.
    first_answer_tick : int or None
        The tick during which PX4's first HIL_ACTUATOR_CONTROLS arrived; lockstep from the
        next one on.
    gps, mag, baro, state_quaternion, distance : int
    vision_frames, vision, vision_start_pose : int
        Camera frames (vision-model), poses sent, and start poses sent before take-off.
        Messages or fields sent.
    max_answer_wait_s, answer_wait_s : float
        Longest and total wall time a lockstep tick waited for PX4's answer (s).
    busy_s : float
        Wall time spent in :meth:`Px4Bridge.step_once` without the pacing sleep (s): physics,
        sensors, devices and the wait for PX4. Simulated time over it is the speed the
        lockstep pair could reach unpaced.
    """

    ticks: int = 0
    answered: int = 0
    missed: int = 0
    free_run: int = 0
    actuator_msgs: int = 0
    first_answer_tick: int | None = None
    gps: int = 0
    vision_frames: int = 0
    vision: int = 0
    vision_start_pose: int = 0
    mag: int = 0
    baro: int = 0
    state_quaternion: int = 0
    distance: int = 0
    max_answer_wait_s: float = 0.0
    answer_wait_s: float = 0.0
    busy_s: float = 0.0


@dataclass(frozen=True)
class Tick:
    """What one :meth:`Px4Bridge.step_once` did.

    Attributes
    ----------
    time_usec : int
        The HIL_SENSOR time of the state the tick started from.
    fields_updated : int
        Its ``fields_updated`` bits.
    gps : bool
        Whether a HIL_GPS went out with it.
    answered : bool
        Whether PX4's answer to it arrived before the physics advanced.
    lockstep : bool
        Whether the tick waited for the answer (False before PX4's first one).
    connected : bool
        False when PX4 has closed the connection (the tick did not advance).
    """

    time_usec: int
    fields_updated: int
    gps: bool
    answered: bool
    lockstep: bool
    connected: bool = True


@dataclass
class _Link:
    sock: socket.socket
    mav: Any
    peer: tuple[str, int]
    buffer: list[Any] = field(default_factory=list)


class _SocketWriter:
    """The file-like object pymavlink writes encoded messages to."""

    def __init__(self, sock: socket.socket):
        self.sock = sock

    def write(self, data: bytes) -> None:
        self.sock.sendall(data)


class Px4Bridge:
    """The QR01 simulation behind PX4 SITL's simulator interface.

    Parameters
    ----------
    cfg : VehicleConfig
        Vehicle; ``cfg.px4`` gives the home position, magnetic field, rates and noise.
    scenario : Scenario
        World and seed; ``scenario.seed`` also seeds the sensor noise.
    host : str
        Address the TCP server binds (default loopback only).
    port : int
        TCP port (PX4 instance 0 connects to 4560; 0 picks a free port, see :attr:`port`).
    devices_port : int or None
        UDP port of the loopback device transport (ToF out, servo in); None: no devices.
    speed : float or None
        Simulated seconds per wall second once in lockstep (None: as fast as PX4 answers).
        Before PX4's first answer the bridge always runs at ``speed or 1`` x real time.
    answer_timeout_s : float or None
        Wall time a lockstep tick waits for PX4's answer before advancing without it (None:
        wait forever).
    rotor_outputs : tuple of 4 int
        For QR01 rotor i, the index into HIL_ACTUATOR_CONTROLS.controls that drives it. The
        identity fits the generated airframe (and PX4's own SITL quads): output n-1 is Motor n
        = CA_ROTOR(n-1) = QR01 rotor n.
    distance_sensor : bool
        Also send DISTANCE_SENSOR (downward, one ray from the ToF position along body -z) at
        the ToF rate.
    gear : {"linkage", "kinematic"}, optional
    truth_hz : float or None
        Record MuJoCo's ground truth at this rate of simulated time (see
        :meth:`truth_series`); None: record nothing.
    localization : {"gps", "vision-model"}
        What PX4's EKF2 gets for position besides the IMU and barometer: the simulated GPS
        (HIL_GPS), or AprilTag poses from the fitted error model at ``camera.rate_hz`` as
        ODOMETRY (estimator type VISION) over this link, as Gazebo's vision plugin sent them,
        and then no GPS at all (:data:`BRIDGE_SENSORS`).
        The airframe must fuse them (``airframe_params(cfg, localization=...)``). Poses are
        in PX4's local frame: the start pose is its origin, and until the first take-off,
        while the camera is too low to see whole tags, the known start pose is sent instead
        (the in-process estimator starts from it too).
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        scenario: Scenario,
        *,
        host: str = "127.0.0.1",
        port: int = SIMULATOR_TCP_PORT,
        devices_port: int | None = DEVICES_PORT,
        speed: float | None = 1.0,
        answer_timeout_s: float | None = 1.0,
        rotor_outputs: tuple[int, int, int, int] = (0, 1, 2, 3),
        distance_sensor: bool = False,
        gear: str | None = None,
        truth_hz: float | None = None,
        localization: str = "gps",
    ):
        if localization not in BRIDGE_LOCALIZATION:
            raise ValueError(
                f"localization must be one of {', '.join(BRIDGE_LOCALIZATION)}, got "
                f"{localization!r}"
            )
        if speed is not None and not (0.05 <= speed <= 100.0):
            raise ValueError(f"speed must be in [0.05, 100] or None, got {speed}")
        if sorted(rotor_outputs) != sorted(set(rotor_outputs)) or len(rotor_outputs) != 4:
            raise ValueError(f"rotor_outputs must be 4 distinct indices, got {rotor_outputs}")
        if not all(0 <= i < 16 for i in rotor_outputs):
            raise ValueError(f"rotor_outputs must be in [0, 15], got {rotor_outputs}")
        if truth_hz is not None and not (0.1 <= truth_hz <= 1000.0):
            raise ValueError(f"truth_hz must be in [0.1, 1000] or None, got {truth_hz}")
        self._mavlink = mavlink2_common()
        self.cfg, self.scenario = cfg, scenario
        self.speed, self.answer_timeout_s = speed, answer_timeout_s
        self.rotor_outputs = tuple(rotor_outputs)
        px4 = cfg.px4
        self.period_us = round(1e6 / px4.sensor_hz)
        steps = self.period_us * 1e-6 / cfg.sim.timestep_s
        if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
            raise BridgeError(
                f"px4.sensor_hz ({px4.sensor_hz}) must make a sensor period that is a whole "
                f"number of physics steps ({cfg.sim.timestep_s} s)"
            )
        self.world = SimWorld(
            cfg,
            scenario,
            gear,  # type: ignore[arg-type]
            tick_hz=px4.sensor_hz,
            sensors=BRIDGE_SENSORS[localization],
        )
        self.sim, self.judge = self.world.sim, self.world.judge
        self.steps_per_tick = self.world.tick_steps
        self.dt_s = self.period_us * 1e-6
        self._camera_rate = Every(cfg.camera.rate_hz)
        self._state_q: Every | None = None  # HIL_STATE_QUATERNION once PX4 asks for it
        self._truth_rate = Every(truth_hz) if truth_hz is not None else None
        self._truth: dict[str, list[float]] = {c: [] for c in TRUTH_COLUMNS}
        d = self.sim.data
        self._base = d.body("base")
        self._tof_site = d.site("tof")
        self._base_id = self.sim.model.body("base").id
        self.distance_sensor = distance_sensor
        self.localization = localization
        self.vision = self._vision_source(localization)
        p0, _, q0, _ = self.sim.state_lists()
        self._start_pose = (np.asarray(p0, dtype=float), np.asarray(q0, dtype=float))
        self._left_start = False
        self.stats = BridgeStats()
        self.controls: NDArray[np.float64] = np.zeros(16)
        self.px4_armed = False
        self._answered_us = -1
        self._lockstep = False
        self._tick = 0
        self._stop = False
        self._link: _Link | None = None
        self._t0_wall: float | None = None
        self._sim_t0 = 0.0
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind((host, port))
        self.server.listen(1)
        self.port: int = self.server.getsockname()[1]
        self.devices = (
            DeviceServer(self.sim, devices_port, len(scenario.planes))
            if devices_port is not None
            else None
        )

    def _vision_source(self, localization: str) -> Any:
        if localization != "vision-model":
            return None
        from qr01.sim.vision import VisionModelSource, map_for_scenario

        rng = np.random.default_rng([self.scenario.seed, SIMULATOR_TCP_PORT, VISION_SEED_TAG])
        return VisionModelSource(self.cfg, self.scenario, map_for_scenario(self.scenario), rng)

    # ------------------------------------------------------------------ properties
    @property
    def time_usec(self) -> int:
        """HIL_SENSOR time of the current state (us): one period after the simulator's."""
        return (self._tick + 1) * self.period_us

    @property
    def connected(self) -> bool:
        """Whether PX4 is connected."""
        return self._link is not None

    @property
    def lockstep(self) -> bool:
        """Whether PX4 has answered once, so every tick now waits for its answer."""
        return self._lockstep

    # ------------------------------------------------------------------ connection
    def wait_for_px4(self, timeout_s: float | None = None) -> bool:
        """Accept PX4's TCP connection; False if none came within ``timeout_s`` (s)."""
        ready, _, _ = select.select([self.server], [], [], timeout_s)
        if not ready:
            return False
        sock, peer = self.server.accept()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        mav = self._mavlink.MAVLink(
            _SocketWriter(sock), srcSystem=SIM_SYSID, srcComponent=SIM_COMPID
        )
        mav.robust_parsing = True
        self._link = _Link(sock, mav, peer)
        return True

    def _drop_link(self) -> None:
        if self._link is not None:
            try:
                self._link.sock.close()
            except OSError:
                pass
        self._link = None

    def _receive(self, timeout_s: float) -> None:
        """Read what PX4 has sent within ``timeout_s`` (0: only what is there)."""
        link = self._link
        if link is None:
            return
        ready, _, _ = select.select([link.sock], [], [], max(timeout_s, 0.0))
        while ready:
            try:
                data = link.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._drop_link()
                return
            if not data:
                self._drop_link()
                return
            for msg in link.mav.parse_buffer(data) or []:
                self._handle(msg)
            ready, _, _ = select.select([link.sock], [], [], 0.0)

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS":
            self.stats.actuator_msgs += 1
            self.controls = np.asarray(msg.controls, dtype=float)
            self.px4_armed = bool(msg.mode & MAV_MODE_FLAG_SAFETY_ARMED)
            self._answered_us = max(self._answered_us, int(msg.time_usec))
        elif kind == "COMMAND_LONG":
            m = self._mavlink
            if (
                msg.command == m.MAV_CMD_SET_MESSAGE_INTERVAL
                and int(msg.param1) == m.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
            ):
                interval_us = msg.param2
                self._state_q = Every(1e6 / interval_us) if interval_us > 0 else None

    # ------------------------------------------------------------------ sensors out
    def _send(self, fn: str, *args: Any) -> bool:
        link = self._link
        if link is None:
            return False
        try:
            getattr(link.mav, fn)(*args)
            return True
        except OSError:
            self._drop_link()
            return False

    def _send_sensors(self, t_us: int, reading: SensorSample, tof_due: bool) -> tuple[int, bool]:
        """HIL_SENSOR with the world's readings in PX4's body FRD (the tick's delta velocity
        and angle, see :class:`~qr01.sim.sensors.TrajectoryImu`; the last magnetometer and
        barometer readings, flagged when new), then HIL_GPS and the other messages due, all
        stamped ``t_us`` (PX4's clock)."""
        suite = self.world.sensors
        assert suite is not None and suite.last_baro is not None  # baro is due on tick 0
        fields = FIELDS_ACCEL | FIELDS_GYRO
        if reading.mag_flu_gauss is not None:
            fields |= FIELDS_MAG
            self.stats.mag += 1
        if reading.baro is not None:
            fields |= FIELDS_BARO
            self.stats.baro += 1
        accel, gyro = flu_to_frd(reading.accel_flu_mps2), flu_to_frd(reading.gyro_flu_radps)
        mag, b = flu_to_frd(suite.last_mag_flu_gauss), suite.last_baro
        ok = self._send(
            "hil_sensor_send",
            t_us,
            *(float(v) for v in accel),
            *(float(v) for v in gyro),
            *(float(v) for v in mag),
            b.abs_pressure_hpa,
            0.0,
            b.pressure_alt_m,
            b.temperature_c,
            fields,
            0,
        )
        pos, vel, quat, rate = (
            reading.position_m,
            reading.velocity_mps,
            reading.quat_wxyz,
            reading.rate_radps,
        )
        gps = False
        if ok and reading.gps is not None:
            gps = self._send_gps(t_us, reading.gps)
        if ok and self._state_q is not None and self._state_q.due(t_us):
            self._send_state_quaternion(t_us, pos, vel, quat, rate)
        if ok and self.distance_sensor and tof_due:
            self._send_distance(t_us)
        if ok and self.vision is not None and self._camera_rate.due(t_us):
            self._send_vision(t_us, pos, quat)
        return fields, gps

    def _send_vision(self, t_us: int, pos: list[float], quat: list[float]) -> None:
        """One camera frame's pose as ODOMETRY in PX4's local frame (origin: the start)."""
        from qr01.hw.vision_link import odometry_message

        p0, q0 = self._start_pose
        self._left_start = self._left_start or bool(np.linalg.norm(np.asarray(pos) - p0) > 0.05)
        fix = self.vision.measure(t_us * 1e-6, pos, quat)
        self.stats.vision_frames += 1
        if fix.valid:
            p, q, cov = fix.position_m, fix.quat_wxyz, fix.covariance
            self.stats.vision += 1
        elif not self._left_start:
            e = self.cfg.estimator
            p, q = p0, q0
            cov = np.diag([e.ev_pos_noise_m**2] * 3 + [e.ev_ang_noise_rad**2] * 3)
            self.stats.vision_start_pose += 1
        else:
            return
        link = self._link
        if link is None:
            return
        try:
            link.mav.send(odometry_message(t_us, np.asarray(p) - p0, q, cov))
        except OSError:
            self._drop_link()

    def _send_gps(self, t_us: int, fix: GpsFix) -> bool:
        """HIL_GPS: the fix projected onto PX4's latitude and longitude, velocity in NED."""
        px4 = self.cfg.px4
        lat_e7, lon_e7, alt_mm = geodetic_wire(fix.position_enu_m, px4)
        v = enu_to_ned(fix.velocity_enu_mps)
        speed = fix.ground_speed_mps
        cog = round(fix.course_deg * 100.0) % 36000 if speed > 0.01 else 65535
        ok = self._send(
            "hil_gps_send",
            UTC_START_US + t_us,
            GPS_FIX_3D,
            lat_e7,
            lon_e7,
            alt_mm,
            min(round(px4.gps_eph_m * 100.0), 65535),
            min(round(px4.gps_epv_m * 100.0), 65535),
            min(round(speed * 100.0), 65535),
            *(_int16(c * 100.0) for c in v),
            cog,
            px4.gps_satellites,
            0,
            0,
        )
        self.stats.gps += int(ok)
        return ok

    def _send_state_quaternion(
        self, t_us: int, pos: list[float], vel: list[float], quat: list[float], rate: list[float]
    ) -> None:
        lat_e7, lon_e7, alt_mm = geodetic_wire(pos, self.cfg.px4)
        q = quat_enu_flu_to_ned_frd(quat)
        w = flu_to_frd(rate)
        v = enu_to_ned(vel)
        acc = enu_to_ned(self.sim.data.qacc[:3]) / GRAVITY_STD * 1000.0
        airspeed = min(round(float(np.linalg.norm(v)) * 100.0), 65535)
        ok = self._send(
            "hil_state_quaternion_send",
            t_us,
            [float(c) for c in q],
            *(float(c) for c in w),
            lat_e7,
            lon_e7,
            alt_mm,
            *(_int16(c * 100.0) for c in v),
            airspeed,
            airspeed,
            *(_int16(c) for c in acc),
        )
        self.stats.state_quaternion += int(ok)

    def _send_distance(self, t_us: int) -> None:
        """One downward ray from the ToF position along body -z (cm)."""
        m, d, tof = self.sim.model, self.sim.data, self.cfg.tof
        down = -self._base.xmat.reshape(3, 3)[:, 2]
        geom = np.zeros(1, dtype=np.int32)
        dist = mujoco.mj_ray(m, d, self._tof_site.xpos, down, RAY_GEOMGROUP, 1, self._base_id, geom)
        lo, hi = round(tof.min_range_m * 100.0), round(tof.max_range_m * 100.0)
        cm = hi + 1 if dist < 0 else round(dist * 100.0)
        m_ = self._mavlink
        ok = self._send(
            "distance_sensor_send",
            t_us // 1000,
            lo,
            hi,
            min(cm, 65535),
            m_.MAV_DISTANCE_SENSOR_LASER,
            0,
            m_.MAV_SENSOR_ROTATION_PITCH_270,
            0,
        )
        self.stats.distance += int(ok)

    # ------------------------------------------------------------------ stepping
    def rotor_thrusts_n(self) -> NDArray[np.float64]:
        """Rotor thrust commands (N) from PX4's last controls; zero while PX4 is disarmed."""
        if not self.px4_armed:
            return np.zeros(4)
        u = self.controls[list(self.rotor_outputs)]
        return command_to_thrust_n(self.cfg.propulsion, u)

    def step_once(self) -> Tick:
        """One sensor period: send the sensors, take PX4's answer, serve the devices, advance
        the physics by one period.

        Raises
        ------
        BridgeError
            When PX4 is not connected (call :meth:`wait_for_px4` first).
        """
        if self._link is None:
            raise BridgeError("PX4 is not connected: call wait_for_px4() first")
        wall0 = time.monotonic()
        if self._t0_wall is None:
            self._t0_wall, self._sim_t0 = wall0, self.sim.time_s
        t_us = self.time_usec
        # positions at this instant, not at the last step's start: what PX4 is sent and
        # what the ToF sees
        mujoco.mj_forward(self.sim.model, self.sim.data)
        frame = self.world.poll_tof()
        fields, gps = self._send_sensors(t_us, self.world.sense(), frame is not None)
        lockstep = self._lockstep
        answered = self._await_answer(t_us, lockstep)
        if self._link is None:
            return Tick(t_us, fields, gps, answered, lockstep, connected=False)
        s = self.stats
        s.ticks += 1
        if answered:
            s.answered += 1
        elif lockstep:
            s.missed += 1
        else:
            s.free_run += 1
        if not self._lockstep and s.actuator_msgs > 0:
            # PX4's controllers run: from the next tick on, wait for every answer (Gazebo's
            # received_first_actuator_)
            self._lockstep = True
            s.first_answer_tick = self._tick
        if self.devices is not None:
            self.devices.poll()
            if frame is not None:
                self.devices.send_frame(frame)
        if self._truth_rate is not None and self._truth_rate.due(t_us):
            self._record_truth(t_us, wall0)
        self.world.advance(self.rotor_thrusts_n(), self.px4_armed)
        self._tick += 1
        s.busy_s += time.monotonic() - wall0
        self._pace()
        return Tick(t_us, fields, gps, answered, lockstep)

    def _record_truth(self, t_us: int, wall_s: float) -> None:
        pos, vel, quat, rate = self.sim.state_lists()
        row = (
            t_us * 1e-6,
            wall_s,
            *pos,
            *vel,
            *quat,
            *rate,
            self.sim.tilt_deg(),
            float(self.px4_armed),
            float(np.sum(self.rotor_thrusts_n())),
        )
        for c, v in zip(TRUTH_COLUMNS, row, strict=True):
            self._truth[c].append(float(v))

    def truth_series(self) -> dict[str, NDArray[np.float64]]:
        """MuJoCo's ground truth as recorded at ``truth_hz`` (empty columns when off).

        Returns
        -------
        dict of str to ndarray, each shape (n,)
            ``t`` PX4's clock at the sample (s: the HIL_SENSOR time of the state, which is
            PX4's ``timestamp`` of what it estimates from it), ``wall`` the monotonic wall
            clock (s), ``x, y, z`` body origin world ENU (m), ``vx, vy, vz`` world ENU (m/s),
            ``qw, qx, qy, qz`` attitude world ENU <- body FLU, ``wx, wy, wz`` body FLU rates
            (rad/s), ``tilt_deg``, ``armed`` (PX4's armed bit, 0/1) and ``thrust_n`` (sum of
            the rotor thrust commands, N).
        """
        return column_arrays(self._truth)

    def _await_answer(self, t_us: int, block: bool) -> bool:
        if not block:
            self._receive(0.0)
            return self._answered_us >= t_us
        start = time.monotonic()
        deadline = None if self.answer_timeout_s is None else start + self.answer_timeout_s
        while self._answered_us < t_us and self._link is not None and not self._stop:
            wait = 0.1 if deadline is None else min(0.1, deadline - time.monotonic())
            if wait <= 0.0:
                break
            self._receive(wait)
        waited = time.monotonic() - start
        self.stats.max_answer_wait_s = max(self.stats.max_answer_wait_s, waited)
        self.stats.answer_wait_s += waited
        return self._answered_us >= t_us

    def _pace(self) -> None:
        speed = self.speed if self._lockstep else (self.speed or 1.0)
        if speed is None or self._t0_wall is None:
            return
        ahead = (self.sim.time_s - self._sim_t0) / speed - (time.monotonic() - self._t0_wall)
        if ahead > 0.002:
            time.sleep(ahead)

    # ------------------------------------------------------------------ session
    def stop(self) -> None:
        """Ask :meth:`run` to return after the current tick (thread-safe)."""
        self._stop = True

    def run(
        self, max_time_s: float = 3600.0, connect_timeout_s: float | None = None
    ) -> dict[str, Any]:
        """Wait for PX4, then step until PX4 disconnects, :meth:`stop`, a signal, or
        ``max_time_s`` of simulated time; return :meth:`summary`."""
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: self.stop())
        if self._link is None and not self.wait_for_px4(connect_timeout_s):
            raise BridgeError(f"PX4 did not connect to TCP port {self.port}")
        while not self._stop and self.sim.time_s < max_time_s:
            if not self.step_once().connected:
                break
        return self.summary()

    def summary(self, interrupted: bool | None = None) -> dict[str, Any]:
        """The physics' verdict on each plane in the format of ``qr01 simulate``'s summary,
        joined with the mission record ``qr01 fly`` sends over the device channel, plus the
        lockstep counters under ``"bridge"``. ``interrupted`` (default: whether the bridge
        was stopped): a signal ended the session, so its unfinished planes are not failed
        landings."""
        s = self.stats
        interrupted = self._stop if interrupted is None else interrupted
        attempts = (
            self.devices.attempts
            if self.devices is not None
            else [None] * len(self.scenario.planes)
        )
        landings = self.judge.outcomes(
            self.cfg, self.scenario.planes, attempts, interrupted=interrupted
        )
        wall = time.monotonic() - self._t0_wall if self._t0_wall is not None else 0.0
        out = build_summary(
            landings,
            source="sim px4",
            gear=self.sim.gear,
            seed=self.scenario.seed,
            sim_time_s=self.sim.time_s,
            wall_time_s=wall,
            interrupted=interrupted,
            devices=self.devices.channel_report() if self.devices is not None else None,
        )
        out["bridge"] = {
            "ticks": s.ticks,
            "answered": s.answered,
            "missed": s.missed,
            "free_run": s.free_run,
            "first_answer_tick": s.first_answer_tick,
            "actuator_msgs": s.actuator_msgs,
            "gps_msgs": s.gps,
            "localization": self.localization,
            "vision_frames": s.vision_frames,
            "vision_msgs": s.vision,
            "vision_start_pose_msgs": s.vision_start_pose,
            "max_answer_wait_s": s.max_answer_wait_s,
            "answer_wait_s": s.answer_wait_s,
            "busy_s": s.busy_s,
            "lockstep_capacity": (self.sim.time_s - self._sim_t0) / s.busy_s if s.busy_s else None,
            "px4_armed": self.px4_armed,
        }
        return out

    def close(self) -> None:
        """Close the PX4 connection, the server and the device socket."""
        self._drop_link()
        self.server.close()
        if self.devices is not None:
            self.devices.close()


def _int16(x: float) -> int:
    return max(-32768, min(32767, round(float(x))))
