"""Where a campaign trial's control tick spends its CPU time, part by part.

    nice .venv/bin/python bench/bench_tick_split.py [--trials 3] [--localization truth vision-model]

Runs campaign trials 0..N-1 (seed 0, slopes 0-25 deg, wind up to 2 m/s, ToF noise on, linkage
gear) in this process with each part of the loop wrapped in a ``time.process_time`` timer
(about 1 us per call added; cProfile instead adds a cost to every Python call and makes the
Python parts look 2-3x larger than they are). Parts nest: ``sim.step`` holds ``mj_step``,
``world.advance`` holds ``judge`` and ``sim.step``, ``poll_tof`` holds ``tof read``.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import time
import types
from collections.abc import Callable
from typing import Any

import mujoco

import qr01.control.node as node_mod
import qr01.px4like.autopilot as autopilot_mod
import qr01.sim.judge as judge_mod
import qr01.sim.navigation as nav_mod
import qr01.sim.run as run_mod
import qr01.sim.sim_world as world_mod
import qr01.sim.simulator as sim_mod
import qr01.sim.tof as tof_mod
from qr01.campaign.scenarios import CampaignParams, campaign_scenario, config_digest
from qr01.config import load_config

CPU: collections.Counter[str] = collections.Counter()
CALLS: collections.Counter[str] = collections.Counter()


def timed(f: Callable[..., Any], label: str) -> Callable[..., Any]:
    """``f`` adding its CPU seconds to ``CPU[label]`` and its calls to ``CALLS[label]``
    (process-time wrappers: cProfile inflated the Python parts 2-3x). Also bench_node's."""

    def g(*a: Any, **k: Any) -> Any:
        t0 = time.process_time()
        try:
            return f(*a, **k)
        finally:
            CPU[label] += time.process_time() - t0
            CALLS[label] += 1

    return g


def _instrument() -> None:
    for owner, name, label in (
        (node_mod.LandingNode, "step", "landing node"),
        (autopilot_mod.Autopilot, "update", "autopilot"),
        (world_mod.SimWorld, "advance", "world.advance"),
        (world_mod.SimWorld, "poll_tof", "poll_tof"),
        (sim_mod.Simulator, "step", "sim.step"),
        (judge_mod.PhysicsJudge, "observe_sim", "judge"),
        (tof_mod.ToFSimulator, "read", "tof read"),
        (nav_mod.Navigation, "step", "navigation"),
        (run_mod, "_on_tick", "series/_on_tick"),
    ):
        setattr(owner, name, timed(getattr(owner, name), label))
    # mj_step as the simulator calls it, without touching the mujoco module itself
    shim = types.SimpleNamespace(**{k: getattr(mujoco, k) for k in dir(mujoco)})
    shim.mj_step = timed(mujoco.mj_step, "mj_step")
    sim_mod.mujoco = shim  # type: ignore[assignment]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--localization", nargs="+", default=["truth", "vision-model"])
    args = ap.parse_args()
    cfg = load_config()
    _instrument()
    for loc in args.localization:
        CPU.clear()
        params = dataclasses.replace(
            CampaignParams(args.trials, 0, (0.0, 25.0), 2.0, True, "linkage", config_digest(cfg)),
            localization=loc,
        )
        total = sim_s = 0.0
        for i in range(args.trials):
            t0 = time.process_time()
            r = run_mod.run_mission(cfg, campaign_scenario(params, i), "linkage", localization=loc)
            total += time.process_time() - t0
            sim_s += r.sim_time_s
        ticks = sim_s * cfg.autopilot.control_hz
        us = 1e6 * total / ticks
        print(f"{loc}: {total:.2f} CPU s, {sim_s:.1f} s simulated, {us:.0f} us/tick")
        for label, s in CPU.most_common():
            print(f"  {label:18s} {100 * s / total:5.1f} %  {1e6 * s / ticks:6.1f} us/tick")


if __name__ == "__main__":
    main()
