"""The offboard landing mission (thesis 4.2.6) as a state machine over ports.

For each target in turn: stream set-points, enter offboard, arm; climb to the cruise altitude;
fly over the target; descend fast to the approach height; align (yaw from the leg controller,
legs set and settled); descend with a speed that falls with the pad distance; confirm
touchdown when the pad distance stays near zero for ``touchdown_hold_s`` and the land detector
agrees; disarm and rest; then the next target. Refusals and aborts (slope out of envelope, no
estimate for too long, excessive tilt near the ground, a phase timeout) climb back to the
cruise altitude and go on with the next target; the mission never lands on purpose where it
was told not to.

The mission talks to the vehicle only through :class:`VehicleLink` (the simulated autopilot or
PX4 over MAVLink) and reads the leg controller's :class:`~qr01.ports.LegOutput`. World ENU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol

import numpy as np

from qr01.config import VehicleConfig
from qr01.control.flight import PositionSetpoint
from qr01.control.leg_controller import LEVEL_ENTER_DEG, wrap_pi
from qr01.ports import LegOutput, Odometry

STREAM_BEFORE_OFFBOARD_S = 0.5
ARRIVE_XY_M = 0.15
ARRIVE_SPEED_MPS = 0.3
SERVO_SETTLE_EXTRA_S = 0.3


class VehicleLink(Protocol):
    """What the mission needs of a vehicle (simulated autopilot or PX4 over MAVLink)."""

    def send_setpoint(self, sp: PositionSetpoint, time_s: float) -> None: ...

    def set_offboard(self, time_s: float) -> bool: ...

    def arm(self) -> bool: ...

    def disarm(self) -> bool: ...

    @property
    def armed(self) -> bool: ...

    @property
    def landed(self) -> bool: ...


LANDING_PHASES = frozenset({"align", "descend", "touchdown"})


class Phase(StrEnum):
    """Mission phases, in order of a normal landing."""

    STREAM = "stream"
    ARM = "arm"
    TAKEOFF = "takeoff"
    TRANSIT = "transit"
    APPROACH = "approach"
    ALIGN = "align"
    DESCEND = "descend"
    TOUCHDOWN = "touchdown"
    REST = "rest"
    CLIMB_BACK = "climb_back"
    DONE = "done"


@dataclass(frozen=True)
class Target:
    """A landing target: where the plane is (world ENU, m), known as in the thesis."""

    x_m: float
    y_m: float
    top_z_m: float


@dataclass
class Attempt:
    """The mission's own record of one target (physics judges the landing separately)."""

    index: int
    outcome: str = "pending"  # "landed", "refused", "aborted"
    reason: str | None = None
    est_slope_deg: float | None = None
    est_aspect_deg: float | None = None
    descent_start_s: float | None = None
    touchdown_s: float | None = None
    rest_start_s: float | None = None
    rest_end_s: float | None = None


@dataclass
class MissionState:
    """Everything the mission remembers between updates."""

    phase: Phase = Phase.STREAM
    phase_start_s: float = 0.0
    target_index: int = 0
    yaw_sp_rad: float | None = None
    hold_xy: tuple[float, float] | None = None
    near_zero_since: float | None = None
    servo_steady_since: float | None = None
    last_servo_cmd: float | None = None
    last_estimate_s: float | None = None
    out_of_envelope_since: float | None = None
    refused_estimate: tuple[float | None, float | None] | None = None
    attempts: list[Attempt] = field(default_factory=list)


class Mission:
    """The thesis's offboard node: ``update(t, odom, leg)`` at a steady rate (e.g. 50 Hz).

    Parameters
    ----------
    cfg : VehicleConfig
        Uses ``mission`` and ``servo``.
    targets : sequence of Target
    link : VehicleLink
    """

    def __init__(self, cfg: VehicleConfig, targets: list[Target], link: VehicleLink):
        self.cfg, self.m = cfg, cfg.mission
        self.targets = list(targets)
        self.link = link
        self.s = MissionState(attempts=[Attempt(i) for i in range(len(targets))])
        self._yaw_rate = math.radians(45.0)  # MPC_YAWRAUTO_MAX
        self._servo_travel_s = math.radians(2 * cfg.servo.range_deg) / cfg.servo.speed_rad_s

    # ------------------------------------------------------------------ helpers
    @property
    def phase(self) -> Phase:
        """The current phase."""
        return self.s.phase

    @property
    def done(self) -> bool:
        """True once every target was attempted."""
        return self.s.phase == Phase.DONE

    @property
    def attempt(self) -> Attempt:
        """The record of the current target."""
        return self.s.attempts[min(self.s.target_index, len(self.targets) - 1)]

    def _go(self, phase: Phase, t: float) -> None:
        self.s.phase, self.s.phase_start_s = phase, t
        self.s.near_zero_since = None

    def _elapsed(self, t: float) -> float:
        return t - self.s.phase_start_s

    def _slew_yaw(self, target: float | None, yaw_now: float, dt: float) -> float:
        if self.s.yaw_sp_rad is None:
            self.s.yaw_sp_rad = yaw_now
        if target is not None:
            err = wrap_pi(target - self.s.yaw_sp_rad)
            step = self._yaw_rate * dt
            self.s.yaw_sp_rad = wrap_pi(self.s.yaw_sp_rad + max(-step, min(step, err)))
        return self.s.yaw_sp_rad

    def _send(self, t: float, xyz: tuple[float, float, float], yaw: float, vz: float = 0.0) -> None:
        sp = PositionSetpoint(np.array(xyz, dtype=float), yaw, np.array([0.0, 0.0, vz]))
        self.link.send_setpoint(sp, t)

    def _finish_target(self, t: float, outcome: str, reason: str | None) -> None:
        a = self.attempt
        if a.outcome == "pending":
            a.outcome, a.reason = outcome, reason
            if outcome == "refused" and self.s.refused_estimate is not None:
                a.est_slope_deg, a.est_aspect_deg = self.s.refused_estimate
        self.s.hold_xy = None
        self._go(Phase.CLIMB_BACK if outcome != "landed" else Phase.REST, t)

    def _next_target(self, t: float) -> None:
        self.s.target_index += 1
        self.s.hold_xy = None
        self.s.out_of_envelope_since = None
        self.s.last_estimate_s = None
        self._go(Phase.DONE if self.s.target_index >= len(self.targets) else Phase.ARM, t)

    def _track_leg(self, t: float, leg: LegOutput | None) -> None:
        if leg is None:
            return
        if leg.status in ("ok", "out_of_envelope"):
            self.s.last_estimate_s = t
        if self.s.phase in LANDING_PHASES:
            if leg.status == "ok":  # the estimate the gear is set for
                self.attempt.est_slope_deg = leg.slope_deg
                self.attempt.est_aspect_deg = leg.aspect_deg
            elif leg.status == "out_of_envelope":
                self.s.refused_estimate = (leg.slope_deg, leg.aspect_deg)
        self.s.out_of_envelope_since = (
            (self.s.out_of_envelope_since or t) if leg.status == "out_of_envelope" else None
        )
        tol = math.radians(self.m.servo_tolerance_deg)
        if self.s.last_servo_cmd is None or abs(leg.servo_target_rad - self.s.last_servo_cmd) > tol:
            self.s.servo_steady_since = t
            self.s.last_servo_cmd = leg.servo_target_rad

    def _checks_near_plane(self, t: float, odom: Odometry, leg: LegOutput | None) -> bool:
        """Aborts shared by align and descent; True if the target was given up."""
        m = self.m
        refusable = self.s.phase in (Phase.ALIGN, Phase.DESCEND)  # never once on the plane
        oob = self.s.out_of_envelope_since
        if refusable and oob is not None and t - oob > 1.0:
            self._finish_target(t, "refused", leg.reason if leg else "out of envelope")
            return True
        since = (
            self.s.last_estimate_s if self.s.last_estimate_s is not None else self.s.phase_start_s
        )
        if t - since > m.no_estimate_timeout_s:
            self._finish_target(t, "aborted", "no plane estimate")
            return True
        near = leg is not None and leg.pad_distance_m is not None and leg.pad_distance_m < 0.3
        if near and math.degrees(odom.tilt_rad) > m.max_tilt_near_ground_deg:
            self._finish_target(t, "aborted", "excessive tilt near the ground")
            return True
        if self._elapsed(t) > m.phase_timeout_s:
            self._finish_target(t, "aborted", f"{self.s.phase} timed out")
            return True
        return False

    # ------------------------------------------------------------------ update
    def update(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> Phase:
        """Advance the mission; call at a steady rate with the latest leg output."""
        self._track_leg(t, leg)
        handler = getattr(self, f"_phase_{self.s.phase.value}")
        handler(t, odom, leg, dt)
        return self.s.phase

    def _here(self, odom: Odometry) -> tuple[float, float, float]:
        p = odom.position_m
        return float(p[0]), float(p[1]), float(p[2])

    def _phase_stream(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        self._send(t, self._here(odom), self._slew_yaw(None, odom.yaw_rad, dt))
        if self._elapsed(t) >= STREAM_BEFORE_OFFBOARD_S:
            self._go(Phase.ARM, t)

    def _phase_arm(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        here = self._here(odom)
        self.s.hold_xy = (here[0], here[1])
        self._send(t, here, self._slew_yaw(None, odom.yaw_rad, dt))
        if self.link.set_offboard(t) and self.link.arm():
            self._go(Phase.TAKEOFF, t)

    def _cruise_z(self) -> float:
        return self.m.cruise_altitude_m

    def _phase_takeoff(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        x, y = self.s.hold_xy or self._here(odom)[:2]
        self._send(t, (x, y, self._cruise_z()), self._slew_yaw(None, odom.yaw_rad, dt))
        if abs(odom.position_m[2] - self._cruise_z()) < 0.2:
            self._go(Phase.TRANSIT, t)

    def _phase_transit(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        tg = self.targets[self.s.target_index]
        self._send(t, (tg.x_m, tg.y_m, self._cruise_z()), self._slew_yaw(None, odom.yaw_rad, dt))
        off = math.hypot(odom.position_m[0] - tg.x_m, odom.position_m[1] - tg.y_m)
        if off < ARRIVE_XY_M and float(np.linalg.norm(odom.velocity_mps)) < ARRIVE_SPEED_MPS:
            self._go(Phase.APPROACH, t)
        elif self._elapsed(t) > self.m.phase_timeout_s:
            self._finish_target(t, "aborted", "transit timed out")

    def _approach_z(self, tg: Target) -> float:
        return tg.top_z_m + self.m.approach_height_m

    def _phase_approach(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        tg = self.targets[self.s.target_index]
        yaw = self._slew_yaw(leg.yaw_target_rad if leg else None, odom.yaw_rad, dt)
        self._send(t, (tg.x_m, tg.y_m, self._approach_z(tg)), yaw)
        if abs(odom.position_m[2] - self._approach_z(tg)) < 0.1:
            self._go(Phase.ALIGN, t)
        elif self._elapsed(t) > self.m.phase_timeout_s:
            self._finish_target(t, "aborted", "approach timed out")

    def _phase_align(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        tg = self.targets[self.s.target_index]
        yaw = self._slew_yaw(leg.yaw_target_rad if leg else None, odom.yaw_rad, dt)
        self._send(t, (tg.x_m, tg.y_m, self._approach_z(tg)), yaw)
        if self._checks_near_plane(t, odom, leg):
            return
        if leg is None or leg.status != "ok" or leg.yaw_target_rad is None:
            return
        # on a nearly level plane any heading does (the leg controller holds it)
        yaw_err = (
            0.0
            if leg.slope_deg is not None and leg.slope_deg < LEVEL_ENTER_DEG
            else abs(wrap_pi(leg.yaw_target_rad - odom.yaw_rad))
        )
        settled = (
            self.s.servo_steady_since is not None
            and t - self.s.servo_steady_since > self._servo_travel_s / 2 + SERVO_SETTLE_EXTRA_S
        )
        if math.degrees(yaw_err) < self.m.align_tolerance_deg and settled:
            self.attempt.descent_start_s = t
            self._go(Phase.DESCEND, t)

    def _descent_speed(self, pad_distance: float) -> float:
        m = self.m
        return min(m.descent_fast_mps, max(m.descent_slow_mps, m.descent_gain_per_s * pad_distance))

    def _phase_descend(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        tg = self.targets[self.s.target_index]
        yaw = self._slew_yaw(leg.yaw_target_rad if leg else None, odom.yaw_rad, dt)
        dist = leg.pad_distance_m if leg is not None and leg.pad_distance_m is not None else None
        v = self._descent_speed(dist) if dist is not None else self.m.descent_slow_mps
        self._send(t, (tg.x_m, tg.y_m, math.nan), yaw, -v)
        if self._checks_near_plane(t, odom, leg):
            return
        if dist is not None and dist < self.m.touchdown_distance_m:
            self._go(Phase.TOUCHDOWN, t)
            self.s.near_zero_since = t

    def _phase_touchdown(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        tg = self.targets[self.s.target_index]
        yaw = self._slew_yaw(None, odom.yaw_rad, dt)
        self._send(t, (tg.x_m, tg.y_m, math.nan), yaw, -self.m.descent_slow_mps)
        dist = leg.pad_distance_m if leg is not None else None
        if dist is not None and dist > self.m.touchdown_distance_m:
            self.s.near_zero_since = None
        elif self.s.near_zero_since is None:
            self.s.near_zero_since = t
        if self._checks_near_plane(t, odom, leg):
            return
        held = (
            self.s.near_zero_since is not None
            and t - self.s.near_zero_since >= self.m.touchdown_hold_s
        )
        if held and self.link.landed and self.link.disarm():
            a = self.attempt
            a.touchdown_s, a.rest_start_s = t, t
            self._finish_target(t, "landed", None)

    def _phase_rest(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        self._send(t, self._here(odom), self._slew_yaw(None, odom.yaw_rad, dt))
        if self._elapsed(t) >= self.m.rest_s:
            self.attempt.rest_end_s = t
            self._next_target(t)

    def _phase_climb_back(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        x, y, _ = self._here(odom)
        if self.s.hold_xy is None:
            self.s.hold_xy = (x, y)
        self._send(t, (*self.s.hold_xy, self._cruise_z()), self._slew_yaw(None, odom.yaw_rad, dt))
        if abs(odom.position_m[2] - self._cruise_z()) < 0.3 or not self.link.armed:
            self.s.target_index += 1
            self.s.out_of_envelope_since = None
            self.s.last_estimate_s = None
            if self.s.target_index >= len(self.targets):
                self._go(Phase.DONE, t)
            else:
                self._go(Phase.TRANSIT if self.link.armed else Phase.ARM, t)

    def _phase_done(self, t: float, odom: Odometry, leg: LegOutput | None, dt: float) -> None:
        self._send(t, self._here(odom), self._slew_yaw(None, odom.yaw_rad, dt))
