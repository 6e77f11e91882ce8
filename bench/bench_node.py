"""CPU time of one LandingNode.step call, with and without a ToF frame, and where it goes.

    nice .venv/bin/python bench/bench_node.py [--trials 2] [--repeats 5]

Three passes over campaign trials 0..N-1 (seed 0, slopes 0-25 deg, wind up to 2 m/s, ToF
noise on, linkage gear, truth localization), all timed with ``time.process_time`` (CPU time:
on a shared machine wall time is mostly the neighbours' load):

1. **per call**: only ``LandingNode.step`` is wrapped; the mean CPU time of a call that
   carries a frame (leg controller, and the mission when its tick falls on the same step) and
   of one without (mission only).
2. **split**: each part of the node wrapped (parts nest, each adds about 1 us per call);
   shares of the node's time and us per call of the part.
3. **replay**: the recorded (frame, odometry) pairs through a fresh ``LegController`` in a
   tight loop, no wrappers, best of ``--repeats``: the leg controller's own cost per frame.
   The outputs are compared with the in-flight ones, so the replay checks determinism too.
4. **bound**: the largest fraction of the physics limit (:mod:`qr01.campaign.throughput`) any
   loop flying this node could reach if everything else in it (autopilot, estimator,
   sensors, judge, series) cost nothing: raw ``mj_step``'s CPU seconds per simulated second
   over those plus the node's, with the node as it costs in flight (pass 1) and warm (pass 3's
   leg controller plus pass 1's mission calls). Issue 23 asks for 0.5.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from bench_tick_split import CALLS, CPU, timed  # the one CPU-time wrapper (run from bench/)

import qr01.control.leg_controller as leg_mod
import qr01.control.mission as mission_mod
import qr01.control.node as node_mod
import qr01.perception.estimate as est_mod
import qr01.perception.plane as plane_mod
import qr01.sim.run as run_mod
from qr01.campaign.scenarios import CampaignParams, campaign_scenario, config_digest
from qr01.campaign.throughput import raw_real_time_factor
from qr01.config import VehicleConfig, load_config


def _patch(owner: Any, name: str, wrapper: Callable[..., Any]) -> Callable[[], None]:
    old = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)
    setattr(owner, name, wrapper)
    return lambda: setattr(owner, name, old)


def _trials(cfg: VehicleConfig, n: int) -> list[Any]:
    params = CampaignParams(n, 0, (0.0, 25.0), 2.0, True, "linkage", config_digest(cfg))
    return [
        campaign_scenario(dataclasses.replace(params, localization="truth"), i) for i in range(n)
    ]


def _fly(cfg: VehicleConfig, scenarios: list[Any]) -> float:
    """Fly the scenarios; their simulated seconds."""
    return sum(
        run_mod.run_mission(cfg, sc, "linkage", localization="truth").sim_time_s for sc in scenarios
    )


@dataclasses.dataclass
class InFlight:
    """Pass 1's record: every frame's (controller, frame, odom, leg output), the node's CPU
    seconds in calls with and without a frame, and the simulated seconds flown."""

    frames: list[tuple[Any, Any, Any, Any]]
    cpu_frame_s: float
    cpu_mission_s: float
    sim_s: float


def per_call(cfg: VehicleConfig, scenarios: list[Any]) -> InFlight:
    """Pass 1."""
    step = node_mod.LandingNode.step
    update = leg_mod.LegController.update
    frames: list[tuple[Any, Any, Any, Any]] = []

    def record(self: Any, frame: Any, odom: Any) -> Any:
        out = update(self, frame, odom)
        frames.append((self, frame, odom, out))
        return out

    cpu = {True: 0.0, False: 0.0}
    n = {True: 0, False: 0}

    def g(self: Any, time_s: float, odom: Any, frame: Any = None) -> Any:
        t0 = time.process_time()
        out = step(self, time_s, odom, frame)
        dt = time.process_time() - t0
        cpu[frame is not None] += dt
        n[frame is not None] += 1
        return out

    undo = [
        _patch(node_mod.LandingNode, "step", g),
        _patch(leg_mod.LegController, "update", record),
    ]
    try:
        sim_s = _fly(cfg, scenarios)
    finally:
        for u in undo:
            u()
    for k, what in ((True, "with a frame"), (False, "without (mission)")):
        print(f"  step {what:18s} {n[k]:6d} calls  {1e6 * cpu[k] / max(n[k], 1):7.1f} us/call")
    return InFlight(frames, cpu[True], cpu[False], sim_s)


_PARTS = (
    (node_mod.LandingNode, "step", "node.step"),
    (leg_mod.LegController, "update", "leg.update"),
    (leg_mod, "estimate_plane", "  estimate_plane"),
    (est_mod, "zone_points_body", "    zone_points_body"),
    (est_mod, "zone_validity", "    zone_validity"),
    (est_mod, "up_in_body", "    up_in_body"),
    (est_mod, "fit_points", "    fit_points"),
    (plane_mod, "_robust", "      _robust"),
    (plane_mod, "_lmeds", "        _lmeds (LMedS)"),
    (plane_mod, "_eig", "        _eig (LS refit)"),
    (plane_mod, "_svd", "        _svd"),
    (plane_mod, "_finalise", "      _finalise"),
    (leg_mod, "pad_distance", "  pad_distance"),
    (leg_mod.LegController, "_servo_for", "  _servo_for (IK)"),
    (mission_mod.Mission, "update", "mission.update"),
    (mission_mod.Mission, "_send", "  mission._send"),
)


def split(cfg: VehicleConfig, scenarios: list[Any]) -> None:
    """Pass 2."""
    CPU.clear()
    CALLS.clear()
    undo = [_patch(o, name, timed(getattr(o, name), label)) for o, name, label in _PARTS]
    try:
        _fly(cfg, scenarios)
    finally:
        for u in reversed(undo):
            u()
    total = CPU["node.step"]
    for _, _, label in _PARTS:
        if CALLS[label]:
            share = 100 * CPU[label] / total
            us = 1e6 * CPU[label] / CALLS[label]
            print(f"  {label:26s} {share:5.1f} %  {CALLS[label]:6d} calls  {us:6.1f} us/call")


def replay(cfg: VehicleConfig, frames: list[tuple[Any, Any, Any, Any]], repeats: int) -> float:
    """Pass 3; the best pass's CPU seconds."""
    best = float("inf")
    for _ in range(repeats):
        owner, legs, outs = None, leg_mod.LegController(cfg), []
        t0 = time.process_time()
        for who, frame, odom, _ in frames:
            if who is not owner:  # the next trial's controller
                owner, legs = who, leg_mod.LegController(cfg)
            outs.append(legs.update(frame, odom))
        best = min(best, time.process_time() - t0)
    same = all(
        a.servo_target_rad == b.servo_target_rad
        and a.pad_distance_m == b.pad_distance_m
        and a.status == b.status
        and np.array_equal(a.estimate.normal, b.estimate.normal, equal_nan=True)
        for a, (_, _, _, b) in zip(outs, frames, strict=True)
    )
    print(
        f"  LegController.update     {1e6 * best / len(frames):6.1f} us/frame (best of "
        f"{repeats}), outputs equal to the flight's: {same}"
    )
    return best


def bound(cfg: VehicleConfig, flight: InFlight, warm_leg_s: float) -> None:
    """Pass 4."""
    params = CampaignParams(1, 0, (0.0, 25.0), 2.0, True, "linkage", config_digest(cfg))
    raw_rtf = raw_real_time_factor(cfg, params, clock=time.process_time)
    physics = flight.sim_s / raw_rtf  # CPU s of mj_step alone for the same flight
    for what, node in (
        ("in flight", flight.cpu_frame_s + flight.cpu_mission_s),
        ("warm", warm_leg_s + flight.cpu_mission_s),
    ):
        print(
            f"  node {what:9s} {1e3 * node / flight.sim_s:6.2f} ms per simulated s against raw "
            f"mj_step's {1e3 * physics / flight.sim_s:5.2f} ({raw_rtf:.0f}x real time): at most "
            f"{100 * physics / (physics + node):4.1f} % of the physics limit"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg = load_config()
    scenarios = _trials(cfg, args.trials)
    print(f"truth, campaign trials 0..{args.trials - 1}")
    print("1. per call (LandingNode.step timed)")
    flight = per_call(cfg, scenarios)
    print("2. split (parts nest; each wrapper adds ~1 us per call)")
    split(cfg, scenarios)
    print("3. replay of the recorded frames")
    warm = replay(cfg, flight.frames, args.repeats)
    print("4. bound: the physics-limit fraction of a loop that were mj_step and this node only")
    bound(cfg, flight, warm)


if __name__ == "__main__":
    main()
