"""QR01: design, simulate and fly an actuated landing gear for landing on slopes.

Every sub-command takes ``--config FILE`` (default: the packaged QAV250) and ``--json``
where it reports numbers. Exit status: 0 on success, 1 when the job ran but its outcome is a
failure (a landing failed), 2 on bad input (configuration, arguments or files).
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from qr01.config import ConfigError, VehicleConfig, load_config

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

# sub-command -> module with add_arguments(parser) and run(args, cfg) -> int
COMMANDS: dict[str, tuple[str, str]] = {
    "design": ("qr01.cli", "the design study: envelope, linkage, mass properties, figures"),
    "perceive": ("qr01.perception.cli", "fit the landing plane to one ToF frame"),
    "stand": ("qr01.sim.stand", "will it stand: set the legs, rest on a slope, motors off"),
    "simulate": ("qr01.sim.mission_cli", "the landing mission in simulation"),
    "campaign": ("qr01.campaign.cli", "many randomized landings: success vs slope, failures"),
    "view": ("qr01.sim.view", "MuJoCo's interactive viewer following a live run"),
    "sim": ("qr01.hw.px4sim", "sim serve: the simulation as a PX4 over MAVLink, in real time"),
    "fly": ("qr01.hw.fly", "the landing mission on PX4 over MAVLink with real or sim devices"),
}

console = Console(stderr=True)


def dump_json(obj: Any) -> None:
    """Print one JSON object on stdout."""
    sys.stdout.write(json.dumps(obj, indent=2) + "\n")


# ------------------------------------------------------------------------------ design


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``qr01 design``."""
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("out/design"),
        help="folder for the figures and design.md (default out/design)",
    )


def _design_table(summary: dict[str, Any]) -> Table:
    lk, env, mp = summary["linkage"], summary["envelope"], summary["mass_properties"]
    t = Table(title=f"QR01 design study: {summary['vehicle']}")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    geo = lk["geometry"]
    for k in ("leg_m", "pivot_spacing_m", "crank_m", "coupler_m", "lever_m", "pivot_height_m"):
        t.add_row(k.removesuffix("_m") + " (mm)", f"{geo[k] * 1e3:.2f}")
    t.add_row("case 2 max slope (deg)", f"{env['case2_max_slope_deg']:.2f}")
    t.add_row("binding limit", env["binding_limit"])
    lo, hi = lk["theta_at_servo_limits_deg"]
    t.add_row("theta at servo limits (deg)", f"{lo:.2f} / {hi:.2f}")
    t.add_row("theta linear-fit max error (deg)", f"{lk['theta_linear_fit_max_error_deg']:.2f}")
    servo = lk["servo_deg_for_design_slope"]
    t.add_row(
        f"servo for {lk['design_slope_deg']:.0f} deg slope (deg)",
        "unreachable" if servo is None else f"{servo:.2f}",
    )
    t.add_row("Table 1 mass (g; thesis 483)", f"{mp['table1_total_mass_g']:.2f}")
    return t


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 design``: write figures and design.md, print a table or JSON."""
    from qr01.design import report

    with console.status("design study: computing and plotting"):
        summary = report.run(cfg, args.out)
    if args.json:
        dump_json(summary)
    else:
        Console().print(_design_table(summary))
        console.print(f"figures and design.md in {args.out}/")
    return EXIT_OK


# ------------------------------------------------------------------------------- main


def _loader(module: str) -> tuple[Callable[..., None], Callable[..., int]]:
    mod = importlib.import_module(module)
    return mod.add_arguments, mod.run


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser (sub-commands whose module is missing are left out)."""
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--config", type=Path, default=None, help="vehicle TOML (default: the packaged QAV250)"
    )
    common.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser = argparse.ArgumentParser(prog="qr01", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (module, help_) in COMMANDS.items():
        try:
            add, run_ = _loader(module)
        except ModuleNotFoundError as err:
            if err.name != module:  # a real missing dependency must not hide silently
                raise
            continue
        p = sub.add_parser(name, help=help_, description=help_, conflict_handler="resolve")
        p.add_argument(
            "--config", type=Path, default=None, help="vehicle TOML (default: the packaged QAV250)"
        )
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        add(p)
        p.set_defaults(run=run_)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qr01`` console script."""
    args = build_parser().parse_args(argv)
    try:
        cfg = load_config(args.config)
    except ConfigError as err:
        console.print(f"[red]error:[/red] {err}")
        return EXIT_BAD_INPUT
    return int(args.run(args, cfg))


if __name__ == "__main__":
    sys.exit(main())
