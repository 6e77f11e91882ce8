"""Named accessors over the MuJoCo model: rotor thrusts and servo target in; odometry, ToF frames
and contacts out. The same seed gives the same trajectory. The loops step it through
:class:`qr01.sim.sim_world.SimWorld`, which owns the tick, the ToF's schedule and the judge.

Frames: world ENU, body FLU, quaternions (w, x, y, z) as MuJoCo has them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from qr01.config import VehicleConfig
from qr01.control.leg_controller import rest_height_m
from qr01.gear.linkage import LinkageGeometry, forward_scalar
from qr01.perception.frame import ToFFrame
from qr01.ports import Odometry
from qr01.px4like.flight import Airframe
from qr01.sim.model import FloorTexture, GearMode, build, gear_state
from qr01.sim.tof import ToFSimulator
from qr01.world import Scenario


@dataclass(frozen=True)
class Contacts:
    """What touches what at this instant.

    Attributes
    ----------
    pads : tuple of 2 str or None
        Name of the world geom each pad (left, right) touches, or None.
    body_or_prop : tuple of str
        Vehicle geoms other than pads and struts that touch the world (a crash).
    struts : tuple of str
        Legs touching the world above the pad.
    """

    pads: tuple[str | None, str | None]
    body_or_prop: tuple[str, ...]
    struts: tuple[str, ...]


class Simulator:
    """The QAV250 with its gear in a scenario's world.

    Parameters
    ----------
    cfg : VehicleConfig
    scenario : Scenario
    gear : {"linkage", "kinematic"}, optional
        Gear fidelity (default ``cfg.sim.gear``).
    floor_texture : FloorTexture, optional
        An image on the floor, visual only (the tag map of ``--localization vision-render``).
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        scenario: Scenario,
        gear: GearMode | None = None,
        floor_texture: FloorTexture | None = None,
    ):
        self.cfg, self.scenario = cfg, scenario
        self.gear: GearMode = gear or cfg.sim.gear
        self.model = build(cfg, scenario, self.gear, floor_texture)
        self.data = mujoco.MjData(self.model)
        self.geometry = LinkageGeometry.from_gear(cfg.gear)
        self._servo_limit = math.radians(cfg.servo.range_deg)
        self._timestep = float(self.model.opt.timestep)
        self._bind_names()
        #: called with the simulator after every physics step when set (the loads probe of
        #: :mod:`qr01.loads`): it reads the state and must not change it
        self.step_probe: Callable[[Simulator], None] | None = None
        self.rng = np.random.default_rng(scenario.seed)
        self.tof = ToFSimulator(self.model, cfg, self._base_id, self.rng, scenario.tof_noise)
        self.reset()

    # ------------------------------------------------------------------ names
    def _bind_names(self) -> None:
        m, d = self.model, self.data
        self._base_id = m.body("base").id
        self._root_qpos = d.joint("root").qpos
        self._root_qvel = d.joint("root").qvel
        self._root_qacc = d.joint("root").qacc
        self._root_vel = self._root_qvel[:3]  # a view, sliced once
        joints = ["servo", "leg_left", "leg_right"]
        if self.gear == "linkage":
            joints += ["coupler_left", "coupler_right"]
        self._joint_qpos = {n: d.joint(n).qpos for n in joints}
        self._servo_ctrl = d.actuator("servo").ctrl
        w = mujoco.mjtWarning  # views of MuJoCo's counters, read at every control tick
        self._instability = (
            (d.warning[w.mjWARN_BADQPOS], "position"),
            (d.warning[w.mjWARN_BADQVEL], "velocity"),
            (d.warning[w.mjWARN_BADQACC], "acceleration"),
        )
        self._leg_ctrl = (
            (d.actuator("leg_left").ctrl, d.actuator("leg_right").ctrl)
            if self.gear == "kinematic"
            else None
        )
        self._rotor_ids = np.array([m.actuator(f"rotor{i}").id for i in range(1, 5)])
        self.max_thrust_n = float(m.actuator_ctrlrange[self._rotor_ids[0], 1])
        self._rotor_slots = [(int(i), int(m.actuator_actadr[i])) for i in self._rotor_ids]
        p = self.cfg.propulsion
        self._tau = {True: p.time_constant_up_s, False: p.time_constant_down_s}
        ids = [i for i, _ in self._rotor_slots]
        if ids != list(range(ids[0], ids[0] + 4)):
            raise RuntimeError("rotor actuators must be contiguous in the model")
        self._rotor_ctrl = d.ctrl[ids[0] : ids[0] + 4]  # a view: one write per step
        self._act = d.act
        self._wind_force = d.xfrc_applied[self._base_id, :3]
        self._drag_lin = self.cfg.aero.drag_linear_n_s_per_m
        self._drag_quad = self.cfg.aero.drag_quadratic_n_s2_per_m2
        self._pad_geoms = (m.geom("pad_left").id, m.geom("pad_right").id)
        self._strut_geoms = (m.geom("strut_left").id, m.geom("strut_right").id)
        self._geom_name = [m.geom(i).name for i in range(m.ngeom)]
        # one lookup per contact in the hot path: what each geom is, precomputed
        self._geom_kind = ["vehicle" if m.geom_contype[i] == 2 else "world" for i in range(m.ngeom)]
        self._geom_kind[self._pad_geoms[0]] = "pad_left"
        self._geom_kind[self._pad_geoms[1]] = "pad_right"
        for g in self._strut_geoms:
            self._geom_kind[g] = "strut"

    # ------------------------------------------------------------------ reset
    def rest_height_m(self, servo_rad: float = 0.0) -> float:
        """Base height at which the pads touch level ground for a servo angle (m)."""
        return rest_height_m(self.cfg, servo_rad)

    def reset(
        self,
        position_m: tuple[float, float, float] | None = None,
        yaw_deg: float | None = None,
        servo_rad: float = 0.0,
        thrust_n: float = 0.0,
    ) -> None:
        """Put the vehicle at rest: on the floor at the scenario's start by default.

        Parameters
        ----------
        position_m : tuple of 3 floats, optional
            Base position, world ENU (m); default the start with the pads on the floor.
        yaw_deg : float, optional
            Heading (default the scenario's).
        servo_rad : float
            Servo angle, with the linkage closed to match.
        thrust_n : float
            Initial thrust of every rotor (N), e.g. the hover thrust.
        """
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        sx, sy, sz = self.scenario.start_m
        pos = position_m or (sx, sy, sz + self.rest_height_m(servo_rad) + 1e-4)
        yaw = math.radians(self.scenario.start_yaw_deg if yaw_deg is None else yaw_deg)
        self._root_qpos[:3] = pos
        self._root_qpos[3:] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        state = gear_state(self.geometry, servo_rad)
        for name, q in self._joint_qpos.items():
            q[0] = getattr(state, name)
        self._servo_target = self._servo_setpoint = servo_rad
        self._servo_rate = 0.0
        self._legs_for = math.nan
        self._thrust_cmd = [thrust_n] * 4
        self._rising = [None] * 4
        d.act[:] = 0.0
        d.act[self._act_index(self._rotor_ids)] = thrust_n
        self._gust = [0.0, 0.0, 0.0]
        self._servo_ctrl_sent = math.nan
        self._apply_servo()
        mujoco.mj_forward(m, d)
        self.tof.reset()

    def _act_index(self, actuator_ids: NDArray) -> NDArray:
        return self.model.actuator_actadr[actuator_ids]

    # ------------------------------------------------------------------ inputs
    def set_rotor_thrusts(self, thrust_n: NDArray[np.float64] | Sequence[float]) -> None:
        """Command the four rotor thrusts (N), PX4 motor order; clipped to [0, max]."""
        t_max = self.max_thrust_n
        self._thrust_cmd = [min(max(float(t), 0.0), t_max) for t in thrust_n]

    def set_servo_target(self, servo_rad: float) -> None:
        """Servo target (rad), as on ``/joint_command``; clipped to the servo range."""
        if math.isfinite(servo_rad):
            self._servo_target = min(max(servo_rad, -self._servo_limit), self._servo_limit)

    # ------------------------------------------------------------------ stepping
    def _advance_servo(self, dt: float) -> None:
        """Constant-speed servo profile of the thesis's leg_position plugin."""
        err = self._servo_target - self._servo_setpoint
        if err == 0.0 and self._servo_rate == 0.0:  # at rest (most ticks): nothing moves
            return
        step = self.cfg.servo.speed_rad_s * dt
        move = max(-step, min(step, err))
        self._servo_setpoint += move
        self._servo_rate = move / dt

    def _apply_servo(self) -> None:
        s = self.cfg.servo
        # feed the ramp velocity forward so the servo's own damping does not make it lag
        ff = s.damping_nm_s_per_rad * self._servo_rate / s.position_gain_nm_per_rad
        ctrl = self._servo_setpoint + ff
        if ctrl != self._servo_ctrl_sent:  # one write into MuJoCo per change, not per tick
            self._servo_ctrl[0] = self._servo_ctrl_sent = ctrl
        if self._leg_ctrl is not None and self._servo_setpoint != self._legs_for:
            alpha, beta, *_ = forward_scalar(self.geometry, self._servo_setpoint)
            self._leg_ctrl[0][0] = alpha
            self._leg_ctrl[1][0] = beta
            self._legs_for = self._servo_setpoint

    def _apply_rotors(self) -> None:
        # the motor lag is first order with different time constants up and down (PX4's
        # gazebo motor model); switch the filter constant only when the direction changes
        act = self._act.tolist()
        cmd = self._thrust_cmd
        was = self._rising
        for k, (ctrl_id, act_id) in enumerate(self._rotor_slots):
            rising = cmd[k] > act[act_id]
            if rising is not was[k]:
                self.model.actuator_dynprm[ctrl_id, 0] = self._tau[rising]
                was[k] = rising
        self._rotor_ctrl[:] = cmd

    def _apply_wind(self, dt: float) -> None:
        w = self.scenario.wind
        if w.gust_sigma_mps > 0.0:
            decay = math.exp(-dt / w.gust_time_s)
            kick = w.gust_sigma_mps * math.sqrt(1.0 - decay * decay)
            n0, n1, n2 = self.rng.standard_normal(3).tolist()
            g0, g1, g2 = self._gust
            self._gust = [g0 * decay + kick * n0, g1 * decay + kick * n1, g2 * decay + kick * n2]
        vx, vy, vz = self._root_vel.tolist()
        mx, my, mz = w.mean_mps
        gx, gy, gz = self._gust
        rx, ry, rz = mx + gx - vx, my + gy - vy, mz + gz - vz
        c = self._drag_lin + self._drag_quad * math.sqrt(rx * rx + ry * ry + rz * rz)
        self._wind_force[:] = (c * rx, c * ry, c * rz)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps with the current commands held."""
        dt = n * self._timestep
        self._advance_servo(dt)
        self._apply_servo()
        self._apply_rotors()
        self._apply_wind(dt)
        if self.step_probe is None:
            mujoco.mj_step(self.model, self.data, nstep=n)
        else:  # the same n steps one at a time (mj_step's nstep loops alike), read after each
            for _ in range(n):
                mujoco.mj_step(self.model, self.data)
                self.step_probe(self)

    def step_raw(self, n: int) -> None:
        """``n`` bare ``mj_step`` calls with no command, servo, motor or wind update: the
        baseline a loop's speed is measured against (:mod:`qr01.campaign.throughput`), never
        part of a simulation."""
        mujoco.mj_step(self.model, self.data, nstep=n)

    def instability(self) -> str | None:
        """What MuJoCo found unstable so far (it then resets the state and the clock), or
        None: a NaN, infinite or huge position, velocity or acceleration."""
        for stat, what in self._instability:
            if stat.number:
                return f"NaN, Inf or huge {what} at degree of freedom {stat.lastinfo}"
        return None

    # ------------------------------------------------------------------ outputs
    @property
    def time_s(self) -> float:
        """Simulated time (s)."""
        return float(self.data.time)

    @property
    def timestep_s(self) -> float:
        """Physics step (s)."""
        return float(self.model.opt.timestep)

    def odometry(self) -> Odometry:
        """Pose, velocity and acceleration of the main body (copies)."""
        q = self._root_qpos
        return Odometry(
            time_s=self.time_s,
            position_m=q[:3].copy(),
            quat_wxyz=q[3:7].copy(),
            velocity_mps=self._root_qvel[:3].copy(),
            # a free joint's angular velocity is already in the body frame (MuJoCo convention)
            angular_velocity_radps=self._root_qvel[3:6].copy(),
            acceleration_mps2=self._root_qacc[:3].copy(),
        )

    def state_lists(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """Position, velocity (world ENU), quaternion (w, x, y, z) and body rates as lists:
        the allocation-free read for controllers in the stepping loop."""
        q, v = self._root_qpos.tolist(), self._root_qvel.tolist()
        return q[:3], v[:3], q[3:7], v[3:6]

    def read_tof(self) -> ToFFrame:
        """Cast the 64 zones now and return a frame shaped like the real driver's."""
        return self.tof.read(self.data)

    # ------------------------------------------------------------------ ports
    def command(self, servo_rad: float) -> None:
        """:class:`~qr01.ports.ServoSink`: the servo target (rad)."""
        self.set_servo_target(servo_rad)

    def vehicle_parts(self) -> list[dict[str, object]]:
        """The body box and the propeller discs as the model has them, for log markers:
        ``name``, ``shape`` ("box" or "cylinder"), ``pos`` (body FLU, m), ``size`` (full
        extents, m) and ``rgba``."""
        m = self.model
        body = m.geom("body")
        parts: list[dict[str, object]] = [
            {
                "name": "body",
                "shape": "box",
                "pos": body.pos.tolist(),
                "size": (2.0 * body.size).tolist(),
                "rgba": body.rgba.tolist(),
            }
        ]
        for i in range(1, 5):
            g = m.geom(f"prop{i}")
            r, h = float(g.size[0]), float(g.size[1])
            parts.append(
                {
                    "name": f"prop{i}",
                    "shape": "cylinder",
                    "pos": g.pos.tolist(),
                    "size": [2 * r, 2 * r, 2 * h],
                    "rgba": g.rgba.tolist(),
                }
            )
        return parts

    @property
    def servo_angle_rad(self) -> float:
        """Actual servo shaft angle (rad)."""
        return float(self._joint_qpos["servo"][0])

    @property
    def servo_setpoint_rad(self) -> float:
        """The servo's internal constant-speed setpoint (rad)."""
        return self._servo_setpoint

    @property
    def servo_target_rad(self) -> float:
        """Last commanded servo target (rad)."""
        return self._servo_target

    @property
    def leg_angles_rad(self) -> tuple[float, float]:
        """Actual (alpha, beta): outward rotation of the left and right legs (rad)."""
        return float(self._joint_qpos["leg_left"][0]), float(self._joint_qpos["leg_right"][0])

    @property
    def rotor_thrusts_n(self) -> NDArray[np.float64]:
        """Actual rotor thrusts after the motor lag (N), shape (4,)."""
        return self.data.act[self._act_index(self._rotor_ids)].copy()

    def linkage_violation_m(self) -> float:
        """Largest gap between a coupler end and its leg pin (m); 0 for the kinematic gear."""
        if self.gear != "linkage":
            return 0.0
        d = self.data
        return max(
            float(np.linalg.norm(d.site(f"coupler_{s}_end").xpos - d.site(f"leg_{s}_pin").xpos))
            for s in ("left", "right")
        )

    def contacts(self) -> Contacts:
        """Classify the current contacts between vehicle and world."""
        d = self.data
        if d.ncon == 0:
            return Contacts((None, None), (), ())
        pairs = d.contact.geom  # (ncon, 2) view
        pads: list[str | None] = [None, None]
        crash, struts = set(), set()
        for g1, g2 in pairs.tolist():
            for mine, other in ((g1, g2), (g2, g1)):
                kind = self._geom_kind[mine]
                if kind == "world" or self._geom_kind[other] != "world":
                    continue
                if kind == "pad_left":
                    pads[0] = self._geom_name[other]
                elif kind == "pad_right":
                    pads[1] = self._geom_name[other]
                elif kind == "strut":
                    struts.add(self._geom_name[mine])
                else:
                    crash.add(self._geom_name[mine])
        return Contacts((pads[0], pads[1]), tuple(sorted(crash)), tuple(sorted(struts)))

    def pad_positions_m(self) -> NDArray[np.float64]:
        """World positions of the two pad-axis centres, shape (2, 3)."""
        return np.stack([self.data.site("pad_left").xpos, self.data.site("pad_right").xpos])

    def tilt_deg(self) -> float:
        """Angle between body z and world z (deg)."""
        zz = float(self.data.xmat[self._base_id][8])
        return math.degrees(math.acos(max(-1.0, min(1.0, zz))))


def airframe_of(sim: Simulator) -> Airframe:
    """The controller's view of the simulated vehicle: composite mass and inertia about the
    vehicle's centre of mass (base frame), rotor arms measured from that centre."""
    m, d = sim.model, sim.data
    base = sim._base_id
    bodies = [b for b in range(m.nbody) if b == base or m.body_rootid[b] == base]
    masses = m.body_mass[bodies]
    com_w = (masses[:, None] * d.xipos[bodies]).sum(0) / masses.sum()
    rot_base = d.xmat[base].reshape(3, 3)
    inertia_w = np.zeros((3, 3))
    for b, mass in zip(bodies, masses, strict=True):
        r_b = d.ximat[b].reshape(3, 3)
        inertia_w += r_b @ np.diag(m.body_inertia[b]) @ r_b.T
        off = d.xipos[b] - com_w
        inertia_w += mass * (off @ off * np.eye(3) - np.outer(off, off))
    inertia_b = rot_base.T @ inertia_w @ rot_base
    com_b = rot_base.T @ (com_w - d.xpos[base])
    p = sim.cfg.propulsion
    rotors = np.array([r.position_body_m for r in p.rotors]) - com_b
    yaw = np.array([-p.moment_coeff_m if r.spin == "ccw" else p.moment_coeff_m for r in p.rotors])
    t_idle = p.thrust_coeff_n_per_rad2_s2 * p.min_motor_speed_rad_s**2
    return Airframe(float(masses.sum()), inertia_b, rotors, yaw, sim.max_thrust_n, t_idle)
