"""A PX4-like multicopter cascade for the simulated vehicle.

Structure as PX4's ``mc_pos_control`` / ``mc_att_control`` / ``mc_rate_control``: position P
-> velocity PID -> acceleration -> thrust vector (tilt and thrust limits, vertical priority)
-> attitude set-point (``bodyzToAttitude``) -> quaternion attitude P with reduced yaw weight
-> body-rate PID -> control allocation (quad-X) with yaw given up first on saturation.

Frames: world ENU, body FLU (PX4 itself works in NED / FRD; the MAVLink adapter converts).
Position and attitude gains are PX4's defaults, which are already physical (1/s). PX4's rate
gains act on a normalised torque whose scale depends on the airframe, so the rate loop here is
written in angular acceleration (rad/s^2 per rad/s) and multiplied by the inertia; its default
gains give the rate loop a bandwidth below the motors' (1 / 12.5 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qr01.config.schema import FlightConfig
from qr01.geometry import (
    GRAVITY_MPS2,
    Quat,
    Vec,
    body_axis_z,
    cross,
    quat_conj,
    quat_from_matrix,
    quat_from_two_vectors,
    quat_mul,
)
from qr01.ports import PositionSetpoint


@dataclass(frozen=True)
class FlightGains:
    """Cascade gains and limits in the units the loops use (rad, not deg); PX4 names in
    :class:`~qr01.config.schema.FlightConfig`, where the values live."""

    pos_xy_p: float
    pos_z_p: float
    vel_xy_p: float
    vel_xy_i: float
    vel_xy_d: float
    vel_z_p: float
    vel_z_i: float
    vel_z_d: float
    vel_xy_max: float
    vel_up_max: float
    vel_down_max: float
    tilt_max_rad: float
    thrust_min_frac: float
    thrust_max_frac: float
    att_p: tuple[float, float, float]
    yaw_weight: float
    rate_max_radps: tuple[float, float, float]
    yaw_rate_auto_max_radps: float
    rate_p: tuple[float, float, float]
    rate_i: tuple[float, float, float]
    rate_d: tuple[float, float, float]
    rate_i_limit: float

    @classmethod
    def from_config(cls, f: FlightConfig) -> FlightGains:
        """From a vehicle config's ``flight`` section (the schema's defaults are PX4's, not
        the vehicle's: ``qav250.toml`` sets the QAV250 airframe's attitude gains)."""
        return cls(
            pos_xy_p=f.pos_xy_p_per_s,
            pos_z_p=f.pos_z_p_per_s,
            vel_xy_p=f.vel_xy_p_per_s,
            vel_xy_i=f.vel_xy_i_per_s2,
            vel_xy_d=f.vel_xy_d,
            vel_z_p=f.vel_z_p_per_s,
            vel_z_i=f.vel_z_i_per_s2,
            vel_z_d=f.vel_z_d,
            vel_xy_max=f.vel_xy_max_mps,
            vel_up_max=f.vel_up_max_mps,
            vel_down_max=f.vel_down_max_mps,
            tilt_max_rad=math.radians(f.tilt_max_deg),
            thrust_min_frac=f.thrust_min_frac,
            thrust_max_frac=f.thrust_max_frac,
            att_p=tuple(f.att_p_per_s),  # type: ignore[arg-type]
            yaw_weight=f.yaw_weight,
            rate_max_radps=tuple(math.radians(v) for v in f.rate_max_dps),  # type: ignore[arg-type]
            yaw_rate_auto_max_radps=math.radians(f.yaw_rate_auto_max_dps),
            rate_p=tuple(f.rate_p_per_s),  # type: ignore[arg-type]
            rate_i=tuple(f.rate_i_per_s2),  # type: ignore[arg-type]
            rate_d=tuple(f.rate_d),  # type: ignore[arg-type]
            rate_i_limit=f.rate_i_limit_radps2,
        )


@dataclass(frozen=True)
class Airframe:
    """What the controller knows of the vehicle.

    Attributes
    ----------
    mass_kg : float
    inertia_kgm2 : ndarray, shape (3, 3)
        About the centre of mass, body FLU.
    rotor_positions_m : ndarray, shape (4, 3)
        Rotor sites relative to the centre of mass, body FLU, PX4 order.
    rotor_yaw_m : ndarray, shape (4,)
        Yaw torque per newton of thrust of each rotor (m): -k_Q/k_T for ccw, + for cw.
    max_thrust_n : float
        Per rotor (N).
    min_thrust_n : float
        Per rotor while armed (N): the idle of ``propulsion.min_motor_speed_rad_s`` (PX4's
        PWM_MAIN_MIN / idle throttle), below which an armed motor never slows.
    """

    mass_kg: float
    inertia_kgm2: NDArray[np.float64]
    rotor_positions_m: NDArray[np.float64]
    rotor_yaw_m: NDArray[np.float64]
    max_thrust_n: float
    min_thrust_n: float = 0.0

    def allocation(self) -> NDArray[np.float64]:
        """Matrix from rotor thrusts (4,) to [collective, tau_x, tau_y, tau_z], shape (4, 4)."""
        p = self.rotor_positions_m
        return np.vstack([np.ones(4), p[:, 1], -p[:, 0], self.rotor_yaw_m])


def body_z_to_attitude(body_z: Vec, yaw_rad: float) -> Quat:
    """PX4's ControlMath::bodyzToAttitude in ENU/FLU: thrust axis and yaw -> quaternion."""
    y_c = (-math.sin(yaw_rad), math.cos(yaw_rad), 0.0)
    x_b = cross(y_c, body_z)
    n = math.sqrt(x_b[0] ** 2 + x_b[1] ** 2 + x_b[2] ** 2)
    x_b = (x_b[0] / n, x_b[1] / n, x_b[2] / n) if n > 1e-6 else (1.0, 0.0, 0.0)
    y_b = cross(body_z, x_b)
    # Shepperd on the columns (x_b, y_b, body_z) without building an array
    m00, m11, m22 = x_b[0], y_b[1], body_z[2]
    t = m00 + m11 + m22
    if t > 0.0:
        s = 2.0 * math.sqrt(t + 1.0)
        return (0.25 * s, (y_b[2] - body_z[1]) / s, (body_z[0] - x_b[2]) / s, (x_b[1] - y_b[0]) / s)
    return quat_from_matrix(np.column_stack([x_b, y_b, body_z]))


class FlightController:
    """The cascade; ``update`` returns the four rotor thrusts (N).

    As in PX4 the loops run at different rates: attitude and body rates on every call, the
    position and velocity loops on every ``position_every``-th call (PX4: rate loop at the
    gyro rate, IMU_GYRO_RATEMAX = 400 Hz by default; position loop at the estimator's 50-100 Hz).
    """

    def __init__(self, airframe: Airframe, gains: FlightGains, position_every: int = 1):
        if position_every < 1:
            raise ValueError(f"position_every must be >= 1, got {position_every}")
        self.air = airframe
        self.gains = gains  # (a setter: derives the constants)
        self.position_every = position_every
        inv = np.linalg.inv(airframe.allocation())
        # columns of the inverse allocation as float tuples for the hot path
        self._alloc_cols = [tuple(float(v) for v in inv[:, k]) for k in range(4)]
        self._inertia = [[float(v) for v in row] for row in airframe.inertia_kgm2]
        self.reset()

    @property
    def gains(self) -> FlightGains:
        """The cascade's gains; setting them (``sim serve`` on a new config) re-derives the
        per-tick constants."""
        return self._gains

    @gains.setter
    def gains(self, g: FlightGains) -> None:
        self._gains = g
        yw = g.yaw_weight
        # PX4 divides the yaw gain by the yaw weight to undo the weight's rescaling
        self._att_gains = (g.att_p[0], g.att_p[1], g.att_p[2] / yw if yw > 1e-4 else g.att_p[2])

    def reset(self) -> None:
        """Clear integrators and filters (e.g. on arming)."""
        self._vel_int = [0.0, 0.0, 0.0]
        self._rate_int = [0.0, 0.0, 0.0]
        self._prev_vel_err: list[float] | None = None
        self._prev_rate: Vec | None = None
        self.last_thrust_sp: Vec = (0.0, 0.0, 0.0)
        self.last_attitude_sp: Quat = (1.0, 0.0, 0.0, 0.0)
        self.last_rate_sp: Vec = (0.0, 0.0, 0.0)
        self._calls = 0
        self._collective = 0.0
        self.collective_max_n = math.inf
        self._frozen = False
        self._level = False

    def freeze_integrators(self) -> None:
        """Stop the velocity integrator for this update (pads pressing on the ground)."""
        self._frozen = True

    def hold_level(self) -> None:
        """No horizontal correction in this update: the thrust points straight up and the
        horizontal velocity integrator is cleared. PX4's position controller does this once
        its land detector has ground contact (``flying_but_ground_contact``: an empty
        set-point, integrators reset), so that an estimate drifting while the pads stand on
        the ground cannot tilt the vehicle on them."""
        self._level = True

    # -------------------------------------------------------------- position
    def velocity_setpoint(self, sp: PositionSetpoint, pos: Vec) -> list[float]:
        """Position P with feed-forward and PX4's speed limits (world ENU, m/s)."""
        g = self.gains
        gains = (g.pos_xy_p, g.pos_xy_p, g.pos_z_p)
        vel = []
        for k in range(3):
            target = float(sp.position_m[k])
            err = 0.0 if math.isnan(target) else target - pos[k]
            vel.append(float(sp.velocity_mps[k]) + gains[k] * err)
        xy = math.hypot(vel[0], vel[1])
        if xy > g.vel_xy_max:
            vel[0] *= g.vel_xy_max / xy
            vel[1] *= g.vel_xy_max / xy
        vel[2] = min(max(vel[2], -g.vel_down_max), g.vel_up_max)
        return vel

    def thrust_setpoint(self, vel_sp: list[float], vel: Vec, dt: float) -> list[float]:
        """Velocity PID -> thrust vector (N, world ENU) with tilt and thrust limits."""
        g, m = self.gains, self.air.mass_kg
        err = [vel_sp[k] - vel[k] for k in range(3)]
        prev = self._prev_vel_err or err
        self._prev_vel_err = err
        kp = (g.vel_xy_p, g.vel_xy_p, g.vel_z_p)
        kd = (g.vel_xy_d, g.vel_xy_d, g.vel_z_d)
        force = [
            m * (kp[k] * err[k] + self._vel_int[k] + kd[k] * (err[k] - prev[k]) / dt)
            for k in range(3)
        ]
        force[2] += m * GRAVITY_MPS2
        if self._level:
            force[0] = force[1] = 0.0
            self._vel_int[0] = self._vel_int[1] = 0.0
        f_max = 4.0 * self.air.max_thrust_n * g.thrust_max_frac
        f_min = 4.0 * self.air.max_thrust_n * g.thrust_min_frac
        # vertical priority, then the tilt and the remaining thrust cap the horizontal part
        fz = min(max(force[2], f_min), f_max)
        h_max = min(fz * math.tan(g.tilt_max_rad), math.sqrt(max(f_max**2 - fz**2, 0.0)))
        h = math.hypot(force[0], force[1])
        saturated = h > h_max or force[2] != fz
        if h > h_max:
            force[0] *= h_max / h
            force[1] *= h_max / h
        force[2] = fz
        if not saturated and not self._frozen:  # anti-windup: only while unsaturated
            ki = (g.vel_xy_i, g.vel_xy_i, g.vel_z_i)
            for k in range(3):
                self._vel_int[k] += ki[k] * err[k] * dt
        self.last_thrust_sp = (force[0], force[1], force[2])
        return force

    # -------------------------------------------------------------- attitude
    def rate_setpoint(self, q: Quat, q_sp: Quat) -> Vec:
        """PX4's quaternion attitude controller with reduced yaw weight (rad/s, body)."""
        g = self.gains
        q_red = quat_mul(quat_from_two_vectors(body_axis_z(q), body_axis_z(q_sp)), q)
        q_mix = quat_mul(quat_conj(q_red), q_sp)
        if q_mix[0] < 0.0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
        w = min(max(q_mix[0], -1.0), 1.0)
        z = min(max(q_mix[3], -1.0), 1.0)
        yw = g.yaw_weight
        q_d = quat_mul(q_red, (math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))))
        q_e = quat_mul(quat_conj(q), q_d)
        sign = 2.0 if q_e[0] >= 0.0 else -2.0
        k0, k1, k2 = self._att_gains
        l0, l1, l2 = g.rate_max_radps
        return (
            min(max(k0 * sign * q_e[1], -l0), l0),
            min(max(k1 * sign * q_e[2], -l1), l1),
            min(max(k2 * sign * q_e[3], -l2), l2),
        )

    def torque_setpoint(self, rate_sp: Vec, rate: Vec, dt: float) -> Vec:
        """Body-rate PID in angular acceleration, times inertia, plus gyroscopic term (N m)."""
        g = self.gains
        prev = self._prev_rate or rate
        self._prev_rate = rate
        # written out per axis (250 Hz from Python): the same expressions as a loop over k
        p0, p1, p2 = g.rate_p
        d0, d1, d2 = g.rate_d
        i0, i1, i2 = g.rate_i
        lim = g.rate_i_limit
        r0, r1, r2 = rate
        n0, n1, n2 = self._rate_int
        e0, e1, e2 = rate_sp[0] - r0, rate_sp[1] - r1, rate_sp[2] - r2
        a0 = p0 * e0 + n0 - d0 * (r0 - prev[0]) / dt
        a1 = p1 * e1 + n1 - d1 * (r1 - prev[1]) / dt
        a2 = p2 * e2 + n2 - d2 * (r2 - prev[2]) / dt
        self._rate_int = [
            min(max(n0 + i0 * e0 * dt, -lim), lim),
            min(max(n1 + i1 * e1 * dt, -lim), lim),
            min(max(n2 + i2 * e2 * dt, -lim), lim),
        ]
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self._inertia
        h0 = j00 * r0 + j01 * r1 + j02 * r2
        h1 = j10 * r0 + j11 * r1 + j12 * r2
        h2 = j20 * r0 + j21 * r1 + j22 * r2
        # J alpha + rate x (J rate), cross() written out
        return (
            j00 * a0 + j01 * a1 + j02 * a2 + (r1 * h2 - r2 * h1),
            j10 * a0 + j11 * a1 + j12 * a2 + (r2 * h0 - r0 * h2),
            j20 * a0 + j21 * a1 + j22 * a2 + (r0 * h1 - r1 * h0),
        )

    def allocate(self, collective_n: float, torque_nm: Vec) -> list[float]:
        """Rotor thrusts (N) for a collective and body torques; yaw yields first, then
        collective, so roll and pitch keep their authority."""
        t_max, t_min = self.air.max_thrust_n, self.air.min_thrust_n
        c0, c1, c2, c3 = self._alloc_cols
        base = [
            c0[i] * collective_n + c1[i] * torque_nm[0] + c2[i] * torque_nm[1] for i in range(4)
        ]
        yaw = [c3[i] * torque_nm[2] for i in range(4)]
        scale = 1.0
        for _ in range(3):  # shrink yaw until it fits, if it can
            u = [base[i] + scale * yaw[i] for i in range(4)]
            if min(u) >= t_min and max(u) <= t_max:
                return u
            scale *= 0.5
        # shift along the pure-collective direction (the CoM is off the rotor centre, so a
        # uniform shift would leak into roll and pitch) until the thrusts fit
        over = max((u[i] - t_max) / c0[i] for i in range(4))
        if over > 0.0:
            u = [u[i] - over * c0[i] for i in range(4)]
        under = min((u[i] - t_min) / c0[i] for i in range(4))
        if under < 0.0:
            u = [u[i] - under * c0[i] for i in range(4)]
        return [min(max(v, t_min), t_max) for v in u]

    # -------------------------------------------------------------- all
    def update(
        self, sp: PositionSetpoint, pos: Vec, vel: Vec, q: Quat, rate_body: Vec, dt: float
    ) -> list[float]:
        """One pass of the full cascade.

        Parameters
        ----------
        sp : PositionSetpoint
        pos, vel : sequence of 3 floats
            World ENU position (m) and velocity (m/s).
        q : sequence of 4 floats
            World-from-body attitude (w, x, y, z).
        rate_body : sequence of 3 floats
            Body rates, FLU (rad/s).
        dt : float
            Time since the last update (s).

        Returns
        -------
        list of 4 floats
            Rotor thrusts (N), PX4 motor order.
        """
        if self._calls % self.position_every == 0:
            outer_dt = dt * self.position_every
            force = self.thrust_setpoint(self.velocity_setpoint(sp, pos), vel, outer_dt)
            norm = math.sqrt(force[0] ** 2 + force[1] ** 2 + force[2] ** 2)
            self._collective = norm
            self.last_attitude_sp = body_z_to_attitude(
                (force[0] / norm, force[1] / norm, force[2] / norm), sp.yaw_rad
            )
        self._calls += 1
        q_sp = self.last_attitude_sp
        rate_sp = self.rate_setpoint(tuple(q), q_sp)  # type: ignore[arg-type]
        self.last_rate_sp = rate_sp
        torque = self.torque_setpoint(rate_sp, tuple(rate_body), dt)  # type: ignore[arg-type]
        self._frozen = self._level = False
        return self.allocate(min(self._collective, self.collective_max_n), torque)
