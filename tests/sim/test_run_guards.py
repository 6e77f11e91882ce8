"""The in-process loop never hangs (hardening issue, defect 9): unstable physics and a run
that takes too long end as ``aborted``, with the reason, instead of running for ever."""

from __future__ import annotations

import math

from qr01.config import override
from qr01.sim.run import run_mission
from qr01.sim.sim_world import SimObserver
from qr01.world import Scenario, parse_planes


class _Kick(SimObserver):
    """An observer that makes the free joint's velocity absurd once, at the start: MuJoCo
    then resets the state (and its clock), which before left the loop running for ever."""

    def on_simulator(self, sim):
        sim.data.qvel[:6] = 1e12  # beyond MuJoCo's mjMAXVAL (1e10)


def test_unstable_physics_ends_the_run_with_the_reason(cfg):
    sc = Scenario(planes=parse_planes("10:200"))
    result = run_mission(cfg, sc, "kinematic", observers=[_Kick()])
    assert result.aborted is not None and "physics unstable" in result.aborted
    assert "velocity" in result.aborted or "acceleration" in result.aborted
    assert not result.success and result.sim_time_s < 0.1


def test_the_wall_clock_limit_ends_a_long_run(cfg):
    slow = override(cfg, sim={"max_wall_s": 0.3})
    result = run_mission(slow, Scenario(planes=parse_planes("10:200")), "kinematic")
    assert result.aborted is not None and "sim.max_wall_s = 0.3 s" in result.aborted
    assert 0.3 <= result.wall_time_s < 3.0 and math.isfinite(result.sim_time_s)


def test_a_normal_run_is_not_aborted(cfg):
    result = run_mission(cfg, Scenario(planes=parse_planes("10:200")), "kinematic")
    assert result.aborted is None and result.success
