"""Physics-only judgement of landings: what MuJoCo says happened, not what the controller thinks.

The rule (both pads on the target plane, tilt and slide limits, no body or propeller contact)
is :class:`qr01.log.summary.LandingJudge`'s; this module feeds it MuJoCo's contacts. It needs
only the simulator and the armed state, so the same code judges ``qr01 simulate`` and
``qr01 sim serve``, where the mission runs in another process.
"""

from __future__ import annotations

from qr01.config import VehicleConfig
from qr01.log.summary import LandingJudge, Verdict
from qr01.ports import Odometry
from qr01.sim.simulator import Simulator
from qr01.world import Scenario

__all__ = ["PhysicsJudge", "Verdict"]


class PhysicsJudge(LandingJudge):
    """Watch a simulation; call :meth:`observe_sim` at a steady rate (the mission's).

    Parameters
    ----------
    cfg : VehicleConfig
    scenario : Scenario
        Its planes are ``plane1``, ``plane2``, ... in the model.
    """

    def __init__(self, cfg: VehicleConfig, scenario: Scenario):
        super().__init__(cfg, [p.centre_m for p in scenario.planes])
        self.scenario = scenario

    def observe_sim(self, sim: Simulator, armed: bool, odom: Odometry | None = None) -> None:
        """Record contacts, touchdowns and rests at this instant (``odom``: the simulator's
        odometry now, if the caller has it)."""
        c = sim.contacts()
        odom = odom or sim.odometry()
        speed = float((odom.velocity_mps @ odom.velocity_mps) ** 0.5)
        self.observe(
            sim.time_s,
            armed,
            odom.position_m,
            speed,
            c.pads,
            lambda: (sim.pad_positions_m().mean(0), sim.tilt_deg()),
            c.body_or_prop,
        )
