"""``qr01 simulate``: the landing mission in simulation, headless, with a run folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from qr01.cli.common import (
    add_gear_flag,
    add_planes_flags,
    check_finite,
    console,
    error,
    finish_run,
    folder,
    planes_from_args,
)
from qr01.config import VehicleConfig
from qr01.log.run_folder import RunFolderError, default_run_folder, prepare_run_folder
from qr01.ports import RunObserver, signals_deferred
from qr01.world import Scenario, ScenarioError, Wind

#: ``--localization`` choices and default; the same as qr01.sim.navigation's (a test checks),
#: written out so that ``qr01 simulate --help`` does not import the simulator.
LOCALIZATION_MODES = ("truth", "gps", "vision-model", "vision-render")
DEFAULT_LOCALIZATION = "vision-model"


def add_localization_flag(parser: argparse.ArgumentParser) -> None:
    """``--localization``: what the autopilot flies on (docs/localization.md)."""
    parser.add_argument(
        "--localization",
        choices=LOCALIZATION_MODES,
        default=DEFAULT_LOCALIZATION,
        help="what the autopilot flies on: the simulator's truth, or an EKF on IMU, baro and "
        "GPS / AprilTag vision from the fitted error model (fast) / rendered camera frames "
        f"(slow) (default {DEFAULT_LOCALIZATION})",
    )


def add_trial_flags(parser: argparse.ArgumentParser) -> None:
    """``--trial SEED:INDEX`` and ``--slope-deg A:B``: fly one trial of a campaign again."""
    parser.add_argument(
        "--trial",
        default=None,
        metavar="SEED:INDEX",
        help="fly trial INDEX of a campaign seeded SEED again (qr01 campaign)",
    )
    parser.add_argument(
        "--slope-deg",
        default="0:25",
        metavar="A:B",
        help="with --trial: the campaign's slope range [deg] (default 0:25)",
    )


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags that describe a scenario, shared by ``qr01 simulate`` and ``qr01 view``."""
    add_planes_flags(parser)
    add_gear_flag(parser)
    parser.add_argument("--wind-mps", type=float, default=0.0, help="steady wind speed [m/s]")
    parser.add_argument(
        "--wind-from-deg",
        type=float,
        default=0.0,
        help="direction the wind blows from, world x toward y [deg]",
    )
    parser.add_argument("--gust-mps", type=float, default=0.0, help="gust std dev [m/s]")
    parser.add_argument("--no-tof-noise", action="store_true", help="ideal ToF ranges")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``qr01 simulate``."""
    add_scenario_arguments(parser)
    parser.add_argument(
        "--out", type=folder, default=None, help="run folder (default runs/<timestamp>/)"
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    add_trial_flags(parser)
    parser.add_argument(
        "--video",
        action="store_true",
        help="render an MP4 (or GIF) and phase snapshots into the run folder",
    )
    add_localization_flag(parser)


def scenario_from_args(args: argparse.Namespace, allow_empty: bool = False) -> Scenario:
    """The scenario the flags describe (``allow_empty``: see
    :func:`~qr01.cli.common.planes_from_args`).

    Raises
    ------
    ScenarioError
        Naming the flag that is out of range.
    """
    if getattr(args, "trial", None) is not None:  # "" is a mistake, not "no trial"
        from qr01.campaign.scenarios import trial_scenario

        return trial_scenario(
            args.trial, args.slope_deg, args.wind_mps, tof_noise=not args.no_tof_noise
        )
    planes = planes_from_args(args, allow_empty)
    try:
        check_finite("--wind-mps", args.wind_mps, 0.0, 30.0)
        check_finite("--wind-from-deg", args.wind_from_deg, -360.0, 360.0)
        check_finite("--gust-mps", args.gust_mps, 0.0, 30.0)
    except ValueError as err:
        raise ScenarioError(str(err)) from None
    wind = Wind.steady(args.wind_mps, args.wind_from_deg, args.gust_mps)
    return Scenario(planes=planes, wind=wind, seed=args.seed, tof_noise=not args.no_tof_noise)


def observers_for(args: argparse.Namespace, cfg: VehicleConfig, out: Path) -> list[RunObserver]:
    """Recorders that watch the run: MCAP always, video and snapshots with ``--video``."""
    obs: list[RunObserver] = []
    try:
        from qr01.log.mcap_log import McapRecorder
    except ModuleNotFoundError as err:
        if err.name != "qr01.log.mcap_log":
            raise
    else:
        obs.append(McapRecorder(cfg, out / "run.mcap"))
    if getattr(args, "video", False):
        from qr01.sim.render import VideoRecorder

        obs.append(VideoRecorder(cfg, out))
    return obs


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 simulate``: exit 0 if every attempted landing landed and every refusal was
    right, 1 otherwise, 2 on bad input, 130 if interrupted (outputs still written)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from qr01.sim.gl import RenderError
    from qr01.sim.navigation import LocalizationError, check_scenario
    from qr01.sim.run import run_mission, sim_time_budget_s

    localization = getattr(args, "localization", DEFAULT_LOCALIZATION)
    try:
        scenario = scenario_from_args(args)
        check_scenario(scenario, localization)
    except (ScenarioError, LocalizationError) as err:
        return error(str(err))
    try:
        out = prepare_run_folder(args.out or default_run_folder(""))
    except RunFolderError as err:
        return error(str(err))
    budget = sim_time_budget_s(len(scenario.planes))
    # one hold from the flight to the written folder: a signal between the two (while the
    # progress bar closes) would otherwise be an exception that loses the folder
    with signals_deferred() as came:
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.fields[phase]:>11} plane {task.fields[plane]}"),
            TextColumn("sim {task.completed:5.1f} s"),
            TimeElapsedColumn(),
            console=console,
            transient=True,
            disable=args.json,
        ) as bar:
            task = bar.add_task("simulating", total=budget, phase="", plane=1)

            def progress(t: float, phase: str, plane: int) -> None:
                bar.update(task, completed=t, phase=phase, plane=plane)

            out.mkdir(parents=True, exist_ok=True)
            try:
                result = run_mission(
                    cfg,
                    scenario,
                    args.gear,
                    max_time_s=budget,
                    progress=progress,
                    observers=observers_for(args, cfg, out),
                    localization=localization,
                )
            except (LocalizationError, RenderError) as err:  # vision-render's map or GL context
                return error(str(err))
        return finish_run(args, result, out, came)
