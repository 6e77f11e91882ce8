"""Physics-only judgement of landings: what MuJoCo says happened, not what the controller thinks.

A landing on plane j is a period with the motors disarmed and a pad on plane j (the "rest").
It succeeded if, at the end of the rest, both pads touch plane j, the tilt is below 5 deg and
the pads slid less than 2 cm during the rest, and no body or propeller geom touched anything
while the vehicle was over plane j. The judge needs only the simulator and the armed state, so
the same code judges ``qr01 simulate`` and the MAVLink server of ``qr01 sim serve``, where the
controller runs in another process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from qr01.sim.simulator import Simulator
from qr01.sim.world import Scenario

MAX_TILT_AT_REST_DEG = 5.0
MAX_SLIDE_M = 0.02


@dataclass
class _PlaneWatch:
    crash: set[str] = field(default_factory=set)
    first_contact_speed: float | None = None
    rest_start_t: float | None = None
    rest_end_t: float | None = None
    rest_start_pads: np.ndarray | None = None
    rest_end_pads: np.ndarray | None = None
    rest_pads_on: tuple[bool, bool] = (False, False)
    rest_tilt: float = math.nan


@dataclass(frozen=True)
class PhysicsVerdict:
    """What the physics says about one plane."""

    came_to_rest: bool
    landed: bool
    failure: str | None
    pads_in_contact: tuple[bool, bool]
    tilt_at_rest_deg: float | None
    touchdown_speed_mps: float | None
    slide_m: float | None
    rest_s: float | None


class PhysicsJudge:
    """Watch a simulation; call :meth:`observe` at a steady rate (e.g. 50 Hz).

    Parameters
    ----------
    scenario : Scenario
        Its planes are ``plane1``, ``plane2``, ... in the model.
    min_rest_s : float
        Shortest rest that counts as a landing (s).
    """

    def __init__(self, scenario: Scenario, min_rest_s: float = 0.0):
        self.scenario = scenario
        self.min_rest_s = min_rest_s
        self.watches = [_PlaneWatch() for _ in scenario.planes]
        self._names = [f"plane{i + 1}" for i in range(len(scenario.planes))]
        self._centres = np.array([p.centre_m[:2] for p in scenario.planes]).reshape(-1, 2)
        self._resting_on: int | None = None
        self._was_armed = False

    def _nearest_plane(self, sim: Simulator) -> int | None:
        if not len(self._centres):
            return None
        xy = sim.odometry().position_m[:2]
        return int(np.argmin(np.linalg.norm(self._centres - xy, axis=1)))

    def observe(self, sim: Simulator, armed: bool) -> None:
        """Record contacts, touchdowns and rests at this instant."""
        c = sim.contacts()
        near = self._nearest_plane(sim)
        if near is not None and c.body_or_prop:
            self.watches[near].crash.update(c.body_or_prop)
        for j, name in enumerate(self._names):
            w = self.watches[j]
            if w.first_contact_speed is None and name in c.pads:
                w.first_contact_speed = float(np.linalg.norm(sim.odometry().velocity_mps))
        if self._was_armed and not armed:
            on = [j for j, n in enumerate(self._names) if n in c.pads]
            if on:
                self._resting_on = on[0]
                w = self.watches[on[0]]
                w.rest_start_t, w.rest_start_pads = sim.time_s, sim.pad_positions_m().mean(0)
        if armed:
            self._resting_on = None
        elif self._resting_on is not None:
            w = self.watches[self._resting_on]
            name = self._names[self._resting_on]
            w.rest_end_t, w.rest_end_pads = sim.time_s, sim.pad_positions_m().mean(0)
            w.rest_pads_on = (c.pads[0] == name, c.pads[1] == name)
            w.rest_tilt = sim.tilt_deg()
        self._was_armed = armed

    def verdict(self, j: int) -> PhysicsVerdict:
        """The physics outcome for plane ``j`` (0-based)."""
        w = self.watches[j]
        if w.rest_start_t is None or w.rest_end_t is None:
            crash = sorted(w.crash)
            why = (
                ("body or propeller contact: " + ", ".join(crash))
                if crash
                else "never came to rest on the plane"
            )
            return PhysicsVerdict(
                False, False, why, (False, False), None, w.first_contact_speed, None, None
            )
        slide = float(np.linalg.norm(w.rest_end_pads - w.rest_start_pads))
        rest = w.rest_end_t - w.rest_start_t
        failures = []
        if not all(w.rest_pads_on):
            failures.append("pads not both on the target plane")
        if w.crash:
            failures.append("body or propeller contact: " + ", ".join(sorted(w.crash)))
        if not w.rest_tilt < MAX_TILT_AT_REST_DEG:
            failures.append(f"tilt at rest {w.rest_tilt:.1f} deg")
        if not slide < MAX_SLIDE_M:
            failures.append(f"slide {slide * 100:.1f} cm")
        if rest < self.min_rest_s:
            failures.append(f"rest {rest:.1f} s shorter than {self.min_rest_s:.1f} s")
        return PhysicsVerdict(
            True,
            not failures,
            "; ".join(failures) or None,
            w.rest_pads_on,
            w.rest_tilt,
            w.first_contact_speed,
            slide,
            rest,
        )
