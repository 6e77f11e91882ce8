"""Simulation speed: simulated seconds per wall second, against baselines measured in the same run.

    .venv/bin/python bench/bench_sim.py [--seconds 10] [--out docs/bench/sim.json]

Rows: raw ``mj_step`` of the same model (the engine's physical limit); hover and descent with
the PX4-like cascade and the ToF casting at 15 Hz, both gear fidelities, the cascade's inner
loops at 500 Hz and 250 Hz (position loop at 50 Hz); RotorPy (``pip install rotorpy``, the
``[bench]`` extra) hovering with its SE3 controller at the same 500 Hz physics rate. Single
process, one core.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import mujoco
import numpy as np
from rich.console import Console
from rich.table import Table

from qr01.config import load_config
from qr01.px4like.flight import FlightController, FlightGains, PositionSetpoint
from qr01.sim.model import build, hover_thrust_n
from qr01.sim.simulator import Simulator, airframe_of
from qr01.world import Plane, Scenario

PHYSICS_DT = 0.002


def raw_step_rtf(gear: str, seconds: float) -> float:
    """Real-time factor of bare mj_step from the hover keyframe (no Python in the loop).

    Gravity off and rotors idle: the vehicle floats where the keyframe put it, so this times
    the physics of flight (linkage closure included) without contacts or a runaway."""
    cfg = load_config()
    m = build(cfg, Scenario(planes=(Plane(20, 0, (0, 0, 0.3)),)), gear)  # type: ignore[arg-type]
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    m.opt.gravity[:] = 0.0
    d.ctrl[:] = 0.0
    d.act[:] = 0.0
    n = int(seconds / m.opt.timestep)
    t0 = time.perf_counter()
    mujoco.mj_step(m, d, nstep=n)
    return seconds / (time.perf_counter() - t0)


def flight_rtf(gear: str, control_hz: float, seconds: float, descend: bool) -> float:
    """RTF of the full loop: cascade, ToF at 15 Hz, physics at 500 Hz."""
    cfg = load_config()
    plane = Plane(20.0, 30.0, (0.0, 0.0, 0.3), (2.0, 2.0))
    sim = Simulator(cfg, Scenario(planes=(plane,), tof_noise=True), gear)  # type: ignore[arg-type]
    nstep = round(1.0 / control_hz / PHYSICS_DT)
    dt = nstep * PHYSICS_DT
    gains = FlightGains.from_config(cfg.flight)
    fc = FlightController(airframe_of(sim), gains, position_every=max(1, round(control_hz / 50)))
    sim.reset(position_m=(0.0, 0.0, 2.5), thrust_n=hover_thrust_n(sim.model))
    sp = PositionSetpoint(np.array([0.0, 0.0, 2.5]))
    tof_every = max(1, round(1.0 / cfg.tof.rate_hz / dt))
    n = int(seconds / dt)
    t0 = time.perf_counter()
    for k in range(n):
        if descend:  # 2.5 m down to 0.8 m at 0.2 m/s, ToF sees the plane throughout
            sp.position_m[2] = max(0.8, 2.5 - 0.2 * k * dt)
        p, v, q, w = sim.state_lists()
        sim.set_rotor_thrusts(fc.update(sp, p, v, q, w, dt))
        sim.step(nstep)
        if k % tof_every == 0:
            sim.read_tof()
    wall = time.perf_counter() - t0
    assert abs(sim.odometry().position_m[2] - sp.position_m[2]) < 0.3, "controller diverged"
    return seconds / wall


class SimplePD:
    """A small-angle hover PD (position -> tilt -> torque) on plain floats: the "simple
    controller" of the 100x target, cheap enough to show the simulator's own overhead."""

    def __init__(self, sim: Simulator, target: tuple[float, float, float]):
        air = airframe_of(sim)
        self.m, self.j = air.mass_kg, np.diag(air.inertia_kgm2).tolist()
        inv = np.linalg.inv(air.allocation())
        self.cols = [inv[:, k].tolist() for k in range(4)]
        self.target = target

    def update(self, p, v, q, w):
        g = 9.81
        ax = 1.5 * (self.target[0] - p[0]) - 2.0 * v[0]
        ay = 1.5 * (self.target[1] - p[1]) - 2.0 * v[1]
        f = self.m * (g + 4.0 * (self.target[2] - p[2]) - 3.0 * v[2])
        roll, pitch, yaw = 2.0 * q[1], 2.0 * q[2], 2.0 * q[3]
        tx = self.j[0] * (150.0 * (-ay / g - roll) - 25.0 * w[0])
        ty = self.j[1] * (150.0 * (ax / g - pitch) - 25.0 * w[1])
        tz = self.j[2] * (-16.0 * yaw - 8.0 * w[2])
        c0, c1, c2, c3 = self.cols
        return [c0[i] * f + c1[i] * tx + c2[i] * ty + c3[i] * tz for i in range(4)]


def simple_rtf(gear: str, seconds: float) -> float:
    """RTF of hover with ToF at 15 Hz and the simple PD at 500 Hz."""
    cfg = load_config()
    plane = Plane(20.0, 30.0, (0.0, 0.0, 0.3), (2.0, 2.0))
    sim = Simulator(cfg, Scenario(planes=(plane,), tof_noise=True), gear)  # type: ignore[arg-type]
    pd = SimplePD(sim, (0.0, 0.0, 2.5))
    sim.reset(position_m=(0.0, 0.0, 2.5), thrust_n=hover_thrust_n(sim.model))
    tof_every = round(1.0 / cfg.tof.rate_hz / PHYSICS_DT)
    n = int(seconds / PHYSICS_DT)
    t0 = time.perf_counter()
    for k in range(n):
        sim.set_rotor_thrusts(pd.update(*sim.state_lists()))
        sim.step()
        if k % tof_every == 0:
            sim.read_tof()
    wall = time.perf_counter() - t0
    assert abs(sim.odometry().position_m[2] - 2.5) < 0.2, "simple controller diverged"
    return seconds / wall


def rotorpy_rtf(seconds: float) -> float | None:
    """RotorPy Multirotor + SE3Control hovering at 500 Hz; None if RotorPy is missing."""
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.vehicles.crazyflie_params import quad_params
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError:
        return None
    vehicle = Multirotor(quad_params)
    ctrl = SE3Control(quad_params)
    state = vehicle.initial_state
    flat = {
        "x": np.zeros(3),
        "x_dot": np.zeros(3),
        "x_ddot": np.zeros(3),
        "x_dddot": np.zeros(3),
        "x_ddddot": np.zeros(3),
        "yaw": 0.0,
        "yaw_dot": 0.0,
        "yaw_ddot": 0.0,
    }
    n = int(seconds / PHYSICS_DT)
    t0 = time.perf_counter()
    for k in range(n):
        state = vehicle.step(state, ctrl.update(k * PHYSICS_DT, state, flat), PHYSICS_DT)
    return seconds / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per row")
    ap.add_argument("--out", type=Path, default=Path("docs/bench/sim.json"))
    args = ap.parse_args()
    s = args.seconds
    rows: list[tuple[str, float | None]] = []
    for gear in ("linkage", "kinematic"):
        rows.append((f"raw mj_step, {gear}", raw_step_rtf(gear, s)))
        rows.append((f"hover + ToF, {gear}, simple PD 500 Hz", simple_rtf(gear, s)))
        for hz in (500.0, 250.0):
            rows.append(
                (f"hover + ToF, {gear}, control {hz:.0f} Hz", flight_rtf(gear, hz, s, False))
            )
        rows.append((f"descent + ToF, {gear}, control 250 Hz", flight_rtf(gear, 250.0, s, True)))
    rotorpy = rotorpy_rtf(min(s, 5.0))
    rows.append(("RotorPy hover, SE3 control, 500 Hz", rotorpy))
    base = rotorpy or math.nan
    table = Table(title=f"simulated s per wall s ({platform.processor() or platform.machine()})")
    table.add_column("run")
    table.add_column("real-time factor", justify="right")
    table.add_column("x RotorPy", justify="right")
    for name, rtf in rows:
        table.add_row(
            name,
            "n/a" if rtf is None else f"{rtf:.1f}",
            "n/a" if rtf is None else f"{rtf / base:.1f}",
        )
    Console().print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"seconds_per_row": s, "rows": dict(rows)}, indent=2))


if __name__ == "__main__":
    main()
