"""What every command shares: exit codes, the console, JSON output, the common flags.

Exit status of every command: 0 on success, 1 when the job ran but its outcome is a failure
(a landing failed), 2 on bad input (configuration, arguments or files), 130 when interrupted.
``qr01 campaign`` also exits 3 when some trials errored (raised or timed out): those have no
landing outcome yet, and running the same command again retries them.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape

from qr01.files import json_text

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
EXIT_ERRORED = 3

#: Messages and progress go to stderr, so that ``--json`` output on stdout stays parseable.
console = Console(stderr=True)


def write_fragment(out: Path | None, text: str) -> int | None:
    """Write a config fragment to ``--out`` (atomically); None on success or without
    ``--out``, else the exit status of the one-line error."""
    if out is None:
        return None
    from qr01.files import write_atomic

    try:
        write_atomic(out, text.encode())
    except OSError as err:
        return error(f"--out {out}: {err.strerror or err}")
    return None


def dump_json(obj: Any) -> None:
    """Print one JSON object on stdout (NaN and infinities as null: strict JSON)."""
    sys.stdout.write(json_text(obj) + "\n")


def error(message: str, code: int = EXIT_BAD_INPUT) -> int:
    """Print a one-line error and return ``code`` (default :data:`EXIT_BAD_INPUT`).

    The message is printed as it is: brackets in it (an install hint's ``'qr01[pi]'``, a
    path) are not rich markup.
    """
    line = " ".join(str(message).split())  # one line, whatever the exception's text held
    console.print(f"[red]error:[/red] {escape(line)}", highlight=False, soft_wrap=True)
    return code


# ------------------------------------------------------------------ argument types
# argparse turns their ArgumentTypeError into "qr01 CMD: error: argument --x: ..." and exit 2


def seed(text: str) -> int:
    """A seed: a whole number >= 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def port(text: str) -> int:
    """A UDP/TCP port number, 1..65535."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a port number, got {text!r}") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"must be in [1, 65535], got {v}")
    return v


def dds_domain(text: str) -> int:
    """A DDS domain id (ROS_DOMAIN_ID): a whole number in [0, 232]."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
    if not 0 <= v <= 232:
        raise argparse.ArgumentTypeError(f"must be in [0, 232], got {v}")
    return v


def dds_namespace(text: str) -> str:
    """The namespace of PX4's uXRCE-DDS topics (its client's ``-n``): ROS 2 name tokens
    joined by ``/``, or "" for none."""
    from qr01.hw.dds.link import check_namespace

    try:
        return check_namespace(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def seconds(text: str) -> float:
    """A duration: a finite number of seconds > 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be finite and > 0, got {text}")
    return v


def folder(text: str) -> Path:
    """An output folder: a non-empty path (``--out ''`` would be the current folder, where
    nobody means to write a run)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must be a folder, got an empty string")
    return Path(text)


_URL_SCHEMES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:")


def mavlink_url(text: str) -> str:
    """A pymavlink connection string: ``udpin:HOST:PORT`` and the like, or a serial device
    (``/dev/serial0,921600``). Anything else pymavlink would try to open as a serial port."""
    if text.startswith("/dev/") or text.upper().startswith("COM"):
        return text
    if not text.startswith(_URL_SCHEMES):
        raise argparse.ArgumentTypeError(
            f"must be udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial device "
            f"such as /dev/serial0,921600; got {text!r}"
        )
    host, _, number = text.partition(":")[2].rpartition(":")
    if not host:
        raise argparse.ArgumentTypeError(f"needs HOST:PORT after the scheme, got {text!r}")
    port(number)
    return text


def add_planes_flags(parser: argparse.ArgumentParser) -> None:
    """``--planes`` and ``--seed``: which planes to fly to (default: the thesis world)."""
    parser.add_argument(
        "--planes",
        default=None,
        help='planes as "SLOPE:ASPECT,..." in deg (default: the thesis world)',
    )
    parser.add_argument("--seed", type=seed, default=0, help="seed of everything random")


def add_gear_flag(parser: argparse.ArgumentParser) -> None:
    """``--gear``: the simulated gear's fidelity."""
    parser.add_argument(
        "--gear",
        choices=("linkage", "kinematic"),
        default=None,
        help="gear fidelity (default: the config's sim.gear)",
    )


def planes_from_args(args: argparse.Namespace, allow_empty: bool = False) -> tuple[Any, ...]:
    """The planes ``--planes`` / ``--seed`` describe (``allow_empty``: ``--planes ""`` is a
    flat floor with no target, for ``qr01 sim serve``).

    Raises
    ------
    qr01.world.ScenarioError
        Naming the flag that is out of range.
    """
    from qr01.world import ScenarioError, parse_planes, thesis_world

    if args.seed < 0:
        raise ScenarioError(f"--seed must be >= 0, got {args.seed}")
    if args.planes is None:
        return thesis_world(args.seed).planes
    if allow_empty and not args.planes.strip():
        return ()
    return parse_planes(args.planes)


def check_finite(name: str, value: float, lo: float, hi: float) -> None:
    """Raise ``ValueError`` naming the flag unless ``lo <= value <= hi``."""
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}], got {value}")


def finish_run(args: argparse.Namespace, result: Any, out: Any, came: Sequence[int] = ()) -> int:
    """Write the run folder, print the table (or the JSON summary) and give the exit status:
    0 all landings right, 1 a landing failed or the run was aborted, 130 interrupted.
    ``came``: the signals the caller's :func:`~qr01.ports.signals_deferred` holds (read at
    the end, so one that comes while the table prints counts too); any turns 0 or 1 into
    130, as a signal during the writing does."""
    from rich.console import Console as StdoutConsole

    from qr01.log.run_folder import sim_extras, write_error, write_run
    from qr01.ports import signals_deferred

    with signals_deferred() as late:  # a second Ctrl-C waits until the folder is written
        try:
            files = write_run(result, out, plots=not args.no_plots)
        except OSError as err:  # a full disk: what was written stays, one line, exit 2
            return error(write_error(err))
    if args.json:
        dump_json(result.summary())
    else:
        StdoutConsole().print(results_table(result))
        console.print(f"run folder: {out}/ ({len(files)} files)", highlight=False)
    if not sim_extras():
        console.print(
            escape(
                f"figures, timeseries.parquet, report.html: `qr01 report {out}` on a machine "
                "with 'qr01[sim]' (from the run.mcap)"
            ),
            highlight=False,
        )
    if result.aborted:
        console.print(f"[red]aborted:[/red] {escape(result.aborted)}", highlight=False)
        status = EXIT_FAILED
    elif result.interrupted or late:
        return EXIT_INTERRUPTED
    else:
        status = EXIT_OK if result.success else EXIT_FAILED
    return EXIT_INTERRUPTED if came else status


def results_table(result: Any) -> Any:
    """A rich table of a :class:`~qr01.log.summary.RunResult`'s landings (fits 80 columns)."""
    from rich.table import Table

    rtf = result.real_time_factor
    t = Table(
        title=f"QR01 landings, {result.gear} gear, seed {result.seed}: "
        f"{result.sim_time_s:.0f} s flown in {result.wall_time_s:.1f} s "
        f"({rtf:.0f}x)",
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

    def f(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    for i, o in enumerate(result.landings, start=1):
        if o.interrupted:
            landed = "[yellow]interrupted[/yellow]"
        elif o.landed:
            landed = "[green]yes[/green]"
        else:
            landed = "[yellow]refused[/yellow]" if not o.attempted else "[red]no[/red]"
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
