"""``qr01 campaign``: many randomized landings, their success rate and failure reasons.

    qr01 campaign --trials N [--slope-deg A:B] [--wind-mps W] [--noise on|off]
                  [--gear linkage|kinematic] [--localization MODE] [--seed S]
                  [--workers K | --ray ADDRESS] [--px4 [--px4-bin PATH]
                  [--px4-instances K] [--px4-instance-base N] [--px4-keep failed|all]]
                  --out DIR [--json]
                  [--allow-version-change]

Run the same command again to resume an interrupted campaign; a resume also retries the
trials that errored (raised or timed out).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qr01.campaign.px4 import PX4_KEEP
from qr01.campaign.scenarios import (
    IN_PROCESS,
    PX4,
    CampaignError,
    CampaignParams,
    check_wind,
    config_digest,
    parse_slope_range,
)
from qr01.cli.common import (
    EXIT_ERRORED,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    add_gear_flag,
    console,
    dump_json,
    error,
    folder,
    seed,
)
from qr01.cli.simulate import add_localization_flag
from qr01.config import VehicleConfig

if TYPE_CHECKING:
    from qr01.campaign.px4 import Px4Setup
    from qr01.campaign.runner import SessionInfo, TrialError
    from qr01.campaign.store import CampaignStore
    from qr01.campaign.throughput import PhysicsLimit


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``qr01 campaign``."""
    parser.add_argument("--trials", type=int, required=True, metavar="N", help="number of trials")
    parser.add_argument(
        "--slope-deg",
        default="0:25",
        metavar="A:B",
        help="uniform plane slope range [deg] (default 0:25)",
    )
    parser.add_argument(
        "--wind-mps",
        type=float,
        default=0.0,
        metavar="W",
        help="max wind [m/s]: speed uniform in [0, W], random direction, gusts of 1/4 of it",
    )
    parser.add_argument(
        "--noise",
        choices=("on", "off"),
        default="on",
        help="ToF noise, dropouts and status model (default on)",
    )
    add_gear_flag(parser)
    add_localization_flag(parser)
    parser.add_argument(
        "--seed",
        type=seed,
        default=0,
        metavar="S",
        help="campaign seed: trial i flies random_scenario(S, i)",
    )
    where = parser.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="K",
        help="local worker processes, 1 .. 4 per core (default: every core)",
    )
    where.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run on Ray: auto (running cluster), local (start one here), "
        "HOST:PORT or ray://HOST:PORT",
    )
    parser.add_argument(
        "--px4",
        action="store_true",
        help="fly every trial on real PX4 SITL (qr01 sim px4), in lockstep as fast as the "
        "cores allow; inside a loopback-only network namespace; with --ray on the cluster's "
        "nodes (each declares its PX4 slots as the Ray resource qr01_px4)",
    )
    parser.add_argument(
        "--px4-bin",
        default=None,
        metavar="PATH",
        help="--px4: PX4 SITL's bin/px4 (default: $QR01_PX4_BIN)",
    )
    parser.add_argument(
        "--px4-instances",
        type=int,
        default=None,
        metavar="K",
        help="--px4: PX4 instances flying at once, each with its own ports and folder (default "
        "1); with --ray local, the PX4 slots the cluster it starts declares",
    )
    parser.add_argument(
        "--px4-instance-base",
        type=int,
        default=None,
        metavar="N",
        help="--px4: use instances N .. N+K-1 (default: the K lowest free ones)",
    )
    parser.add_argument(
        "--px4-keep",
        choices=PX4_KEEP,
        default=None,
        help="--px4: which trials keep their folder (ULog, console, fly/ run): the failed and "
        "errored ones (default) or all",
    )
    parser.add_argument(
        "--out",
        type=folder,
        required=True,
        metavar="DIR",
        help="campaign folder; the same command resumes it",
    )
    parser.add_argument(
        "--allow-version-change",
        action="store_true",
        help="resume a campaign last run by another qr01 version or commit (refused "
        "otherwise: the results would mix two code versions; campaign.json lists both)",
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG figures")


def params_from_args(args: argparse.Namespace, cfg: VehicleConfig) -> CampaignParams:
    """The campaign parameters the flags describe.

    Raises
    ------
    CampaignError
        Naming the flag that is out of range.
    """
    return CampaignParams(
        trials=args.trials,
        seed=args.seed,
        slope_deg=parse_slope_range(args.slope_deg),
        wind_mps=check_wind(args.wind_mps),
        noise=args.noise == "on",
        gear=args.gear or cfg.sim.gear,
        config_sha256=config_digest(cfg),
        localization=args.localization,
        autopilot=PX4 if args.px4 else IN_PROCESS,
    )


def px4_setup_from_args(args: argparse.Namespace) -> Px4Setup | None:
    """The PX4 setup of ``--px4`` (None without it): the binary, free instances, and a
    loopback-only network namespace.

    Raises
    ------
    CampaignError
        A ``--px4-*`` flag without ``--px4``, a missing or non-executable binary, an instance
        that is taken, or a network interface other than loopback.
    """
    from qr01.campaign.px4 import Px4Setup, instance_free, instance_numbers
    from qr01.sim.px4_sitl import Px4RunError, check_loopback_only, resolve_px4_bin

    count = _px4_instances(args)
    if count is None:
        return None
    keep = args.px4_keep or "failed"
    if args.ray is not None:
        return _px4_on_ray(args, count, keep)
    try:
        px4_bin = resolve_px4_bin(args.px4_bin)
        instances = instance_numbers(count, args.px4_instance_base, instance_free)
        check_loopback_only(False)
    except Px4RunError as err:
        raise CampaignError(str(err)) from None
    return Px4Setup(px4_bin, tuple(instances), keep=keep)


def _px4_instances(args: argparse.Namespace) -> int | None:
    """How many PX4 instances fly at once (``--px4-instances``, default 1), once the
    ``--px4`` flags fit together (before anything connects); None without ``--px4``.

    Raises
    ------
    CampaignError
        A ``--px4-*`` flag without ``--px4``, ``--px4`` with ``--workers``, and on Ray a
        ``--px4-instance-base`` or (but for ``--ray local``) a ``--px4-instances``.
    """
    from qr01.campaign.runner import RAY_LOCAL
    from qr01.sim.px4_sitl import MAX_INSTANCE

    extra = {
        "--px4-bin": args.px4_bin,
        "--px4-instances": args.px4_instances,
        "--px4-instance-base": args.px4_instance_base,
        "--px4-keep": args.px4_keep,
    }
    if not args.px4:
        given = [flag for flag, v in extra.items() if v is not None]
        if given:
            raise CampaignError(f"{', '.join(given)} needs --px4")
        return None
    if args.workers is not None:
        raise CampaignError("--workers and --px4 cannot be combined: use --px4-instances K")
    count = 1 if args.px4_instances is None else args.px4_instances
    if args.ray is None:
        return count  # instance_numbers checks it against the free instances
    if args.px4_instance_base is not None:
        raise CampaignError(
            "--px4-instance-base needs local workers: on Ray each trial claims the lowest "
            "free PX4 instance of its node"
        )
    if args.ray != RAY_LOCAL and args.px4_instances is not None:
        raise CampaignError(
            f"--px4-instances with --ray {args.ray}: each node's qr01_px4 resource says how "
            "many PX4 instances it flies at once (ray start --resources '{\"qr01_px4\": K}')"
        )
    if not 1 <= count <= MAX_INSTANCE + 1:
        raise CampaignError(f"--px4-instances must be in [1, {MAX_INSTANCE + 1}], got {count}")
    return count


def _px4_on_ray(args: argparse.Namespace, count: int, keep: str) -> Px4Setup:
    """``--px4 --ray ADDRESS``: each trial claims the lowest free instance of the node it
    runs on, which checks the binary and its network itself; here, only what this machine
    can know (all of it for ``--ray local``, whose PX4s run here)."""
    from qr01.campaign.px4 import Px4Setup
    from qr01.campaign.runner import RAY_LOCAL
    from qr01.sim.px4_sitl import PX4_BIN_ENV, Px4RunError, check_loopback_only, resolve_px4_bin

    local = args.ray == RAY_LOCAL
    try:
        if local:
            px4_bin = resolve_px4_bin(args.px4_bin)
            check_loopback_only(False)
        else:  # the nodes' path: they check it
            px4_bin = Path(args.px4_bin or os.environ.get(PX4_BIN_ENV, "")).expanduser()
            if not str(px4_bin) or str(px4_bin) == ".":
                raise Px4RunError("--px4 --ray: give --px4-bin PATH (the nodes' PX4 binary)")
    except Px4RunError as err:
        raise CampaignError(str(err)) from None
    return Px4Setup(px4_bin, (), keep=keep, ray_instances=count)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM ends the campaign like Ctrl-C: workers stopped, written rows kept."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _progress(console):
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn(
            "[green]{task.fields[ok]} ok[/green] [red]{task.fields[failed]} failed[/red]"
            " [magenta]{task.fields[errored]} errored[/magenta]"
        ),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    )


def _check_inputs(args: argparse.Namespace, cfg: VehicleConfig) -> CampaignStore:
    from qr01.campaign.runner import check_ray_address, check_workers
    from qr01.campaign.store import CampaignStore

    params = params_from_args(args, cfg)
    if args.workers is not None:
        check_workers(args.workers)
    if args.ray is not None:
        check_ray_address(args.ray)
    return CampaignStore(args.out, params, allow_version_change=args.allow_version_change)


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 campaign``: exit 0 if every trial succeeded, 1 if any failed, 2 on bad input,
    3 if a trial errored (raised or timed out: rerun the command to retry it), 130 if
    interrupted (the rows written so far are kept: rerun the command to resume)."""
    from qr01.campaign.runner import check_ray_address, ray_connect
    from qr01.campaign.store import StoreWriteError

    started_ray = False
    try:
        params_from_args(args, cfg)  # flag errors first, before connecting anywhere
        # and the PX4 setup (a refused one writes nothing), whose slots a local cluster declares
        px4 = px4_setup_from_args(args)
        if args.ray is not None:
            # connect before the folder is created: a wrong address leaves nothing behind
            slots = px4.ray_resources() if px4 is not None else None
            started_ray = ray_connect(check_ray_address(args.ray), resources=slots)
        store = _check_inputs(args, cfg)
    except (CampaignError, StoreWriteError) as err:
        _ray_shutdown(started_ray)
        return error(str(err))
    try:
        return _run(args, cfg, store, px4)
    except StoreWriteError as err:  # a full disk: the workers are stopped, the rows kept
        return error(str(err))
    finally:
        store.close()  # the lock on --out is held for the campaign's life, no longer
        _ray_shutdown(started_ray)


def _ray_shutdown(started: bool) -> None:
    if started:
        import ray

        ray.shutdown()


def _run(
    args: argparse.Namespace, cfg: VehicleConfig, store: CampaignStore, px4: Px4Setup | None
) -> int:
    from rich.console import Console

    from qr01.campaign.plots import plot_campaign

    info = _fly_trials(args, cfg, store, px4)
    table = store.table()
    summary, limit = _summary(args, cfg, store, info, px4, table)
    files = [store.write_results(), store.write_summary(summary)]
    if not args.no_plots:
        try:
            files += plot_campaign(summary, table, args.out, cfg.judge.max_tilt_at_rest_deg)
        except OSError as err:  # the rows and the summary are written: only figures lack
            return error(f"cannot write the figures in {args.out}: {err}")
    if args.json:
        dump_json(summary)
    else:
        _print_report(Console(), summary, info.executor)
        if limit is not None:
            console.print(f"this run: {limit.line()}", highlight=False, soft_wrap=True)
        if "px4" in summary:
            _print_rtf(summary["px4"], args.out)
        console.print(f"campaign folder: {args.out}/ ({len(files)} files + trials/)")
    if summary["errored"]:
        _print_errored(summary, args.out)
    if info.interrupted:
        console.print(
            f"[yellow]interrupted[/yellow] after {summary['trials']}/{store.params.trials} "
            "trials: run the same command to resume"
        )
        return EXIT_INTERRUPTED
    if summary["errored"]:
        return EXIT_ERRORED
    return EXIT_OK if summary["succeeded"] == summary["trials"] else EXIT_FAILED


def _fly_trials(
    args: argparse.Namespace, cfg: VehicleConfig, store: CampaignStore, px4: Px4Setup | None
) -> SessionInfo:
    """The trials not done yet, with a progress bar that counts landed, failed and errored
    ones (a resume starts from the rows on disk)."""
    from qr01.campaign.runner import default_workers, run_campaign

    before = store.table().column("success").to_pylist()
    retry = len(store.errors())
    if before or retry:
        console.print(
            f"resuming {args.out}: {len(before)}/{store.params.trials} trials done"
            + (f", retrying {retry} errored" if retry else "")
        )
    with sigterm_as_interrupt(), _progress(console) as bar:
        task = bar.add_task(
            "campaign",
            total=store.params.trials,
            completed=len(before),
            ok=sum(before),
            failed=len(before) - sum(before),
            errored=0,
        )

        def on_row(row: dict[str, Any] | TrialError) -> None:
            key = "errored" if not isinstance(row, dict) else "ok" if row["success"] else "failed"
            bar.update(task, advance=1, **{key: bar.tasks[task].fields[key] + 1})

        return run_campaign(
            cfg,
            store,
            workers=args.workers or default_workers(),
            ray_address=args.ray,
            px4=px4,
            on_row=on_row,
        )


def _summary(
    args: argparse.Namespace,
    cfg: VehicleConfig,
    store: CampaignStore,
    info: SessionInfo,
    px4: Px4Setup | None,
    table: Any,
) -> tuple[dict[str, Any], PhysicsLimit | None]:
    """``summary.json``: the statistics with this run's code, throughput, PX4 and loads
    sections; and the physics limit it was measured against (None: no trial ran)."""
    from qr01.campaign.report import summarize, throughput

    summary = summarize(table, store.params, args.config, store.errors()) | {
        "code_versions": [c.to_json() for c in store.code_versions],
        "interrupted": info.interrupted,
        "out": str(args.out),
    }
    limit = _physics_limit(cfg, store, info, throughput(table)["sessions"])
    if limit is not None:
        summary["physics_limit"] = limit.to_json()
    if px4 is not None:
        from qr01.campaign.px4 import PX4_RUNS_DIR, rtf_summary

        summary["px4"] = {
            "bin": str(px4.px4_bin),
            "instances": list(px4.instances) if not px4.ray else f"ray:{args.ray}",
            "real_time_factor": rtf_summary(table),
            "failed_runs": f"{PX4_RUNS_DIR}/",
        }
    loads = _loads_section(args.out)
    if loads is not None:
        summary["loads"] = loads
    return summary, limit


def _physics_limit(
    cfg: VehicleConfig, store: CampaignStore, info: SessionInfo, sessions: list[dict[str, Any]]
) -> PhysicsLimit | None:
    """This invocation's trials/min (its session, the latest: the rate the summary prints)
    against raw ``mj_step`` of the same model, measured now
    (:mod:`qr01.campaign.throughput`); None when it ran no trial."""
    from qr01.campaign.throughput import PhysicsLimit, raw_real_time_factor

    if info.trials_run == 0 or info.interrupted or not sessions:
        return None
    tpm = sessions[-1]["trials_per_minute"]
    sim_s = [s for s in store.table().column("sim_time_s").to_pylist() if s is not None]
    if not sim_s or tpm is None:
        return None
    return PhysicsLimit(
        tpm,
        info.workers,
        raw_real_time_factor(cfg, store.params),
        sum(sim_s) / len(sim_s),
    )


def _print_rtf(px4: dict[str, Any], out: Path) -> None:
    """The real-time factors of a PX4 campaign, and where its failed trials' runs are."""
    r = px4["real_time_factor"]
    if not r["trials"]:
        return
    line = (
        f"PX4 real-time factor: per trial median {r['trial_median']:.2f} "
        f"({r['trial_min']:.2f}-{r['trial_max']:.2f})"
    )
    if "overall" in r:
        line += f", this run {r['overall']:.2f} (instances {px4['instances']} together)"
    console.print(line, highlight=False, soft_wrap=True)
    console.print(
        f"failed and errored trials keep their PX4 run (px4.ulg) in {out / px4['failed_runs']}",
        highlight=False,
        soft_wrap=True,
    )


def _print_errored(summary: dict[str, Any], out: Path) -> None:
    """One line on stderr: how many trials have no outcome, why, and what to do."""
    from collections import Counter

    entries = summary["errored_trials"]
    why = Counter(e["reason"] for e in entries)
    n = len(entries)
    console.print(
        f"[magenta]{n} trial{'s' if n != 1 else ''} errored[/magenta] "
        f"({', '.join(f'{k} {v}' for k, v in why.most_common())}; trials "
        f"{', '.join(str(e['trial']) for e in entries[:10])}{', ...' if n > 10 else ''}): "
        f"no landing outcome, not counted as failures; tracebacks in {out / 'errors'}/; "
        "run the same command to retry them",
        highlight=False,
        soft_wrap=True,
    )


def _print_report(out, summary: dict[str, Any], executor: str) -> None:
    from qr01.campaign.report import failures_table, summary_table

    out.print(summary_table(summary))
    if summary["failures"]:
        out.print(
            "failure reasons: " + ", ".join(f"{k} ({v})" for k, v in summary["failures"].items())
        )
    ft = failures_table(summary)
    if ft is not None:
        out.print(ft)
        for f in summary["failed_trials"]:
            out.print(f"  trial {f['trial']}: {f['command']}", soft_wrap=True, highlight=False)
    tpm, sessions = summary["trials_per_minute"], summary["sessions"]
    if tpm is not None:
        over = f"over {len(sessions)} runs" if len(sessions) > 1 else executor
        out.print(f"throughput {tpm:.1f} trials/min ({over})")


def _loads_section(out: Path) -> dict[str, Any] | None:
    """The design loads and part verdicts of ``qr01 loads --campaign`` on this folder, if run."""
    try:
        rep = json.loads((out / "loads.json").read_text(encoding="utf-8"))
        return {k: rep[k] for k in ("design_loads", "parts", "ok", "material")}
    except (OSError, ValueError, KeyError, TypeError):
        return None
