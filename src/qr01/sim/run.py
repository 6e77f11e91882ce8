"""The in-process loop: MuJoCo, the PX4-like autopilot and the landing node, judged by physics.

The loop holds no landing logic: the :class:`~qr01.control.node.LandingNode` does, as it does
on the Pi. Per control tick (``autopilot.control_hz``) it polls the simulated ToF (which
samples at ``tof.rate_hz``), steps the node when a frame came in or a mission tick
(``mission.rate_hz``) is due, runs the autopilot and steps the physics. At each mission tick
the physics judge and the observers see the state. Whether a landing succeeded is decided from
MuJoCo's contacts (:mod:`qr01.sim.judge`), not from the controller's belief.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from qr01.config import VehicleConfig
from qr01.control.autopilot import Autopilot, Mode
from qr01.control.mission import targets_at
from qr01.control.node import LandingNode
from qr01.log.series import PHASES, SeriesRecorder
from qr01.log.summary import LandingOutcome, RunResult
from qr01.ports import Odometry, PositionSetpoint, RunInfo, notify
from qr01.sim.judge import PhysicsJudge
from qr01.sim.model import GearMode
from qr01.sim.simulator import Simulator, airframe_of
from qr01.world import Scenario

__all__ = ["PHASES", "LandingOutcome", "RunInfo", "RunResult", "SimVehicle", "run_mission"]


class SimVehicle:
    """:class:`~qr01.ports.VehicleLink` over the in-process autopilot."""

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
    def offboard(self) -> bool:
        return self.autopilot.mode == Mode.OFFBOARD

    @property
    def mode(self) -> str:
        return self.autopilot.mode.value

    @property
    def landed(self) -> bool:
        return self.autopilot.landed

    @property
    def refusal(self) -> str | None:
        rejected = self.autopilot.events.rejected
        return rejected[-1] if rejected else None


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
    targets = targets_at(scenario.planes)
    node = LandingNode(cfg, targets, SimVehicle(autopilot), sim, scenario.start_m)
    nstep = sim.control_steps
    budget = max_time_s or 60.0 + 90.0 * len(targets)
    series = SeriesRecorder()
    judge = PhysicsJudge(cfg, scenario)
    split = {"physics": 0.0, "sensing": 0.0, "control": 0.0}
    info = RunInfo(sim.time_s, sim.gear, scenario.seed, scenario.planes, sim.vehicle_parts(), sim)
    notify(observers, "on_start", info)
    wall0 = time.perf_counter()
    interrupted = False
    try:
        while not node.done and sim.time_s < budget:
            t = sim.time_s
            t0 = time.perf_counter()
            frame = sim.poll()
            t1 = time.perf_counter()
            split["sensing"] += t1 - t0
            if frame is not None or node.mission_due(t):
                odom = sim.odometry()
                out = node.step(t, odom, frame)
                if frame is not None and observers:
                    notify(observers, "on_frame", t, frame, out.leg)
                if out.mission_ticked:
                    _on_tick(t, odom, sim, node, judge, series, autopilot, scenario, observers)
                    if progress is not None:
                        plane = min(node.mission.s.target_index + 1, len(targets))
                        progress(t, out.phase.value, plane)
            p, v, q, w = sim.state_lists()
            sim.set_rotor_thrusts(autopilot.update(t, p, v, q, w))
            t0 = time.perf_counter()
            split["control"] += t0 - t1
            sim.step(nstep)
            split["physics"] += time.perf_counter() - t0
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - wall0
    landings = judge.outcomes(cfg, scenario.planes, node.mission.s.attempts)
    result = RunResult(
        landings, sim.time_s, wall, series.arrays(), sim.gear, scenario.seed, split, interrupted
    )
    notify(observers, "on_finish", result)
    return result


def _on_tick(
    t: float,
    odom: Odometry,
    sim: Simulator,
    node: LandingNode,
    judge: PhysicsJudge,
    series: SeriesRecorder,
    autopilot: Autopilot,
    scenario: Scenario,
    observers: Sequence[object],
) -> None:
    """Judge and record at a mission tick."""
    judge.observe_sim(sim, autopilot.armed, odom)
    i = min(node.mission.s.target_index, len(scenario.planes) - 1)
    plane = scenario.planes[i]
    extra = sim.truth()
    extra.update(
        armed=float(autopilot.armed),
        true_slope_deg=plane.slope_deg,
        true_aspect_deg=plane.aspect_deg % 360.0,
    )
    series.on_record(t, odom, node, node.leg, extra)
    if observers:
        notify(observers, "on_record", t, odom, node, node.leg, extra)
