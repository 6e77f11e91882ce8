"""A PX4-like autopilot for the simulated vehicle: arming, offboard mode, failsafe, land detector.

Semantics follow PX4 as far as QR01 uses them:

- offboard needs a set-point stream: switching in is refused unless set-points arrived within
  the last ``1 / offboard_min_rate_hz`` (PX4: faster than 2 Hz); once in offboard, no set-point
  for ``offboard_loss_timeout_s`` (COM_OF_LOSS_T) triggers the failsafe of
  ``offboard_loss_action`` (COM_OBL_RC_ACT): return (climb to ``return_altitude_m``, fly to
  where it armed, land: what PX4 ends in without RC), hold, or land;
- arming is accepted on the ground; disarming is accepted only when landed (PX4 refuses in-air
  disarm without force);
- the land detector (PX4's LNDMC_*) first needs ground contact: a commanded descent of at
  least 1.1 x LNDMC_Z_VEL_MAX with no vertical motion (so a slower touchdown is never
  detected, as with PX4); it declares "landed" when vertical speed, horizontal speed and
  rotation rate are below their limits and the collective thrust is low, for ``land_time_s``;
  disarmed, it says landed whatever the vehicle does (PX4's ``MulticopterLandDetector``:
  ``return !_armed || ...`` for ground contact, maybe landed and landed);
- in ground contact the collective ramps down and the cascade makes no horizontal
  correction (level thrust, horizontal integrator cleared), as PX4's position controller
  (``flying_but_ground_contact``): a drifting estimate cannot tilt the vehicle on its pads;
- once landed for ``disarm_land_s`` after a take-off since arming it disarms by itself, in
  any mode (PX4's COM_DISARM_LAND, 2 s by default; 0: never);
- ``land`` mode descends at a fixed rate and disarms once landed; ``takeoff`` climbs to a
  height above where it armed and then holds (PX4's AUTO.TAKEOFF, MIS_TAKEOFF_ALT);
- armed on the ground outside offboard and takeoff, the rotors idle and the land detector
  keeps saying landed (PX4 spins at idle until a take-off is commanded), so disarm works;
- a set-point stream may carry positions/velocities (:meth:`Autopilot.send_setpoint`) or an
  attitude and collective thrust (:meth:`Autopilot.send_attitude_target`), as PX4's offboard;
- non-finite values never reach the cascade: a non-finite position axis is not controlled,
  a non-finite velocity is no feed-forward, a non-finite yaw holds the heading (as PX4), and
  a non-finite cascade output resets the controller rather than reaching the motors;
- ``disarm(force=True)`` disarms anywhere (PX4's param2 = 21196: a kill).

Frames: world ENU, body FLU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from qr01.config import VehicleConfig
from qr01.geometry import GRAVITY_MPS2, Quat, Vec
from qr01.ports import PositionSetpoint
from qr01.px4 import GROUND_CONTACT_S, LAND_DETECT_DESCENT_FACTOR
from qr01.px4like.flight import Airframe, FlightController, FlightGains

LAND_DESCENT_MPS = 0.5
THRUST_RAMP_S = 1.0  # collective from full to zero once in contact


class Mode(StrEnum):
    """Flight modes (PX4 names in the values' spirit)."""

    MANUAL = "manual"  # disarmed or idle
    OFFBOARD = "offboard"
    HOLD = "hold"
    LAND = "land"
    RETURN = "return"
    TAKEOFF = "takeoff"


class LandedState(StrEnum):
    """PX4's land detector states as MAVLink's MAV_LANDED_STATE reports them."""

    ON_GROUND = "on_ground"
    TAKEOFF = "takeoff"
    IN_AIR = "in_air"
    LANDING = "landing"


#: Height error under which AUTO.TAKEOFF counts as done and switches to Hold (m).
TAKEOFF_REACHED_M = 0.15


def sanitize_setpoint(sp: PositionSetpoint) -> PositionSetpoint:
    """A set-point the cascade can fly: non-finite entries mean "not controlled".

    As PX4 treats a trajectory set-point's NaN entries: a non-finite position axis is flown on
    its velocity (NaN), a non-finite velocity gives no feed-forward (0), and a non-finite yaw
    is NaN, which the autopilot flies as "hold the heading". World ENU, m, m/s, rad.
    """
    pos = np.asarray(sp.position_m, dtype=float).copy()
    vel = np.asarray(sp.velocity_mps, dtype=float).copy()
    pos[~np.isfinite(pos)] = math.nan
    vel[~np.isfinite(vel)] = 0.0
    yaw = float(sp.yaw_rad) if math.isfinite(sp.yaw_rad) else math.nan
    return PositionSetpoint(pos, yaw, vel)


@dataclass(frozen=True)
class AttitudeTarget:
    """An offboard attitude set-point (SET_ATTITUDE_TARGET's role), world ENU / body FLU.

    Attributes
    ----------
    quat_wxyz : tuple of 4 floats or None
        World-from-body attitude; None: fly ``body_rate_radps`` only.
    body_rate_radps : tuple of 3 floats
        Body FLU rates (rad/s); NaN entries are not controlled (0 when the attitude is None).
    thrust_frac : float
        Collective thrust as a fraction of the maximum, [0, 1].
    """

    quat_wxyz: tuple[float, float, float, float] | None
    body_rate_radps: tuple[float, float, float]
    thrust_frac: float


@dataclass
class AutopilotEvents:
    """What happened, for logs and tests."""

    offboard_losses: int = 0
    rejected: list[str] = field(default_factory=list)
    disarmed_by_landing: int = 0


class Autopilot:
    """Modes and the land detector around a :class:`FlightController`.

    Parameters
    ----------
    cfg : VehicleConfig
        Uses ``autopilot`` (rates, offboard rule, land detector).
    airframe : Airframe
    gains : FlightGains, optional
    """

    def __init__(self, cfg: VehicleConfig, airframe: Airframe, gains: FlightGains | None = None):
        self.cfg = cfg.autopilot
        every = max(1, round(self.cfg.control_hz / self.cfg.position_hz))
        gains = gains or FlightGains.from_config(cfg.flight)
        self.controller = FlightController(airframe, gains, position_every=every)
        self.hover_n = airframe.mass_kg * GRAVITY_MPS2
        self.dt = 1.0 / self.cfg.control_hz
        self._land_rot_max_radps = math.radians(self.cfg.land_rot_max_dps)
        self.armed = False
        self.mode = Mode.MANUAL
        self.landed = True
        self.events = AutopilotEvents()
        self._setpoint: PositionSetpoint | None = None
        self._setpoint_time = -math.inf
        self._hold: PositionSetpoint | None = None
        self._home: tuple[float, float, float] | None = None  # where it armed, world ENU
        self._landed_since: float | None = None
        self._landed_at: float | None = None  # when "landed" last became true
        self._taken_off = False  # since arming (PX4's _have_taken_off_since_arming)
        self._collective = 0.0
        self._contact_s = 0.0
        self._attitude: AttitudeTarget | None = None  # the stream is attitude, not position
        self._yaw_rate = math.nan  # offboard yaw-rate set-point (rad/s), NaN: none
        self._yaw_sp: float | None = None  # held or integrated heading (rad)
        self._takeoff_z: float | None = None  # AUTO.TAKEOFF height above home (m)
        self._contact_sp: PositionSetpoint | None = None  # _ground_contact's last set-point
        self._wants_down = False

    # ---------------------------------------------------------------- commands
    def send_setpoint(
        self, sp: PositionSetpoint, time_s: float, yaw_rate_radps: float = math.nan
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED's role: a set-point of the offboard stream.

        Non-finite entries are made "not controlled" (:func:`sanitize_setpoint`); a finite
        ``yaw_rate_radps`` (rad/s, about world z up) turns the heading at that rate when the
        yaw is NaN, as PX4's yawspeed set-point.
        """
        self._setpoint, self._setpoint_time = sanitize_setpoint(sp), time_s
        self._attitude = None
        self._yaw_rate = float(yaw_rate_radps) if math.isfinite(yaw_rate_radps) else math.nan

    def send_attitude_target(self, target: AttitudeTarget, time_s: float) -> bool:
        """SET_ATTITUDE_TARGET's role: an attitude (or rate) and thrust set-point of the stream.

        Returns False (and keeps the previous set-point) if it carries anything non-finite
        it would use.
        """
        rates = target.body_rate_radps
        if target.quat_wxyz is not None:  # with an attitude, a non-finite rate is no rate
            rates = tuple(r if math.isfinite(r) else math.nan for r in rates)  # type: ignore[assignment]
        q_ok = target.quat_wxyz is None or (
            all(math.isfinite(c) for c in target.quat_wxyz)
            and abs(math.fsum(c * c for c in target.quat_wxyz) - 1.0) < 0.1
        )
        r_ok = target.quat_wxyz is not None or all(math.isfinite(c) for c in rates)
        if not (q_ok and r_ok and math.isfinite(target.thrust_frac)):
            self.events.rejected.append("attitude target: non-finite or not a unit quaternion")
            return False
        thrust = min(max(target.thrust_frac, 0.0), 1.0)
        q = target.quat_wxyz
        if q is not None:
            n = math.sqrt(math.fsum(c * c for c in q))
            q = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        self._attitude = AttitudeTarget(q, rates, thrust)
        self._setpoint_time = time_s
        return True

    def takeoff(self, altitude_m: float) -> bool:
        """AUTO.TAKEOFF: climb ``altitude_m`` above where it armed, then hold; armed only."""
        if not self.armed or not math.isfinite(altitude_m) or altitude_m <= 0.0:
            self.events.rejected.append("takeoff: disarmed or bad altitude")
            return False
        self.mode = Mode.TAKEOFF
        self._takeoff_z = altitude_m
        self._hold = None
        return True

    def return_to_launch(self) -> bool:
        """AUTO.RTL: climb to the return altitude, fly home, land; armed only. Whatever the
        mode before (a Hold's set-point is dropped, or RTL would hold it)."""
        if not self.armed:
            self.events.rejected.append("return: disarmed")
            return False
        self.mode = Mode.RETURN
        self._hold = None
        return True

    def hold(self) -> bool:
        """AUTO.LOITER: hold where the vehicle is (on the ground: idle)."""
        self.mode = Mode.HOLD
        self._hold = None
        return True

    @property
    def landed_state(self) -> LandedState:
        """What PX4's EXTENDED_SYS_STATE.landed_state would say."""
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode == Mode.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == Mode.LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR

    def _stream_alive(self, time_s: float) -> bool:
        return time_s - self._setpoint_time <= 1.0 / self.cfg.offboard_min_rate_hz

    def set_offboard(self, time_s: float) -> bool:
        """Enter offboard (MAV_CMD_DO_SET_MODE, PX4 main mode 6); refused without a stream."""
        if not self._stream_alive(time_s):
            self.events.rejected.append("offboard: no set-point stream")
            return False
        self.mode = Mode.OFFBOARD
        self._hold = None
        return True

    def arm(self) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM with param1 = 1; accepted on the ground, and when
        already armed (PX4's commander: "not changed", acknowledged as accepted)."""
        if self.armed:
            return True
        if not self.landed:
            self.events.rejected.append("arm: not landed")
            return False
        self.controller.reset()
        self._home = None  # taken at the first armed tick
        self._taken_off = False
        self.armed = True
        return True

    def disarm(self, force: bool = False) -> bool:
        """Disarm; refused in the air unless ``force`` (PX4's 21196: the motors stop)."""
        if not self.landed and not force:
            self.events.rejected.append("disarm: not landed")
            return False
        self.armed = False
        self.mode = Mode.MANUAL
        self._attitude = None
        return True

    def land(self) -> None:
        """Switch to land mode: descend where we are, disarm when landed."""
        self.mode = Mode.LAND

    # ---------------------------------------------------------------- loop
    def _active_setpoint(self, pos: Vec, yaw: float, t: float) -> PositionSetpoint:
        if self.mode == Mode.OFFBOARD:
            fresh = t - self._setpoint_time <= self.cfg.offboard_loss_timeout_s
            if fresh and self._setpoint is not None:
                return self._with_heading(self._setpoint, yaw)
            self.events.offboard_losses += 1  # COM_OF_LOSS_T failsafe: COM_OBL_RC_ACT
            self.mode = {"hold": Mode.HOLD, "land": Mode.LAND, "return": Mode.RETURN}[
                self.cfg.offboard_loss_action
            ]
            self._hold = None
            self._attitude = None
        if self.mode == Mode.TAKEOFF:
            hz = self._home[2] if self._home is not None else pos[2]
            z = hz + (self._takeoff_z or self.cfg.return_altitude_m)
            if self._hold is None:
                self._hold = PositionSetpoint(np.array([pos[0], pos[1], z]), yaw)
            if abs(pos[2] - z) < TAKEOFF_REACHED_M:
                self.mode = Mode.HOLD  # PX4: AUTO.TAKEOFF ends in AUTO.LOITER there
            return self._hold
        if self.mode == Mode.RETURN:
            sp = self._return_setpoint(pos, yaw)
            if sp is not None:
                return sp
            self.mode = Mode.LAND  # over home: land there, as PX4's RTL does
        if self.mode == Mode.LAND:
            return PositionSetpoint(
                np.array([pos[0], pos[1], math.nan]), yaw, np.array([0.0, 0.0, -LAND_DESCENT_MPS])
            )
        if self._hold is None:
            self._hold = PositionSetpoint(np.array(pos), yaw)
        return self._hold

    def _with_heading(self, sp: PositionSetpoint, yaw: float) -> PositionSetpoint:
        """A NaN yaw holds the heading (or turns it at the yaw-rate set-point), as PX4."""
        if not math.isnan(sp.yaw_rad):
            self._yaw_sp = None
            return sp
        if self._yaw_sp is None:
            self._yaw_sp = yaw
        if math.isfinite(self._yaw_rate):
            # integrate, but never lead the vehicle by more than 0.5 rad (no wind-up)
            ahead = math.remainder(self._yaw_sp + self._yaw_rate * self.dt - yaw, math.tau)
            self._yaw_sp = yaw + min(max(ahead, -0.5), 0.5)
        return PositionSetpoint(sp.position_m, self._yaw_sp, sp.velocity_mps)

    def _return_setpoint(self, pos: Vec, yaw: float) -> PositionSetpoint | None:
        """RTL: climb to the return altitude over here, fly home at it; None once home."""
        hx, hy, hz = self._home or (pos[0], pos[1], pos[2])
        z = max(pos[2], hz + self.cfg.return_altitude_m)
        if pos[2] < hz + self.cfg.return_altitude_m - 0.3:
            if self._hold is None:
                self._hold = PositionSetpoint(np.array([pos[0], pos[1], z]), yaw)
            return self._hold
        if math.hypot(pos[0] - hx, pos[1] - hy) > 0.5:
            return PositionSetpoint(np.array([hx, hy, z]), yaw)
        return None

    def _ground_contact(self, sp: PositionSetpoint, vel: Vec) -> bool:
        """PX4's first land-detector stage: descent commanded, yet no vertical motion.

        As PX4's MulticopterLandDetector, a commanded descent counts only from
        ``LAND_DETECT_DESCENT_FACTOR`` x LNDMC_Z_VEL_MAX (``land_z_vel_max_mps``) down: a
        slower touchdown is never detected, and PX4 then refuses to disarm.
        """
        c = self.cfg
        if sp is not self._contact_sp:  # a property of the set-point: once per set-point
            vz_sp = float(sp.velocity_mps[2])
            self._contact_sp = sp
            self._wants_down = (
                math.isfinite(vz_sp) and -vz_sp >= LAND_DETECT_DESCENT_FACTOR * c.land_z_vel_max_mps
            ) or (not math.isnan(sp.position_m[2]) and sp.position_m[2] < -1e3)
        if not self._wants_down or vel[2] > c.land_z_vel_max_mps:  # climbing: no contact
            return False
        if self._contact_s >= GROUND_CONTACT_S:
            # latched: sliding or rocking on a slope must not restore full thrust, which
            # would unload the pads and let the wind push the vehicle along the plane
            return True
        return (
            abs(vel[2]) < 0.5 * c.land_z_vel_max_mps
            and math.hypot(vel[0], vel[1]) < c.land_xy_vel_max_mps
        )

    def _detect_landing(self, vel: Vec, rate: Vec, t: float) -> None:
        c = self.cfg
        if not self.armed:
            # PX4: disarmed is landed, so a vehicle rocking on its pads after the disarm (or
            # a noisy estimate) never reads as airborne to the mission and the onboard verdict
            self.landed = True
            return
        wx, wy, wz = rate
        calm = (
            abs(vel[2]) < c.land_z_vel_max_mps
            and math.hypot(vel[0], vel[1]) < c.land_xy_vel_max_mps
            and math.sqrt(wx * wx + wy * wy + wz * wz) < self._land_rot_max_radps
            and (not self.armed or self._collective < c.land_thrust_frac * self.hover_n)
        )
        if not calm:
            self._landed_since = None
            self.landed = False
            return
        if self._landed_since is None:
            self._landed_since = t
        # once landed (at boot, too) it stays landed while calm, as PX4's detector
        self.landed = self.landed or t - self._landed_since >= c.land_time_s

    def _auto_disarm_due(self, t: float) -> bool:
        """PX4's auto-disarm on landing: armed, taken off since arming, landed for
        ``disarm_land_s`` (commander's handleAutoDisarm)."""
        wait = self.cfg.disarm_land_s
        return (
            wait > 0.0
            and self.armed
            and self._taken_off
            and self.landed
            and self._landed_at is not None
            and t - self._landed_at >= wait
        )

    def update(
        self,
        t: float,
        pos_m: Sequence[float],
        vel_mps: Sequence[float],
        quat_wxyz: Sequence[float],
        rate_radps: Sequence[float],
    ) -> list[float]:
        """One control tick at ``control_hz``: rotor thrusts (N), zero when disarmed.

        Parameters
        ----------
        t : float
            Time (s).
        pos_m, vel_mps : sequence of 3 floats
            Position (m) and velocity (m/s), world ENU.
        quat_wxyz : sequence of 4 floats
            Attitude, world-from-body (w, x, y, z).
        rate_radps : sequence of 3 floats
            Body rates (rad/s), body FLU.
        """
        # a sum is finite when every term is (and, but for overflow, only then): one check
        # per tick, the element-wise one only to confirm
        state = (*pos_m, *vel_mps, *quat_wxyz, *rate_radps)
        if not math.isfinite(sum(state)) and not all(math.isfinite(x) for x in state):
            self.events.rejected.append("state: non-finite")
            self.controller.reset()
            self._collective = 0.0
            return [0.0, 0.0, 0.0, 0.0]
        # tuples once per tick: the cascade's small-vector maths takes tuples (geometry.py)
        pos: Vec = (pos_m[0], pos_m[1], pos_m[2])
        vel: Vec = (vel_mps[0], vel_mps[1], vel_mps[2])
        quat: Quat = (quat_wxyz[0], quat_wxyz[1], quat_wxyz[2], quat_wxyz[3])
        rate: Vec = (rate_radps[0], rate_radps[1], rate_radps[2])
        was_landed = self.landed
        self._detect_landing(vel, rate, t)
        if self.landed and not was_landed:
            self._landed_at = t
        if self.armed and not self.landed:
            self._taken_off = True
        if self._auto_disarm_due(t):
            self.disarm()
            self.events.disarmed_by_landing += 1
        if not self.armed:
            self._collective = 0.0
            return [0.0, 0.0, 0.0, 0.0]
        if self.mode == Mode.LAND and self.landed:
            self.disarm()
            return [0.0, 0.0, 0.0, 0.0]
        if self.landed and self.mode in (Mode.MANUAL, Mode.HOLD, Mode.RETURN):
            # armed on the ground, nothing asks to climb: idle, as PX4 before a take-off
            self.controller.reset()
            self._collective = 0.0
            self._hold = None
            return [self.controller.air.min_thrust_n] * 4
        w, x, y, z = quat  # yaw_of's formula, without its conversion: quat is floats already
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        if self._home is None:
            self._home = (pos[0], pos[1], pos[2])
        if self.mode == Mode.OFFBOARD and self._attitude is not None:
            if t - self._setpoint_time <= self.cfg.offboard_loss_timeout_s:
                return self._fly_attitude(self._attitude, quat, rate)
        sp = self._active_setpoint(pos, yaw, t)
        # on ground contact the collective ramps down and the attitude holds level with no
        # horizontal correction, as PX4's position controller does before "maybe landed"
        self._contact_s = self._contact_s + self.dt if self._ground_contact(sp, vel) else 0.0
        ramp = min(1.0, max(0.0, (self._contact_s - GROUND_CONTACT_S) / THRUST_RAMP_S))
        self.controller.collective_max_n = (1.0 - ramp) * 4 * self.controller.air.max_thrust_n
        if ramp > 0.0:
            self.controller.freeze_integrators()
            self.controller.hold_level()
        thrust = self.controller.update(sp, pos, vel, quat, rate, self.dt)
        if not math.isfinite(thrust[0] + thrust[1] + thrust[2] + thrust[3]) and not all(
            math.isfinite(x) for x in thrust
        ):  # never hand MuJoCo a NaN
            self.events.rejected.append("cascade: non-finite output, reset")
            self.controller.reset()
            thrust = self.controller.update(
                PositionSetpoint(np.array(pos), yaw), pos, vel, quat, rate, self.dt
            )
            if not all(math.isfinite(x) for x in thrust):
                thrust = [0.25 * self.hover_n] * 4
        if ramp >= 1.0:
            # spooled down on the ground: idle the rotors, or the attitude loop's torque
            # would keep ~40 % of hover thrust and tip the vehicle on its pads
            thrust = [0.0, 0.0, 0.0, 0.0]
        self._collective = sum(thrust)
        return thrust

    def _fly_attitude(self, target: AttitudeTarget, quat: Quat, rate: Vec) -> list[float]:
        """Attitude (or rate) and collective straight to the attitude and rate loops."""
        c = self.controller
        if target.quat_wxyz is not None:
            from_attitude = c.rate_setpoint(quat, target.quat_wxyz)
            given = target.body_rate_radps
            rate_sp: Vec = (
                from_attitude[0] if math.isnan(given[0]) else given[0],
                from_attitude[1] if math.isnan(given[1]) else given[1],
                from_attitude[2] if math.isnan(given[2]) else given[2],
            )
        else:
            rate_sp = target.body_rate_radps
        c.last_rate_sp = rate_sp
        torque = c.torque_setpoint(rate_sp, rate, self.dt)
        collective = target.thrust_frac * 4 * c.air.max_thrust_n
        thrust = c.allocate(collective, torque)
        if not all(math.isfinite(x) for x in thrust):
            c.reset()
            thrust = [0.25 * collective] * 4
        self._collective = sum(thrust)
        return thrust
