"""``qr01 view``: MuJoCo's interactive viewer following a live mission run (needs a display)."""

from __future__ import annotations

import argparse

import numpy as np

from qr01.cli.common import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    dump_json,
    error,
    results_table,
)
from qr01.config import VehicleConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``qr01 view``."""
    from qr01.cli.simulate import add_scenario_arguments

    add_scenario_arguments(parser)
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="simulated seconds per wall second (default 1: real time)",
    )
    parser.add_argument(
        "--keep-open",
        action="store_true",
        help="keep the window open after the mission until it is closed",
    )


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 view``: exit 0 if every landing went right, 1 if not, 2 without a display or on
    bad input, 130 if the window was closed or the run interrupted."""
    from rich.console import Console

    from qr01.cli.simulate import scenario_from_args
    from qr01.sim.run import run_mission, sim_time_budget_s
    from qr01.sim.view import ViewerError, ViewerFollower, display_available
    from qr01.world import ScenarioError

    if not display_available():
        return error(
            "qr01 view needs a display, and neither DISPLAY nor "
            "WAYLAND_DISPLAY is set. On a headless machine record a video instead "
            "(qr01 simulate --video) or run the viewer under xvfb-run."
        )
    if not np.isfinite(args.speed) or args.speed <= 0:
        return error(f"--speed must be > 0, got {args.speed}")
    try:
        scenario = scenario_from_args(args)
    except ScenarioError as err:
        return error(str(err))
    follower = ViewerFollower(cfg, args.speed, args.keep_open)
    budget = sim_time_budget_s(len(scenario.planes))
    try:
        result = run_mission(cfg, scenario, args.gear, max_time_s=budget, observers=[follower])
    except ViewerError as err:
        return error(str(err))
    if args.json:
        dump_json(result.summary())
    else:
        Console().print(results_table(result))
    if result.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if result.success else EXIT_FAILED
