"""``qr01 config``: the resolved vehicle configuration (the packaged file, ``--config`` over
it, every default filled in) as TOML, or as JSON with ``--json``; with ``--px4-params`` the
PX4 parameters the config stands for, as the schema declares them (name, type, unit, range,
value, field)."""

from __future__ import annotations

import argparse

from qr01.cli.common import EXIT_OK, dump_json
from qr01.config import VehicleConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--px4-params`` beside the common flags (``--config``, ``--json``)."""
    parser.add_argument(
        "--px4-params",
        action="store_true",
        help="the PX4 parameters of this config (what sim serve serves and the PX4 airframe "
        "sets), generated from the schema",
    )


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """Print the configuration; exit 0."""
    if args.px4_params:
        return _px4_params(args, cfg)
    if args.json:
        dump_json(cfg.model_dump(mode="json"))
        return EXIT_OK
    from qr01.config.toml_out import to_toml

    print(to_toml(cfg), end="")
    return EXIT_OK


def _px4_params(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    from rich.console import Console
    from rich.table import Table

    from qr01.sim.px4_params import PARAMS, get_value

    rows = []
    for p in PARAMS:
        field = f"{p.section}.{p.field}" + (f"[{p.index}]" if p.index is not None else "")
        value = get_value(cfg, p, None)
        rows.append((p.name, p.type, p.unit, p.minimum, p.maximum, value, field, p.read_only))
    if args.json:
        keys = ("name", "type", "unit", "min", "max", "value", "field", "read_only")
        dump_json([dict(zip(keys, r, strict=True)) for r in rows])
        return EXIT_OK
    table = Table("PX4 parameter", "type", "unit", "range", "value", "config field")
    for name, kind, unit, lo, hi, value, field, read_only in rows:
        span = "" if read_only else f"[{lo:g}, {hi:g}]"
        table.add_row(name, kind, unit, span, f"{value:g}", field if not read_only else "(fixed)")
    Console(width=120).print(table)
    return EXIT_OK
