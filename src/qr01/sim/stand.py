"""``qr01 stand``: will the vehicle stand on a slope with its legs set for it, motors off?

The designer's check of the gear, and the physics check of the simulation: the servo is set by
exact inverse kinematics so the pad line matches the slope (legs across the slope), the vehicle
is released level a few millimetres above the plane, and after 3 s we look at what touches
what.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import asdict, dataclass

import numpy as np

from qr01.config import VehicleConfig
from qr01.design.linkage import LinkageGeometry, inverse
from qr01.sim.simulator import Simulator
from qr01.sim.world import Plane, Scenario, ScenarioError

RELEASE_GAP_M = 0.003
TIPPED_TILT_DEG = 30.0


@dataclass(frozen=True)
class StandResult:
    """Outcome of a stand test (JSON field names of ``qr01 stand``)."""

    slope_deg: float
    aspect_deg: float
    gear: str
    servo_deg: float
    servo_clamped: bool
    pads_in_contact: tuple[bool, bool]
    tilt_deg: float
    slide_m: float
    tipped: bool
    crash_contacts: tuple[str, ...]
    linkage_violation_max_m: float


def yaw_across_slope_deg(aspect_deg: float) -> float:
    """Heading that points body +y (left) downhill, so the slope runs across the legs."""
    return aspect_deg - 90.0


def place_above_plane(
    sim: Simulator, plane: Plane, yaw_deg: float, servo_rad: float, gap_m: float = RELEASE_GAP_M
) -> None:
    """Reset the vehicle level over the plane's centre with its lowest pad ``gap_m`` above."""
    c = np.asarray(plane.centre_m)
    sim.reset(position_m=(c[0], c[1], c[2] + 1.0), yaw_deg=yaw_deg, servo_rad=servo_rad)
    n = plane.normal
    pads = sim.pad_positions_m()
    clearance = min(float(n @ (p - c)) for p in pads) - sim.cfg.gear.pad_radius_m
    # moving the body down by h moves every pad toward the plane by h * n_z
    drop = (clearance - gap_m) / n[2]
    sim.reset(position_m=(c[0], c[1], c[2] + 1.0 - drop), yaw_deg=yaw_deg, servo_rad=servo_rad)


def run_stand(
    cfg: VehicleConfig,
    slope_deg: float,
    aspect_deg: float = 0.0,
    gear: str | None = None,
    duration_s: float = 3.0,
) -> StandResult:
    """Set the legs for the slope, rest on it with the motors off, and report.

    Raises
    ------
    ScenarioError
        For a slope or aspect out of range (the message names the field).
    """
    plane = Plane(slope_deg, aspect_deg, (0.0, 0.0, 0.4), (1.5, 1.5))
    sim = Simulator(cfg, Scenario(planes=(plane,), tof_noise=False), gear)  # type: ignore[arg-type]
    geom = LinkageGeometry.from_gear(cfg.gear)
    limit = math.radians(cfg.servo.range_deg)
    servo = float(inverse(geom, math.radians(slope_deg), limit, clip=True))
    clamped = abs(servo) >= limit - 1e-9
    yaw = yaw_across_slope_deg(aspect_deg)
    place_above_plane(sim, plane, yaw, servo)
    sim.set_servo_target(servo)
    sim.set_rotor_thrusts([0.0] * 4)
    start: np.ndarray | None = None
    violation = 0.0
    crashed: set[str] = set()
    steps = max(1, round(duration_s / sim.timestep_s))
    for _ in range(steps):
        sim.step()
        contacts = sim.contacts()
        crashed.update(contacts.body_or_prop)
        violation = max(violation, sim.linkage_violation_m())
        if start is None and all(p == "plane1" for p in contacts.pads):
            start = sim.pad_positions_m().mean(axis=0)
    end = sim.pad_positions_m().mean(axis=0)
    final = sim.contacts()
    tilt = sim.tilt_deg()
    slide = float(np.linalg.norm(end - start)) if start is not None else math.inf
    return StandResult(
        slope_deg=slope_deg,
        aspect_deg=aspect_deg,
        gear=sim.gear,
        servo_deg=math.degrees(servo),
        servo_clamped=clamped,
        pads_in_contact=(final.pads[0] == "plane1", final.pads[1] == "plane1"),
        tilt_deg=tilt,
        slide_m=slide,
        tipped=tilt > TIPPED_TILT_DEG or bool(crashed),
        crash_contacts=tuple(sorted(crashed)),
        linkage_violation_max_m=violation,
    )


# ------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``qr01 stand``."""
    parser.add_argument("--slope-deg", type=float, required=True, help="plane slope (deg)")
    parser.add_argument(
        "--aspect-deg",
        type=float,
        default=0.0,
        help="downhill direction, world x toward y [deg] (default 0)",
    )
    parser.add_argument(
        "--gear",
        choices=("linkage", "kinematic"),
        default=None,
        help="gear fidelity (default: the config's sim.gear)",
    )
    parser.add_argument("--duration-s", type=float, default=3.0, help="rest time [s]")


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 stand``: print the outcome; exit 0 if it stands, 1 if not, 2 on bad input."""
    from qr01.cli import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, console, dump_json

    try:
        res = run_stand(cfg, args.slope_deg, args.aspect_deg, args.gear, args.duration_s)
    except ScenarioError as err:
        console.print(f"[red]error:[/red] {err}")
        return EXIT_BAD_INPUT
    if args.json:
        dump_json(asdict(res))
    else:
        from rich.table import Table

        t = Table(title=f"stand on {res.slope_deg:.1f} deg, aspect {res.aspect_deg:.0f} deg")
        t.add_column("quantity")
        t.add_column("value", justify="right")
        t.add_row("gear", res.gear)
        clamp_note = " (clamped)" if res.servo_clamped else ""
        t.add_row("servo (deg)", f"{res.servo_deg:.2f}{clamp_note}")
        t.add_row("pads in contact", f"{res.pads_in_contact[0]} / {res.pads_in_contact[1]}")
        t.add_row("tilt (deg)", f"{res.tilt_deg:.2f}")
        t.add_row("slide (mm)", f"{res.slide_m * 1e3:.1f}")
        t.add_row("tipped", str(res.tipped))
        from rich.console import Console

        Console().print(t)
    stands = all(res.pads_in_contact) and not res.tipped
    return EXIT_OK if stands else EXIT_FAILED
