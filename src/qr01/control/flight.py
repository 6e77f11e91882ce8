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
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

GRAVITY = 9.81
E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class FlightGains:
    """Cascade gains and limits; PX4 parameter names in the comments."""

    pos_xy_p: float = 0.95  # MPC_XY_P [1/s]
    pos_z_p: float = 1.0  # MPC_Z_P [1/s]
    vel_xy_p: float = 1.8  # MPC_XY_VEL_P_ACC [1/s]
    vel_xy_i: float = 0.4  # MPC_XY_VEL_I_ACC [1/s^2]
    vel_xy_d: float = 0.2  # MPC_XY_VEL_D_ACC [-]
    vel_z_p: float = 4.0  # MPC_Z_VEL_P_ACC [1/s]
    vel_z_i: float = 2.0  # MPC_Z_VEL_I_ACC [1/s^2]
    vel_z_d: float = 0.0  # MPC_Z_VEL_D_ACC [-]
    vel_xy_max: float = 3.0  # MPC_XY_VEL_MAX [m/s] (PX4 12; indoors-sized)
    vel_up_max: float = 3.0  # MPC_Z_VEL_MAX_UP [m/s]
    vel_down_max: float = 1.5  # MPC_Z_VEL_MAX_DN [m/s]
    tilt_max_rad: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    thrust_min_frac: float = 0.08  # MPC_THR_MIN [-] of full thrust
    thrust_max_frac: float = 1.0  # MPC_THR_MAX
    att_p: tuple[float, float, float] = (6.5, 6.5, 2.8)  # MC_ROLL_P, MC_PITCH_P, MC_YAW_P
    yaw_weight: float = 0.4  # MC_YAW_WEIGHT
    rate_max_radps: tuple[float, float, float] = (
        math.radians(220.0),
        math.radians(220.0),
        math.radians(200.0),
    )  # MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX
    yaw_rate_auto_max_radps: float = math.radians(45.0)  # MPC_YAWRAUTO_MAX
    rate_p: tuple[float, float, float] = (20.0, 20.0, 8.0)  # [rad/s^2 per rad/s]
    rate_i: tuple[float, float, float] = (10.0, 10.0, 4.0)
    rate_d: tuple[float, float, float] = (0.15, 0.15, 0.0)
    rate_i_limit: float = 10.0  # [rad/s^2]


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
    """

    mass_kg: float
    inertia_kgm2: NDArray[np.float64]
    rotor_positions_m: NDArray[np.float64]
    rotor_yaw_m: NDArray[np.float64]
    max_thrust_n: float

    def allocation(self) -> NDArray[np.float64]:
        """Matrix from rotor thrusts (4,) to [collective, tau_x, tau_y, tau_z], shape (4, 4)."""
        p = self.rotor_positions_m
        return np.vstack([np.ones(4), p[:, 1], -p[:, 0], self.rotor_yaw_m])


@dataclass
class PositionSetpoint:
    """Local-frame set-point (world ENU): position, optional velocity feed-forward, yaw.

    ``position_m`` entries may be NaN to fly that axis on ``velocity_mps`` alone, as PX4's
    trajectory set-points allow.
    """

    position_m: NDArray[np.float64]
    yaw_rad: float = 0.0
    velocity_mps: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))


Vec = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# Small-vector math on plain floats: the cascade runs at hundreds of hertz inside Python, where
# numpy's per-call overhead on 3-vectors costs more than the arithmetic (measured: 158 us per
# update with numpy, see docs/simulation.md).


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Quat) -> Quat:
    """Conjugate (inverse of a unit quaternion)."""
    return (q[0], -q[1], -q[2], -q[3])


def _cross(u: Vec, v: Vec) -> Vec:
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def _normalize(v: tuple[float, ...]) -> tuple[float, ...]:
    n = math.sqrt(sum(c * c for c in v))
    return tuple(c / n for c in v)


def quat_from_two_vectors(u: Vec, v: Vec) -> Quat:
    """Shortest rotation taking unit vector u onto unit vector v, (w, x, y, z)."""
    c = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
    if c < -1.0 + 1e-9:  # opposite: half a turn about any perpendicular axis
        axis = _cross(u, (1.0, 0.0, 0.0))
        if abs(axis[0]) + abs(axis[1]) + abs(axis[2]) < 1e-6:
            axis = _cross(u, (0.0, 1.0, 0.0))
        ax = _normalize(axis)
        return (0.0, ax[0], ax[1], ax[2])
    a = _cross(u, v)
    return _normalize((1.0 + c, a[0], a[1], a[2]))  # type: ignore[return-value]


def quat_from_matrix(r: NDArray) -> Quat:
    """(w, x, y, z) from a rotation matrix, shape (3, 3) (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    t = float(np.trace(r))
    if t > 0.0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    return _normalize(tuple(float(c) for c in q))  # type: ignore[return-value]


def _body_axis_z(q: Quat) -> Vec:
    """Third column of the rotation matrix of q: body z in the world frame."""
    w, x, y, z = q
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


def quat_to_matrix(q: Quat) -> NDArray:
    """Rotation matrix of a unit (w, x, y, z) quaternion, shape (3, 3)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def body_z_to_attitude(body_z: Vec, yaw_rad: float) -> Quat:
    """PX4's ControlMath::bodyzToAttitude in ENU/FLU: thrust axis and yaw -> quaternion."""
    y_c = (-math.sin(yaw_rad), math.cos(yaw_rad), 0.0)
    x_b = _cross(y_c, body_z)
    n = math.sqrt(x_b[0] ** 2 + x_b[1] ** 2 + x_b[2] ** 2)
    x_b = (x_b[0] / n, x_b[1] / n, x_b[2] / n) if n > 1e-6 else (1.0, 0.0, 0.0)
    y_b = _cross(body_z, x_b)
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

    def __init__(
        self, airframe: Airframe, gains: FlightGains | None = None, position_every: int = 1
    ):
        if position_every < 1:
            raise ValueError(f"position_every must be >= 1, got {position_every}")
        self.air = airframe
        self.gains = gains or FlightGains()
        self.position_every = position_every
        inv = np.linalg.inv(airframe.allocation())
        # columns of the inverse allocation as float tuples for the hot path
        self._alloc_cols = [tuple(float(v) for v in inv[:, k]) for k in range(4)]
        self._inertia = [[float(v) for v in row] for row in airframe.inertia_kgm2]
        self.reset()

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

    def freeze_integrators(self) -> None:
        """Stop the velocity integrator for this update (pads pressing on the ground)."""
        self._frozen = True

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
        force[2] += m * GRAVITY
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
        q_red = quat_mul(quat_from_two_vectors(_body_axis_z(q), _body_axis_z(q_sp)), q)
        q_mix = quat_mul(quat_conj(q_red), q_sp)
        if q_mix[0] < 0.0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
        w = min(max(q_mix[0], -1.0), 1.0)
        z = min(max(q_mix[3], -1.0), 1.0)
        yw = g.yaw_weight
        q_d = quat_mul(q_red, (math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))))
        q_e = quat_mul(quat_conj(q), q_d)
        sign = 2.0 if q_e[0] >= 0.0 else -2.0
        # PX4 divides the yaw gain by the yaw weight to undo the weight's rescaling
        gains = (g.att_p[0], g.att_p[1], g.att_p[2] / yw if yw > 1e-4 else g.att_p[2])
        lim = g.rate_max_radps
        return tuple(  # type: ignore[return-value]
            min(max(gains[k] * sign * q_e[k + 1], -lim[k]), lim[k]) for k in range(3)
        )

    def torque_setpoint(self, rate_sp: Vec, rate: Vec, dt: float) -> Vec:
        """Body-rate PID in angular acceleration, times inertia, plus gyroscopic term (N m)."""
        g = self.gains
        prev = self._prev_rate or rate
        self._prev_rate = rate
        alpha = []
        for k in range(3):
            err = rate_sp[k] - rate[k]
            alpha.append(
                g.rate_p[k] * err + self._rate_int[k] - g.rate_d[k] * (rate[k] - prev[k]) / dt
            )
            self._rate_int[k] = min(
                max(self._rate_int[k] + g.rate_i[k] * err * dt, -g.rate_i_limit), g.rate_i_limit
            )
        j = self._inertia
        j_alpha = [j[r][0] * alpha[0] + j[r][1] * alpha[1] + j[r][2] * alpha[2] for r in range(3)]
        j_rate = (
            j[0][0] * rate[0] + j[0][1] * rate[1] + j[0][2] * rate[2],
            j[1][0] * rate[0] + j[1][1] * rate[1] + j[1][2] * rate[2],
            j[2][0] * rate[0] + j[2][1] * rate[1] + j[2][2] * rate[2],
        )
        gyro = _cross(rate, j_rate)
        return (j_alpha[0] + gyro[0], j_alpha[1] + gyro[1], j_alpha[2] + gyro[2])

    def allocate(self, collective_n: float, torque_nm: Vec) -> list[float]:
        """Rotor thrusts (N) for a collective and body torques; yaw yields first, then
        collective, so roll and pitch keep their authority."""
        t_max = self.air.max_thrust_n
        c0, c1, c2, c3 = self._alloc_cols
        base = [
            c0[i] * collective_n + c1[i] * torque_nm[0] + c2[i] * torque_nm[1] for i in range(4)
        ]
        yaw = [c3[i] * torque_nm[2] for i in range(4)]
        scale = 1.0
        for _ in range(3):  # shrink yaw until it fits, if it can
            u = [base[i] + scale * yaw[i] for i in range(4)]
            if min(u) >= 0.0 and max(u) <= t_max:
                return u
            scale *= 0.5
        # shift along the pure-collective direction (the CoM is off the rotor centre, so a
        # uniform shift would leak into roll and pitch) until the thrusts fit
        over = max((u[i] - t_max) / c0[i] for i in range(4))
        if over > 0.0:
            u = [u[i] - over * c0[i] for i in range(4)]
        under = min(u[i] / c0[i] for i in range(4))
        if under < 0.0:
            u = [u[i] - under * c0[i] for i in range(4)]
        return [min(max(v, 0.0), t_max) for v in u]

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
        self._frozen = False
        return self.allocate(min(self._collective, self.collective_max_n), torque)
