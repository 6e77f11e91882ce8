"""``qr01 sim serve``: the simulation behind a PX4-like MAVLink interface, in real time."""

from __future__ import annotations

import argparse
from pathlib import Path

from qr01.cli.common import (
    EXIT_FAILED,
    EXIT_OK,
    add_gear_flag,
    add_planes_flags,
    console,
    dump_json,
    error,
    mavlink_url,
    planes_from_args,
    port,
    seconds,
)
from qr01.config import VehicleConfig
from qr01.hw.devices import DEVICES_PORT
from qr01.hw.mavlink_link import SERVE_URL


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``qr01 sim serve``."""
    parser.add_argument("action", choices=("serve",), help="serve: a simulated PX4 over MAVLink")
    parser.add_argument(
        "--mavlink",
        type=mavlink_url,
        default=SERVE_URL,
        help=f"pymavlink URL the server uses (default {SERVE_URL})",
    )
    parser.add_argument(
        "--devices-port",
        type=port,
        default=DEVICES_PORT,
        help=f"loopback UDP port for ToF frames and servo (default {DEVICES_PORT})",
    )
    add_planes_flags(parser)
    add_gear_flag(parser)
    parser.add_argument("--speed", type=float, default=1.0, help="sim seconds per wall second")
    parser.add_argument("--out", type=Path, default=Path("runs/serve"), help="summary folder")
    parser.add_argument("--max-time-s", type=seconds, default=3600.0)


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 sim serve``: exit 0 when the session ended and every landing succeeded."""
    from qr01.log.store import write_json
    from qr01.sim.serve import Px4SimServer
    from qr01.world import Scenario, ScenarioError

    try:
        scenario = Scenario(planes=planes_from_args(args), seed=args.seed)
        server = Px4SimServer(
            cfg, scenario, args.mavlink, args.devices_port, args.speed, gear=args.gear
        )
    except (ScenarioError, ValueError, OSError) as err:
        return error(str(err))
    console.print(
        f"simulated PX4 on {args.mavlink}, devices on udp 127.0.0.1:"
        f"{args.devices_port}; waiting for a client"
    )
    try:
        summary = server.run(args.max_time_s)
    finally:
        server.close()
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(summary, args.out / "summary.json")
    if args.json:
        dump_json(summary)
    console.print(f"session over: summary in {args.out / 'summary.json'}")
    return EXIT_OK if summary["success"] else EXIT_FAILED
