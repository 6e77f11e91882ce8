"""``qr01 fly``: the landing mission on a real (or simulated) PX4, with the real ports.

The same :class:`~qr01.control.leg_controller.LegController` and
:class:`~qr01.control.mission.Mission` as ``qr01 simulate``, driving PX4 through
:class:`~qr01.hw.mavlink_link.MavlinkVehicle` and reading frames from / commanding the servo
through ``--devices pi`` (VL53L5CX on I2C, PWM servo on GPIO18) or ``--devices sim`` (the
loopback transport of ``qr01 sim serve``). A lost link aborts the mission and is reported;
the program never hangs on a dead autopilot.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from qr01.config import VehicleConfig
from qr01.control.leg_controller import LegController
from qr01.control.mission import Mission, Target
from qr01.hw.devices import DEVICES_PORT, HardwareError, PwmServo, SimDevices, VL53L5CXSource
from qr01.hw.mavlink_link import LinkError, MavlinkVehicle
from qr01.sim.world import ScenarioError, parse_planes, thesis_world

LOOP_HZ = 50.0


def _targets(args: argparse.Namespace) -> list[Target]:
    planes = thesis_world(args.seed).planes if args.planes is None else parse_planes(args.planes)
    return [Target(p.centre_m[0], p.centre_m[1], p.centre_m[2]) for p in planes]


def _devices(args: argparse.Namespace, cfg: VehicleConfig) -> tuple[Any, Any]:
    if args.devices == "sim":
        sim = SimDevices(port=args.devices_port, n_zones=cfg.tof.zones_per_side**2)
        return sim, sim
    return VL53L5CXSource(cfg.tof), PwmServo(cfg.servo)


def fly(
    cfg: VehicleConfig,
    link: MavlinkVehicle,
    tof: Any,
    servo: Any,
    targets: list[Target],
    max_time_s: float = 1800.0,
) -> dict[str, Any]:
    """Run the mission until done, the link is lost, or ``max_time_s`` of wall time.

    Returns
    -------
    dict
        ``attempts`` (the mission's own record per target), ``aborted`` (None or why),
        ``servo_clamped`` and ``frames``.
    """
    legs = LegController(cfg)
    mission = Mission(cfg, targets, link)
    leg, frames, aborted = None, 0, None
    last_t, start = None, time.monotonic()
    period = 1.0 / LOOP_HZ
    while not mission.done:
        tick = time.monotonic()
        if link.lost:
            aborted = "link lost: no autopilot heartbeat"
            break
        if tick - start > max_time_s:
            aborted = f"mission took longer than {max_time_s:.0f} s"
            break
        odom = link.odometry()
        if odom is None:
            time.sleep(period)
            continue
        frame = tof.poll()
        if frame is not None:
            leg = legs.update(frame, odom)
            frames += 1
            servo.command(leg.servo_target_rad)
        dt = period if last_t is None else max(1e-3, odom.time_s - last_t)
        last_t = odom.time_s
        mission.update(odom.time_s, odom, leg, dt)
        if isinstance(servo, SimDevices):  # let the simulator log what we believe
            for a in mission.s.attempts:
                servo.telemetry[f"est_slope_deg_{a.index}"] = a.est_slope_deg
                servo.telemetry[f"est_aspect_deg_{a.index}"] = a.est_aspect_deg
        time.sleep(max(0.0, period - (time.monotonic() - tick)))
    return {
        "attempts": [vars(a) for a in mission.s.attempts],
        "aborted": aborted,
        "servo_clamped": getattr(servo, "clamped", 0),
        "frames": frames,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``qr01 fly``."""
    parser.add_argument(
        "--connect",
        default="udpin:127.0.0.1:14540",
        help="pymavlink URL of PX4 (default udpin:127.0.0.1:14540, SITL's "
        "offboard port; on the Pi e.g. /dev/serial0,921600)",
    )
    parser.add_argument(
        "--devices",
        choices=("pi", "sim"),
        default="pi",
        help="pi: VL53L5CX + PWM servo; sim: the devices of qr01 sim serve",
    )
    parser.add_argument("--devices-port", type=int, default=DEVICES_PORT)
    parser.add_argument(
        "--planes",
        default=None,
        help='"SLOPE:ASPECT,..." laid out as in qr01 simulate (known positions)',
    )
    parser.add_argument("--seed", type=int, default=0, help="thesis world seed without --planes")
    parser.add_argument("--connect-timeout-s", type=float, default=30.0)
    parser.add_argument("--max-time-s", type=float, default=1800.0)


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 fly``: 0 if every target was landed on or rightly refused, 1 on failure or lost
    link, 2 on bad input or missing hardware."""
    from qr01.cli import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, console, dump_json

    try:
        targets = _targets(args)
        tof, servo = _devices(args, cfg)
    except (ScenarioError, HardwareError) as err:
        console.print(f"[red]error:[/red] {err}")
        return EXIT_BAD_INPUT
    link = MavlinkVehicle(args.connect)
    try:
        link.wait_for_autopilot(args.connect_timeout_s)
        console.print(f"PX4 found on {args.connect}; flying {len(targets)} target(s)")
        report = fly(cfg, link, tof, servo, targets, args.max_time_s)
    except LinkError as err:
        console.print(f"[red]error:[/red] {err}")
        return EXIT_FAILED
    finally:
        link.close()
        for dev in {id(tof): tof, id(servo): servo}.values():
            getattr(dev, "close", lambda: None)()
    if args.json:
        dump_json(report)
    if report["aborted"]:
        console.print(f"[red]aborted:[/red] {report['aborted']}")
        return EXIT_FAILED
    for a in report["attempts"]:
        console.print(
            f"target {a['index'] + 1}: {a['outcome']}"
            + (f" ({a['reason']})" if a["reason"] else "")
        )
    ok = all(a["outcome"] in ("landed", "refused") for a in report["attempts"])
    return EXIT_OK if ok else EXIT_FAILED
