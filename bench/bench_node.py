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


def _fly(cfg: VehicleConfig, scenarios: list[Any]) -> None:
    for sc in scenarios:
        run_mod.run_mission(cfg, sc, "linkage", localization="truth")


def per_call(cfg: VehicleConfig, scenarios: list[Any]) -> list[tuple[Any, Any, Any, Any]]:
    """Pass 1; returns the recorded (frame, odom, leg output) of every frame."""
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
        _fly(cfg, scenarios)
    finally:
        for u in undo:
            u()
    for k, what in ((True, "with a frame"), (False, "without (mission)")):
        print(f"  step {what:18s} {n[k]:6d} calls  {1e6 * cpu[k] / max(n[k], 1):7.1f} us/call")
    return frames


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


def replay(cfg: VehicleConfig, frames: list[tuple[Any, Any, Any, Any]], repeats: int) -> None:
    """Pass 3."""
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg = load_config()
    scenarios = _trials(cfg, args.trials)
    print(f"truth, campaign trials 0..{args.trials - 1}")
    print("1. per call (LandingNode.step timed)")
    frames = per_call(cfg, scenarios)
    print("2. split (parts nest; each wrapper adds ~1 us per call)")
    split(cfg, scenarios)
    print("3. replay of the recorded frames")
    replay(cfg, frames, args.repeats)


if __name__ == "__main__":
    main()
