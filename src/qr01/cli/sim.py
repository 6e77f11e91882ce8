"""``qr01 sim``: the simulation behind a MAVLink autopilot.

- ``qr01 sim serve``: the simulation as a PX4-like stand-in over MAVLink, in real time (the
  mission runs in ``qr01 fly --devices sim``);
- ``qr01 sim px4``: a real PX4 SITL flies the mission on the simulation (PX4, the bridge and
  the mission in one command; ``--bridge-only`` serves only the bridge for a PX4 and a
  ``qr01 fly`` started by hand);
- ``qr01 sim airframe --out DIR``: write the PX4 airframe generated from the config.
"""

from __future__ import annotations

import argparse
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from rich.markup import escape

from qr01.cli.common import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    console,
    dds_domain,
    dds_namespace,
    dump_json,
    error,
    folder,
    mavlink_url,
    port,
    seconds,
)
from qr01.cli.simulate import add_scenario_arguments, add_trial_flags, scenario_from_args
from qr01.config import VehicleConfig
from qr01.hw.devices import DEVICES_PORT
from qr01.hw.mavlink_link import SERVE_URL

ACTIONS = ("serve", "px4", "airframe")
#: flags that only some actions take: flag -> (dest, action or tuple of actions)
ONLY_FOR = {
    "--mavlink": ("mavlink", "serve"),
    "--devices-port": ("devices_port", "serve"),
    "--px4-bin": ("px4_bin", "px4"),
    "--bridge-only": ("bridge_only", "px4"),
    "--allow-network": ("allow_network", "px4"),
    "--airframe": ("airframe", "px4"),
    "--boot-timeout-s": ("boot_timeout_s", "px4"),
    "--instance": ("instance", "px4"),
    "--link": ("link", "px4"),
    "--xrce-agent-bin": ("xrce_agent_bin", "px4"),
    "--dds-domain": ("dds_domain", "px4"),
    "--xrce-port": ("xrce_port", "px4"),
    "--dds-namespace": ("dds_namespace", "px4"),
    "--signing-key": ("signing_key", ("serve", "px4")),
    "--localization": ("localization", ("px4", "airframe")),
    "--id": ("id", "airframe"),
    "--model": ("model", "airframe"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``qr01 sim serve|px4|airframe``."""
    parser.add_argument(
        "action",
        choices=ACTIONS,
        help="serve: a simulated PX4 over MAVLink; px4: real PX4 SITL on the simulation; "
        "airframe: write the PX4 airframe",
    )
    parser.add_argument(
        "--mavlink",
        type=mavlink_url,
        default=None,
        help=f"serve: pymavlink URL the server uses (default {SERVE_URL})",
    )
    parser.add_argument(
        "--devices-port",
        type=port,
        default=None,
        help=f"serve: loopback UDP port for ToF frames and servo (default {DEVICES_PORT})",
    )
    add_scenario_arguments(parser)
    add_trial_flags(parser)
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="sim seconds per wall second (default 1; qr01 fly's clock is the wall clock)",
    )
    parser.add_argument(
        "--out",
        type=folder,
        default=None,
        help="output folder (serve: runs/serve; px4: runs/px4-<timestamp>; airframe: required)",
    )
    parser.add_argument("--max-time-s", type=seconds, default=None, help="simulated-time limit")
    parser.add_argument(
        "--px4-bin",
        default=None,
        help="px4: PX4 SITL's bin/px4 (default: $QR01_PX4_BIN)",
    )
    parser.add_argument(
        "--bridge-only",
        action="store_true",
        help="px4: only the bridge (tcp 4560, devices udp 14600) for a PX4 started by hand",
    )
    parser.add_argument(
        "--allow-network",
        action="store_true",
        help="px4: start even if a non-loopback interface is up (PX4 binds every interface)",
    )
    parser.add_argument(
        "--airframe",
        choices=("file", "env"),
        default=None,
        help="px4: file = QR01 airframe 10250 in an etc overlay (default); env = PX4's "
        "10016 with PX4_PARAM_* overrides",
    )
    parser.add_argument(
        "--boot-timeout-s",
        type=seconds,
        default=None,
        help="px4: wall time PX4 has to connect (default 60)",
    )
    parser.add_argument(
        "--instance",
        type=int,
        choices=range(10),
        default=None,
        metavar="0-9",
        help="px4: PX4's instance number (its ports shift with it: simulator tcp 4560+N, "
        "offboard udp 14540+N); default the first free one on this machine",
    )
    parser.add_argument("--no-plots", action="store_true", help="px4: skip the PNG figures")
    parser.add_argument(
        "--link",
        choices=("mavlink", "dds"),
        default=None,
        help="px4: how the mission talks to PX4: MAVLink (default) or px4_msgs over PX4's "
        "uXRCE-DDS client and the Micro XRCE-DDS Agent (the [dds] extra)",
    )
    parser.add_argument(
        "--xrce-agent-bin",
        default=None,
        help="px4 --link dds: MicroXRCEAgent (default: $QR01_XRCE_AGENT_BIN)",
    )
    parser.add_argument(
        "--dds-domain",
        type=dds_domain,
        default=None,
        help="px4 --link dds: DDS domain id (PX4's UXRCE_DDS_DOM_ID; default 0)",
    )
    parser.add_argument(
        "--xrce-port",
        type=port,
        default=None,
        help="px4 --link dds: UDP port of the agent (default 8888)",
    )
    parser.add_argument(
        "--dds-namespace",
        type=dds_namespace,
        default=None,
        help="px4 --link dds: namespace of PX4's topics (default PX4 SITL's own: none for "
        "instance 0, px4_N for instance N)",
    )
    parser.add_argument(
        "--localization",
        choices=("gps", "vision-model"),
        default=None,
        help="px4, airframe: what EKF2 fuses besides IMU and barometer: the simulated GPS "
        "(default) or AprilTag poses from the error model as ODOMETRY",
    )
    parser.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        help="serve, px4: MAVLink 2 signing key (64 hex characters, mode 0600): serve acts as "
        "PX4 with that key; px4 provisions PX4 with it (a PX4 with signing) and flies signed",
    )
    parser.add_argument("--id", type=int, default=None, help="airframe: SYS_AUTOSTART (10250)")
    parser.add_argument("--model", default=None, help="airframe: PX4_SIM_MODEL name (qr01_qav250)")


def _check_flags(args: argparse.Namespace) -> None:
    for flag, (dest, actions) in ONLY_FOR.items():
        allowed = (actions,) if isinstance(actions, str) else actions
        value = getattr(args, dest)
        if value not in (None, False) and args.action not in allowed:
            which = " or ".join(f"`qr01 sim {a}`" for a in allowed)
            raise ValueError(f"{flag} is for {which}, not `qr01 sim {args.action}`")


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 sim``: see :func:`serve`, :func:`px4`, :func:`airframe`."""
    try:
        _check_flags(args)
    except ValueError as err:
        return error(str(err))
    return {"serve": serve, "px4": px4, "airframe": airframe}[args.action](args, cfg)


def serve(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 sim serve``: exit 0 when the session ended and every landing succeeded."""
    from qr01.hw.signing import SigningKeyError, TimestampFile, read_key
    from qr01.log.run_folder import RunFolderError, check_writable_folder, write_error
    from qr01.log.store import write_json
    from qr01.sim.serve import Px4SimServer
    from qr01.world import ScenarioError

    out = args.out or Path("runs/serve")
    try:
        scenario = scenario_from_args(args, allow_empty=True)  # "": a flat floor, no target
        check_writable_folder(out)  # before the session, not after it
        key = None if args.signing_key is None else read_key(args.signing_key)
        server = Px4SimServer(
            cfg,
            scenario,
            args.mavlink or SERVE_URL,
            args.devices_port or DEVICES_PORT,
            args.speed,
            gear=args.gear,
            signing_key=key,
            signing_timestamps=None if key is None else TimestampFile.beside(args.signing_key),
        )
    except (ScenarioError, SigningKeyError, RunFolderError, ValueError, OSError) as err:
        return error(str(err))
    mavlink = args.mavlink or SERVE_URL
    console.print(
        f"simulated PX4 on {mavlink}, devices on udp 127.0.0.1:{server.devices.port} "
        f"(session key {server.devices.key_file}); waiting for a client",
        highlight=False,
    )
    try:
        summary = server.run(args.max_time_s or 3600.0)
    finally:
        server.close()
    if args.json:
        dump_json(summary)
    try:
        write_json(summary, out / "summary.json")
    except OSError as err:  # a full disk: the summary is still on stdout with --json
        return error(write_error(err))
    console.print(f"session over: summary in {out / 'summary.json'}")
    return EXIT_OK if summary["success"] else EXIT_FAILED


def px4(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 sim px4``: 0 if every landing succeeded and every refusal was right (judged
    by the physics), 1 otherwise, 2 on bad input (no PX4 binary, a network that is not
    loopback only, a bad scenario), 130 if interrupted (the run folder is still written)."""
    from qr01.cli.common import check_finite
    from qr01.hw.signing import SigningKeyError, read_key
    from qr01.sim.px4_run import run_px4
    from qr01.sim.px4_sitl import Px4RunError, check_loopback_only, resolve_px4_bin
    from qr01.world import ScenarioError

    try:
        scenario = scenario_from_args(args)
        key = None if args.signing_key is None else read_key(args.signing_key)
        check_finite("--speed", args.speed, 0.05, 100.0)
        if args.max_time_s is not None:
            check_finite("--max-time-s", args.max_time_s, 1.0, 1e6)
        boot = 60.0 if args.boot_timeout_s is None else args.boot_timeout_s
        check_finite("--boot-timeout-s", boot, 1.0, 3600.0)
        if args.bridge_only and args.px4_bin:
            raise Px4RunError("--bridge-only starts no PX4: drop --px4-bin")
        px4_bin = None if args.bridge_only else resolve_px4_bin(args.px4_bin)
        dds = _dds_setup(args)
        warning = check_loopback_only(args.allow_network)
    except (ScenarioError, Px4RunError, SigningKeyError, ValueError) as err:
        return error(str(err))
    if warning:
        console.print(f"[yellow]{warning}[/yellow]", highlight=False)
    out = args.out or Path("runs") / datetime.now(UTC).strftime("px4-%Y%m%d-%H%M%S")
    try:
        result = run_px4(
            cfg,
            scenario,
            out,
            px4_bin=px4_bin,
            bridge_only=args.bridge_only,
            gear=args.gear,
            airframe=args.airframe or "file",
            speed=args.speed,
            max_time_s=args.max_time_s,
            boot_timeout_s=boot,
            plots=not args.no_plots,
            log=lambda line: console.print(line, highlight=False),
            localization=args.localization or "gps",
            signing_key=key,
            instance=args.instance,
            dds=dds,
        )
    except Px4RunError as err:
        return error(str(err))
    except OSError as err:  # a port in use: another PX4 session in this namespace
        return error(f"{err} (is another qr01 sim px4 or PX4 running in this namespace?)")
    s = result.summary
    if args.json:
        dump_json(s)
    else:
        _print_table(s)
    console.print(f"run folder: {out}/ ({len(result.files)} files)")
    if s.get("aborted"):
        console.print(f"[red]aborted:[/red] {escape(str(s['aborted']))}", highlight=False)
    if result.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if result.success else EXIT_FAILED


def _print_table(summary: dict[str, Any]) -> None:
    from rich.console import Console as StdoutConsole
    from rich.table import Table

    b = summary.get("bridge", {})
    t = Table(
        title=f"QR01 on PX4 SITL, {summary['gear']} gear, seed {summary['seed']}: "
        f"{summary['sim_time_s']:.0f} s simulated in {summary['wall_time_s']:.0f} s, "
        f"{b.get('missed', 0)} lockstep ticks missed",
        caption="angles in deg; judged by the physics",
    )
    for h in ("#", "slope", "est", "aspect", "landed", "tilt", "v_td m/s", "failure"):
        t.add_column(h, justify="left" if h == "failure" else "right")

    def f(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    for i, o in enumerate(summary["landings"], start=1):
        landed = (
            "[green]yes[/green]"
            if o["landed"]
            else ("[yellow]refused[/yellow]" if not o["attempted"] else "[red]no[/red]")
        )
        t.add_row(
            str(i),
            f"{o['slope_deg']:.1f}",
            f(o.get("est_slope_deg"), ".1f"),
            f"{o['aspect_deg']:.0f}",
            landed,
            f(o.get("tilt_at_rest_deg"), ".1f"),
            f(o.get("touchdown_speed_mps"), ".2f"),
            o.get("failure") or "",
        )
    StdoutConsole().print(t)


def _dds_setup(args: argparse.Namespace) -> Any:
    """The DdsSetup of ``--link dds`` (None for MAVLink).

    Raises
    ------
    ValueError
        A DDS flag without ``--link dds``, or no usable agent.
    """
    extra = {"--xrce-agent-bin": args.xrce_agent_bin, "--dds-domain": args.dds_domain}
    extra["--xrce-port"] = args.xrce_port
    extra["--dds-namespace"] = args.dds_namespace
    if args.link != "dds":
        given = [flag for flag, v in extra.items() if v is not None]
        if given:
            raise ValueError(f"{given[0]} needs --link dds")
        return None
    from qr01.sim.px4_dds import XRCE_PORT, DdsSetup, resolve_agent_bin

    return DdsSetup(
        resolve_agent_bin(args.xrce_agent_bin),
        0 if args.dds_domain is None else args.dds_domain,
        XRCE_PORT if args.xrce_port is None else args.xrce_port,
        args.dds_namespace,
    )


def airframe(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 sim airframe --out DIR``: the airframe script and the environment file."""
    from qr01.sim.px4_airframe import (
        DEFAULT_AUTOSTART_ID,
        DEFAULT_MODEL_NAME,
        PX4_VERSION_CHECKED,
        airframe_params,
        is_model_name,
        write_airframe,
    )

    if args.out is None:
        return error("qr01 sim airframe needs --out DIR")
    autostart = DEFAULT_AUTOSTART_ID if args.id is None else args.id
    model = DEFAULT_MODEL_NAME if args.model is None else args.model
    if not 1 <= autostart <= 99999:  # 0 fell back to the default without a word
        return error(f"--id (SYS_AUTOSTART) must be in [1, 99999], got {autostart}")
    if not is_model_name(model):
        return error(f"--model must be 1-64 letters, digits and '_' (a file name), got {model!r}")
    try:
        script, env = write_airframe(
            cfg, args.out, autostart, model, localization=args.localization or "gps"
        )
    except ValueError as err:
        return error(str(err))
    except OSError as err:
        return error(f"cannot write {args.out}: {err.strerror or err}")
    params = airframe_params(cfg, localization=args.localization or "gps")
    if args.json:
        dump_json(
            {
                "airframe": str(script),
                "env": str(env),
                "params": {p.name: p.value for p in params},
                "checked_against": PX4_VERSION_CHECKED,
            }
        )
        return EXIT_OK
    hover = next(p for p in params if p.name == "MPC_THR_HOVER")
    fac = next(p for p in params if p.name == "THR_MDL_FAC")
    console.print(f"airframe: {script}\nparameters: {env}", highlight=False)
    console.print(
        f"MPC_THR_HOVER {hover.text()} ({hover.comment}); THR_MDL_FAC {fac.text()}; "
        f"checked against {PX4_VERSION_CHECKED}",
        highlight=False,
    )
    return EXIT_OK
