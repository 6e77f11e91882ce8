"""``qr01 simulate``: the landing mission in simulation, headless, with a run folder."""

from __future__ import annotations

import argparse
import math
from datetime import UTC, datetime
from pathlib import Path

from qr01.config import VehicleConfig
from qr01.log.plots import plot_run
from qr01.log.store import write_json, write_series
from qr01.sim.mission_run import PHASES, RunResult, run_mission
from qr01.sim.world import Scenario, ScenarioError, Wind, parse_planes, thesis_world


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags that describe a scenario, shared by ``qr01 simulate`` and ``qr01 view``."""
    parser.add_argument(
        "--planes",
        default=None,
        help='planes as "SLOPE:ASPECT,..." in deg (default: the thesis world)',
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of everything random")
    parser.add_argument(
        "--gear",
        choices=("linkage", "kinematic"),
        default=None,
        help="gear fidelity (default: the config's sim.gear)",
    )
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
        "--out", type=Path, default=None, help="run folder (default runs/<timestamp>/)"
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    parser.add_argument(
        "--trial",
        default=None,
        metavar="SEED:INDEX",
        help="re-run trial INDEX of a campaign seeded SEED (qr01 campaign)",
    )
    parser.add_argument(
        "--slope-deg",
        default="0:25",
        metavar="A:B",
        help="with --trial: the campaign's slope range [deg] (default 0:25)",
    )
    parser.add_argument(
        "--video",
        action="store_true",
        help="render an MP4 (or GIF) and phase snapshots into the run folder",
    )


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario the flags describe.

    Raises
    ------
    ScenarioError
        Naming the flag that is out of range.
    """
    if getattr(args, "trial", None):
        from qr01.campaign.scenarios import trial_scenario

        return trial_scenario(
            args.trial, args.slope_deg, args.wind_mps, tof_noise=not args.no_tof_noise
        )
    base = (
        thesis_world(args.seed)
        if args.planes is None
        else Scenario(planes=parse_planes(args.planes), seed=args.seed)
    )
    if not (0.0 <= args.wind_mps <= 30.0) or math.isnan(args.wind_mps):
        raise ScenarioError(f"--wind-mps must be in [0, 30], got {args.wind_mps}")
    wind = Wind.steady(args.wind_mps, args.wind_from_deg, args.gust_mps)
    return Scenario(planes=base.planes, wind=wind, seed=args.seed, tof_noise=not args.no_tof_noise)


def observers_for(args: argparse.Namespace, cfg: VehicleConfig, out: Path) -> list[object]:
    """Recorders that watch the run: MCAP always, video and snapshots with ``--video``."""
    obs: list[object] = []
    try:
        from qr01.log.mcap_log import McapRecorder
    except ModuleNotFoundError as err:
        if err.name != "qr01.log.mcap_log":
            raise
    else:
        obs.append(McapRecorder(cfg, out / "run.mcap"))
    if getattr(args, "video", False):
        from qr01.log.render import VideoRecorder

        obs.append(VideoRecorder(cfg, out))
    return obs


def write_run(result: RunResult, out: Path, plots: bool = True) -> list[Path]:
    """summary.json, timeseries.parquet and the figures into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    files = [
        write_series(result.series, out / "timeseries.parquet"),
        write_json(result.summary(), out / "summary.json"),
    ]
    if plots and len(result.series["t"]):
        files += plot_run(result.series, PHASES, out)
    try:
        from qr01.log.report import write_report
    except ModuleNotFoundError as err:
        if err.name != "qr01.log.report":
            raise
    else:
        files.append(write_report(out, result))
    return files


def results_table(result: RunResult):
    """A rich table of the landings (fits 80 columns)."""
    from rich.table import Table

    t = Table(
        title=f"QR01 landings, {result.gear} gear, seed {result.seed}: "
        f"{result.sim_time_s:.0f} s simulated in {result.wall_time_s:.1f} s "
        f"({result.real_time_factor:.0f}x)",
        caption="angles in deg",
    )
    failures = any(o.failure for o in result.landings)
    heads = [
        "#",
        "slope",
        "est",
        "aspect",
        "est",
        "landed",
        "tilt",
        "v_td m/s",
        "slide mm",
        "descent s",
    ] + (["failure"] if failures else [])
    for h in heads:
        t.add_column(h, justify="left" if h == "failure" else "right")

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    for i, o in enumerate(result.landings, start=1):
        landed = (
            "[green]yes[/green]"
            if o.landed
            else ("[yellow]refused[/yellow]" if not o.attempted else "[red]no[/red]")
        )
        row = [
            str(i),
            f"{o.slope_deg:.1f}",
            f(o.est_slope_deg, ".1f"),
            f"{o.aspect_deg:.0f}",
            f(o.est_aspect_deg, ".0f"),
            landed,
            f(o.tilt_at_rest_deg, ".1f"),
            f(o.touchdown_speed_mps, ".2f"),
            f(None if o.slide_m is None else o.slide_m * 1e3, ".1f"),
            f(o.descent_time_s, ".1f"),
        ]
        t.add_row(*row, *([o.failure or ""] if failures else []))
    return t


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 simulate``: exit 0 if every attempted landing landed and every refusal was
    right, 1 otherwise, 2 on bad input, 130 if interrupted (outputs still written)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from qr01.cli import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, console, dump_json

    try:
        scenario = scenario_from_args(args)
    except ScenarioError as err:
        console.print(f"[red]error:[/red] {err}")
        return EXIT_BAD_INPUT
    out = args.out or Path("runs") / datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    budget = 60.0 + 90.0 * len(scenario.planes)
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
        result = run_mission(
            cfg,
            scenario,
            args.gear,
            max_time_s=budget,
            progress=progress,
            observers=observers_for(args, cfg, out),
        )
    files = write_run(result, out, plots=not args.no_plots)
    if args.json:
        dump_json(result.summary())
    else:
        Console().print(results_table(result))
        console.print(f"run folder: {out}/ ({len(files)} files)")
    if result.interrupted:
        return 130
    return EXIT_OK if result.success else EXIT_FAILED
