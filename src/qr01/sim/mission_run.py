"""Run the landing mission in simulation and judge every landing from the physics.

The loop runs the simulated PX4-like autopilot at ``autopilot.control_hz``, the ToF and the
leg controller at ``tof.rate_hz``, and the mission at 50 Hz, as separate nodes would. Whether
a landing succeeded is decided from MuJoCo's contacts, not from the controller's belief: both
pads on the target plane and no body or propeller contact during the attempt, then, with the
motors off for ``mission.rest_s``, a tilt below 5 deg and a slide below 2 cm.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np

from qr01.config import VehicleConfig
from qr01.control.autopilot import Autopilot
from qr01.control.flight import PositionSetpoint
from qr01.control.leg_controller import LegController, max_landing_slope_deg
from qr01.control.mission import Mission, Phase, Target
from qr01.ports import LegOutput
from qr01.sim.judge import PhysicsJudge
from qr01.sim.model import GearMode
from qr01.sim.simulator import Simulator, airframe_of
from qr01.sim.world import Scenario

MISSION_HZ = 25.0  # mission, judge and time series (PX4 wants set-points faster than 2 Hz)
PHASES = [p.value for p in Phase]


class RunObserver(Protocol):
    """Something that watches a run (video, snapshots, MCAP): every method is optional.

    ``on_start(sim, scenario)`` once; ``on_frame(t, frame, leg)`` after each ToF frame and
    leg-controller update; ``on_record(t, sim, odom, mission, leg)`` at the time-series rate
    (25 Hz); ``on_finish(result)`` once with the :class:`RunResult`. Observers must not change
    the simulation: a run with observers equals one without.
    """


def _notify(observers: Sequence[object], name: str, *args: Any) -> None:
    for ob in observers:
        fn = getattr(ob, name, None)
        if fn is not None:
            fn(*args)


class SimVehicle:
    """:class:`~qr01.control.mission.VehicleLink` over the simulated autopilot."""

    def __init__(self, autopilot: Autopilot):
        self.autopilot = autopilot

    def send_setpoint(self, sp: PositionSetpoint, time_s: float) -> None:
        self.autopilot.send_setpoint(sp, time_s)

    def set_offboard(self, time_s: float) -> bool:
        return self.autopilot.set_offboard(time_s)

    def arm(self) -> bool:
        return self.autopilot.arm()

    def disarm(self) -> bool:
        return self.autopilot.disarm()

    @property
    def armed(self) -> bool:
        return self.autopilot.armed

    @property
    def landed(self) -> bool:
        return self.autopilot.landed


@dataclass
class LandingOutcome:
    """One plane's result, as ``summary.json`` reports it."""

    slope_deg: float
    aspect_deg: float
    est_slope_deg: float | None
    est_aspect_deg: float | None
    attempted: bool
    landed: bool
    failure: str | None
    pads_in_contact: tuple[bool, bool]
    tilt_at_rest_deg: float | None
    touchdown_speed_mps: float | None
    slide_m: float | None
    descent_time_s: float | None
    correctly_refused: bool | None = None


@dataclass
class RunResult:
    """A whole mission run."""

    landings: list[LandingOutcome]
    sim_time_s: float
    wall_time_s: float
    series: dict[str, np.ndarray]
    gear: str
    seed: int
    time_split_s: dict[str, float]
    interrupted: bool = False

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    @property
    def success(self) -> bool:
        """Every attempted landing landed and every refusal was correct."""
        return all((o.landed if o.attempted else bool(o.correctly_refused)) for o in self.landings)

    def summary(self) -> dict[str, Any]:
        """The ``summary.json`` / ``--json`` object."""
        return {
            "landings": [asdict(o) for o in self.landings],
            "success": self.success,
            "gear": self.gear,
            "seed": self.seed,
            "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s,
            "real_time_factor": self.real_time_factor,
            "time_split_s": self.time_split_s,
            "interrupted": self.interrupted,
        }


class _Recorder:
    """Time series at the mission rate, as growing lists (columns)."""

    COLUMNS = (
        "t",
        "x",
        "y",
        "z",
        "vx",
        "vy",
        "vz",
        "yaw",
        "tilt_deg",
        "yaw_sp",
        "yaw_target",
        "servo_target",
        "servo_actual",
        "leg_left",
        "leg_right",
        "pad_distance_est",
        "est_slope_deg",
        "est_aspect_deg",
        "true_slope_deg",
        "true_aspect_deg",
        "n_valid",
        "phase",
        "target",
        "armed",
        "thrust_n",
    )

    def __init__(self) -> None:
        self.cols: dict[str, list[float]] = {c: [] for c in self.COLUMNS}

    def add(self, **values: float) -> None:
        for c in self.COLUMNS:
            self.cols[c].append(values.get(c, math.nan))

    def arrays(self) -> dict[str, np.ndarray]:
        return {c: np.asarray(v, dtype=float) for c, v in self.cols.items()}


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


def run_mission(
    cfg: VehicleConfig,
    scenario: Scenario,
    gear: GearMode | None = None,
    *,
    max_time_s: float | None = None,
    progress: Callable[[float, str, int], None] | None = None,
    observers: Sequence[object] = (),
) -> RunResult:
    """Fly the mission over every plane of ``scenario`` and judge each landing.

    Parameters
    ----------
    cfg : VehicleConfig
    scenario : Scenario
    gear : {"linkage", "kinematic"}, optional
    max_time_s : float, optional
        Simulated-time budget (default: generous, per plane).
    progress : callable, optional
        Called with (simulated time, phase name, plane number) at the mission rate.
    observers : sequence of RunObserver
        Notified at start, per frame, per record and at the end.

    An interrupt (Ctrl-C) ends the loop cleanly: the result holds what was flown, with
    ``interrupted`` set, so the caller can still write it.
    """
    sim = Simulator(cfg, scenario, gear)
    autopilot = Autopilot(cfg, airframe_of(sim))
    legs = LegController(cfg)
    targets = [Target(p.centre_m[0], p.centre_m[1], p.centre_m[2]) for p in scenario.planes]
    mission = Mission(cfg, targets, SimVehicle(autopilot))
    ctrl_dt = 1.0 / cfg.autopilot.control_hz
    nstep = max(1, round(ctrl_dt / sim.timestep_s))
    ctrl_dt = nstep * sim.timestep_s
    tof_every = max(1, round(1.0 / cfg.tof.rate_hz / ctrl_dt))
    mission_every = max(1, round(1.0 / MISSION_HZ / ctrl_dt))
    budget = max_time_s or 60.0 + 90.0 * len(targets)
    rec = _Recorder()
    judge = PhysicsJudge(scenario, min_rest_s=0.5 * cfg.mission.rest_s)
    split = {"physics": 0.0, "sensing": 0.0, "control": 0.0}
    wall0 = time.perf_counter()
    interrupted = False
    state = {"leg": None, "odom": sim.odometry(), "n_valid": 0}

    def tick(k: int) -> None:
        t = sim.time_s
        t0 = time.perf_counter()
        if k % tof_every == 0:
            frame = sim.read_tof()
            state["odom"] = sim.odometry()
            t1 = time.perf_counter()
            split["sensing"] += t1 - t0
            leg = legs.update(frame, state["odom"])
            state["leg"], state["n_valid"] = leg, leg.estimate.n_valid
            sim.set_servo_target(leg.servo_target_rad)
            if observers:
                _notify(observers, "on_frame", t, frame, leg)
            t0 = time.perf_counter()
            split["control"] += t0 - t1
        if k % mission_every == 0:
            odom = state["odom"] = sim.odometry()
            mission.update(t, odom, state["leg"], mission_every * ctrl_dt)
            judge.observe(sim, autopilot.armed)
            _record(rec, sim, odom, mission, state["leg"], autopilot, scenario, state["n_valid"])
            if observers:
                _notify(observers, "on_record", t, sim, odom, mission, state["leg"])
            if progress is not None:
                progress(t, mission.phase.value, min(mission.s.target_index + 1, len(targets)))
        p, v, q, w = sim.state_lists()
        sim.set_rotor_thrusts(autopilot.update(t, p, v, q, w))
        t1 = time.perf_counter()
        split["control"] += t1 - t0
        sim.step(nstep)
        split["physics"] += time.perf_counter() - t1

    _notify(observers, "on_start", sim, scenario)
    k = 0
    try:
        while not mission.done and sim.time_s < budget:
            tick(k)
            k += 1
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - wall0
    landings = [_outcome(cfg, scenario, mission, judge, i) for i in range(len(targets))]
    result = RunResult(
        landings, sim.time_s, wall, rec.arrays(), sim.gear, scenario.seed, split, interrupted
    )
    _notify(observers, "on_finish", result)
    return result


def _outcome(
    cfg: VehicleConfig, scenario: Scenario, mission: Mission, judge: PhysicsJudge, i: int
) -> LandingOutcome:
    """The physics verdict joined with what the mission did (refusal, estimates, timing)."""
    plane, a = scenario.planes[i], mission.s.attempts[i]
    v = judge.verdict(i)
    refused = a.outcome == "refused"
    if refused or a.outcome == "aborted" or not v.came_to_rest:
        failure = f"{a.outcome}: {a.reason}" if a.reason else (v.failure or a.outcome)
    else:
        failure = v.failure
    descent = (
        a.touchdown_s - a.descent_start_s
        if a.touchdown_s is not None and a.descent_start_s is not None
        else None
    )
    return LandingOutcome(
        slope_deg=plane.slope_deg,
        aspect_deg=plane.aspect_deg % 360.0,
        est_slope_deg=a.est_slope_deg,
        est_aspect_deg=a.est_aspect_deg,
        attempted=not refused,
        landed=v.landed and not refused,
        failure=failure,
        pads_in_contact=v.pads_in_contact,
        tilt_at_rest_deg=v.tilt_at_rest_deg,
        touchdown_speed_mps=v.touchdown_speed_mps,
        slide_m=v.slide_m,
        descent_time_s=descent,
        correctly_refused=(plane.slope_deg > max_landing_slope_deg(cfg)) if refused else None,
    )


def _record(
    rec: _Recorder,
    sim: Simulator,
    odom,
    mission: Mission,
    leg: LegOutput | None,
    autopilot: Autopilot,
    scenario: Scenario,
    n_valid: int,
) -> None:
    i = min(mission.s.target_index, len(scenario.planes) - 1)
    plane = scenario.planes[i]
    p, v = odom.position_m, odom.velocity_mps
    rec.add(
        t=sim.time_s,
        x=p[0],
        y=p[1],
        z=p[2],
        vx=v[0],
        vy=v[1],
        vz=v[2],
        yaw=odom.yaw_rad,
        tilt_deg=math.degrees(odom.tilt_rad),
        yaw_sp=_nan(mission.s.yaw_sp_rad),
        yaw_target=_nan(leg.yaw_target_rad if leg else None),
        servo_target=sim.servo_target_rad,
        servo_actual=sim.servo_angle_rad,
        leg_left=sim.leg_angles_rad[0],
        leg_right=sim.leg_angles_rad[1],
        pad_distance_est=_nan(leg.pad_distance_m if leg else None),
        est_slope_deg=_nan(leg.slope_deg if leg else None),
        est_aspect_deg=_nan(leg.aspect_deg if leg else None),
        true_slope_deg=plane.slope_deg,
        true_aspect_deg=plane.aspect_deg % 360.0,
        n_valid=n_valid,
        phase=PHASES.index(mission.phase.value),
        target=i,
        armed=float(autopilot.armed),
        thrust_n=float(sum(sim.rotor_thrusts_n)),
    )
