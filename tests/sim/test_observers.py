"""The observer contract (issue 22): hooks are checked when a class is made, the port carries
no simulator, and a SimObserver gets it before the start, in the in-process loop."""

from __future__ import annotations

import pytest

from qr01.ports import RunInfo, RunObserver, notify
from qr01.sim.run import run_mission
from qr01.sim.sim_world import SimObserver
from qr01.world import Scenario, parse_planes


def test_a_misspelt_hook_is_refused_when_the_class_is_made():
    with pytest.raises(TypeError, match="on_recrod: not a RunObserver hook"):

        class _Typo(RunObserver):
            def on_recrod(self, *args):  # pragma: no cover - never called: that is the bug
                pass

    with pytest.raises(TypeError, match="on_simulatr: not a SimObserver hook"):

        class _SimTypo(SimObserver):
            def on_simulatr(self, sim):  # pragma: no cover
                pass

    with pytest.raises(TypeError, match="on_simulator: not a RunObserver hook"):

        class _WrongBase(RunObserver):  # the simulator hook needs the sim-side base
            def on_simulator(self, sim):  # pragma: no cover
                pass


def test_a_non_observer_is_refused_by_notify():
    class Duck:
        def on_start(self, info):  # pragma: no cover
            pass

    with pytest.raises(TypeError, match=r"Duck is not a qr01\.ports\.RunObserver"):
        notify([Duck()], "on_start", None)  # type: ignore[list-item]


def test_the_sim_observer_gets_the_simulator_first_and_the_port_none(cfg):
    seen: list[str] = []

    class Watch(SimObserver):
        def on_simulator(self, sim):
            seen.append(f"sim {sim.gear}")

        def on_start(self, info):
            assert isinstance(info, RunInfo) and not hasattr(info, "sim")
            seen.append("start")

        def on_finish(self, result):
            seen.append("finish")

    run_mission(cfg, Scenario(planes=parse_planes("10:200")), "kinematic", observers=[Watch()])
    assert seen == ["sim kinematic", "start", "finish"]
