"""Forces on the gear after every physics step of a simulated landing, from MuJoCo.

What is read (MuJoCo's own quantities, world frame, SI):

- servo torque at the output shaft: the servo actuator's force (``data.actuator_force``,
  clipped by MuJoCo at the stall torque) less what accelerates and damps the servo's own
  gearbox (armature and damping of the servo joint), with the step's own acceleration;
- pad contact forces: :func:`mujoco.mj_contactForce` of every contact between a leg (pad or
  strut) and the world, turned from the contact frame into the world frame;
- pivot reactions: the force the base exerts on each leg through its hinge, the force part of
  ``data.cfrc_int`` after :func:`mujoco.mj_rnePostConstraint` (which also fills
  ``cfrc_ext``: contacts and the coupler's connect constraint);
- coupler force: the connect constraint's force (``data.efc_force`` rows of the equality);
- bending moments: at the leg's root (the coupler pin) and at the pad's root (beside the
  strut) from the contact forces and points (:mod:`qr01.loads.structure`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from qr01.ports import MissionRecord
from qr01.sim.sim_world import SimObserver
from qr01.sim.simulator import Simulator

SIDES = ("left", "right")
_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)
_EQUALITY = mujoco.mjtConstraint.mjCNSTR_EQUALITY


@dataclass
class StepLoads:
    """Per-step series of one run (lists of floats; index = physics step)."""

    t_s: list[float] = field(default_factory=list)
    servo_nm: list[float] = field(default_factory=list)
    pad_force: list[list[NDArray[np.float64]]] = field(default_factory=lambda: [[], []])
    pivot_n: list[list[float]] = field(default_factory=lambda: [[], []])
    coupler_n: list[list[float]] = field(default_factory=lambda: [[], []])
    root_moment_nm: list[list[float]] = field(default_factory=lambda: [[], []])
    root_axial_n: list[list[float]] = field(default_factory=lambda: [[], []])
    pad_moment_nm: list[list[float]] = field(default_factory=lambda: [[], []])
    phase: list[str] = field(default_factory=list)
    target: list[int] = field(default_factory=list)


class LoadProbe(SimObserver):
    """Reads the gear's loads after every physics step (``Simulator.step_probe``).

    Also a :class:`~qr01.sim.sim_world.SimObserver`: ``on_simulator`` attaches it to the run's
    simulator, ``on_record`` keeps the mission's phase and target for the steps that follow.
    """

    def __init__(self) -> None:
        self.steps = StepLoads()
        self._phase, self._target = "stream", 0
        self._sim: Simulator | None = None

    # ------------------------------------------------------------------ observer
    def on_simulator(self, sim: Simulator) -> None:
        self.attach(sim)

    def on_record(self, rec: MissionRecord) -> None:
        self._phase, self._target = rec.status.phase, rec.status.target_index

    # ------------------------------------------------------------------ probe
    def attach(self, sim: Simulator) -> None:
        """Bind the model's names once and read after every step of ``sim``."""
        m = sim.model
        self._sim = sim
        self._leg_bodies = [m.body(f"leg_{s}").id for s in SIDES]
        self._geom_leg = np.full(m.ngeom, -1)
        self._is_pad = np.zeros(m.ngeom, bool)
        for k, s in enumerate(SIDES):
            for kind in ("pad", "strut"):
                gid = m.geom(f"{kind}_{s}").id
                self._geom_leg[gid] = k
                self._is_pad[gid] = kind == "pad"
        self._world = m.geom_contype == 1
        self._eq = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"close_{s}") for s in SIDES]
        self._servo = m.actuator("servo").id
        self._servo_dof = int(m.joint("servo").dofadr[0])
        self._servo_omega = float(sim.data.qvel[self._servo_dof])
        self._dt = float(m.opt.timestep)
        self._armature = float(m.dof_armature[self._servo_dof])
        self._damping = float(m.dof_damping[self._servo_dof])
        self._pin_site = [m.site(f"leg_{s}_pin").id for s in SIDES]
        self._pad_site = [m.site(f"pad_{s}").id for s in SIDES]
        self._f6 = np.zeros(6)
        sim.step_probe = self.read

    def read(self, sim: Simulator) -> None:
        """One step's loads."""
        m, d = sim.model, sim.data
        st = self.steps
        st.t_s.append(float(d.time))
        st.servo_nm.append(self._shaft_torque(d))
        st.phase.append(self._phase)
        st.target.append(self._target)
        for k in range(2):
            st.coupler_n[k].append(self._coupler_force(d, self._eq[k]))
        ncon = d.ncon
        legs = np.full(ncon, -1)
        if ncon:
            g = d.contact.geom[:ncon]
            leg1, leg2 = self._geom_leg[g[:, 0]], self._geom_leg[g[:, 1]]
            legs = np.where((leg1 >= 0) & self._world[g[:, 1]], leg1, -1)
            legs = np.where((leg2 >= 0) & self._world[g[:, 0]], leg2, legs)
        if not np.any(legs >= 0):
            # in the air: no contact, and the hinges carry only the legs' own inertia
            mujoco.mj_rnePostConstraint(m, d)
            for k in range(2):
                st.pad_force[k].append(_ZERO3)
                for series in (st.root_moment_nm, st.root_axial_n, st.pad_moment_nm):
                    series[k].append(0.0)
                st.pivot_n[k].append(float(np.linalg.norm(d.cfrc_int[self._leg_bodies[k], 3:])))
            return
        mujoco.mj_rnePostConstraint(m, d)
        idx = np.flatnonzero(legs >= 0)
        forces = np.empty((idx.size, 3))
        for j, i in enumerate(idx):
            mujoco.mj_contactForce(m, d, int(i), self._f6)
            forces[j] = self._f6[:3] @ d.contact.frame[i].reshape(3, 3)
        g = d.contact.geom[idx]
        # mj_contactForce gives the force on geom2; the leg is geom1 or geom2
        leg_is_first = self._geom_leg[g[:, 0]] >= 0
        forces[leg_is_first] *= -1.0
        mine = np.where(leg_is_first, g[:, 0], g[:, 1])
        pos = d.contact.pos[idx]
        for k in range(2):
            on = legs[idx] == k
            pin, pad = d.site_xpos[self._pin_site[k]], d.site_xpos[self._pad_site[k]]
            axis = (pad - pin) / np.linalg.norm(pad - pin)
            f = forces[on]
            total = f.sum(0)
            st.pad_force[k].append(total)
            root = _cross(pos[on] - pin, f).sum(0)
            st.root_moment_nm[k].append(float(np.linalg.norm(_across(root, axis))))
            # compression of the strut: the contact force along the leg, toward the pivot
            st.root_axial_n[k].append(max(0.0, -float(total @ axis)))
            pad_axis = d.xmat[self._leg_bodies[k]].reshape(3, 3)[:, 0]  # pads along leg x
            onpad = on & self._is_pad[mine]
            off = pos[onpad] - pad
            mom = _cross(off, forces[onpad])
            side = off @ pad_axis > 0.0
            st.pad_moment_nm[k].append(
                max(float(np.linalg.norm(_across(mom[w].sum(0), pad_axis))) for w in (side, ~side))
            )
            st.pivot_n[k].append(float(np.linalg.norm(d.cfrc_int[self._leg_bodies[k], 3:])))

    def _shaft_torque(self, d: mujoco.MjData) -> float:
        """Torque at the servo's output shaft (N m): the actuator's force less what
        accelerates and damps the servo's own gearbox (``servo.armature_kgm2`` and
        ``servo.damping_nm_s_per_rad`` are inside the servo, as a stall torque is measured at
        the shaft)."""
        dof = self._servo_dof
        # the step's own acceleration: with MuJoCo's implicit damping, (M + hD) dv = h f, so
        # M dv/h = f - D v_new; d.qacc is the explicit acceleration and would not balance
        omega = float(d.qvel[dof])
        accel = (omega - self._servo_omega) / self._dt
        self._servo_omega = omega
        return float(d.actuator_force[self._servo] - self._armature * accel - self._damping * omega)

    @staticmethod
    def _coupler_force(d: mujoco.MjData, eq_id: int) -> float:
        """Magnitude of a connect constraint's force (N): its three efc rows."""
        if eq_id < 0:
            return 0.0
        n = d.nefc
        rows = (d.efc_type[:n] == _EQUALITY) & (d.efc_id[:n] == eq_id)
        return float(math.sqrt(float(np.sum(d.efc_force[:n][rows] ** 2))))


def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise a x b of (k, 3) arrays (np.cross is slow on small arrays)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _across(moment: NDArray[np.float64], axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """The bending part of a moment about a bar with unit ``axis`` (torsion removed)."""
    return moment - (moment @ axis) * axis
