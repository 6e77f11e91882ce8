"""The bench recording of ``qr01 fly --bench``: ToF frames and servo steps, no autopilot.

Nothing here talks to PX4 and the motors are never armed: the loop only commands the servo
and reads the sensor (:class:`~qr01.ports.ServoSink`, :class:`~qr01.ports.ToFSource`), on the
Pi's devices or the simulator's. It writes a run folder that the calibrations read:

- ``servo_steps.csv`` (``t_s,commanded_rad,measured_rad``) for ``qr01 servo-identify``: a row
  at every new command (measured empty) and at every measured angle. The measured angle comes
  from ``servo.measured_servo_rad`` when the sink has one (``qr01 sim serve``'s true shaft
  angle, with each ToF frame: 15 Hz, enough for the speed limit, too slow for a 17 ms lag),
  stamped with its frame's simulated time on the bench clock (shifted by the shortest
  delivery delay seen; ``sim serve`` at ``--speed 1``); on
  the bench, fill the column from an external measurement of the crank (an encoder or a
  high-speed video) at 200 Hz or more, on the same clock.
- ``frames/NNNN.json`` (the format ``qr01 perceive`` reads) and ``manifest.yaml`` for
  ``qr01 tof-calibrate``, with the surface's pose the operator gives; a second recording into
  the same folder at another pose appends to the manifest. Take the frames with the legs out
  of the sensor's view (the gear off, or the legs turned away); the fit is robust to a few
  zones that see something else, not to a whole leg column.
- ``bench.json``: what was recorded.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qr01.config import VehicleConfig
from qr01.files import write_atomic
from qr01.ports import ServoSink, ToFSource


@dataclass(frozen=True)
class BenchPlan:
    """What to record.

    Attributes
    ----------
    steps_deg : sequence of float
        Servo targets, each held ``hold_s`` (deg).
    hold_s : float
        Time at each target (s).
    frames : int
        ToF frames to record after the steps (0: none).
    distance_m, tilt_deg, tilt_azimuth_deg : float or None
        The surface's pose relative to the sensor mount for the manifest
        (:mod:`qr01.calibration.tof`); without a distance the frames are not listed.
    timeout_s : float
        Give up waiting for frames after this long (s).
    """

    steps_deg: Sequence[float] = (0.0, 40.0, -40.0, 70.0, 0.0)
    hold_s: float = 1.0
    frames: int = 30
    distance_m: float | None = None
    tilt_deg: float = 0.0
    tilt_azimuth_deg: float = 0.0
    timeout_s: float = 30.0


def record_bench(
    cfg: VehicleConfig,
    tof: ToFSource,
    servo: ServoSink,
    out: Path,
    plan: BenchPlan,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, Any]:
    """Run the servo steps, then record the frames, into ``out``; return ``bench.json``."""
    out.mkdir(parents=True, exist_ok=True)
    t0 = clock()
    rows = _servo_steps(tof, servo, plan, lambda: clock() - t0, sleep)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t_s", "commanded_rad", "measured_rad"])
    w.writerows(rows)
    write_atomic(out / "servo_steps.csv", buf.getvalue().encode())
    servo.command(0.0)
    frames = _frames(tof, out, plan, clock, sleep)
    listed = _append_manifest(out, frames, plan) if plan.distance_m is not None else 0
    summary = {
        "servo_rows": len(rows),
        "servo_measured": sum(1 for r in rows if r[2] != ""),
        "frames": len(frames),
        "frames_in_manifest": listed,
        "plan": {
            "steps_deg": list(plan.steps_deg),
            "hold_s": plan.hold_s,
            "distance_m": plan.distance_m,
            "tilt_deg": plan.tilt_deg,
            "tilt_azimuth_deg": plan.tilt_azimuth_deg,
        },
        "rate_hz": cfg.tof.rate_hz,
    }
    write_atomic(out / "bench.json", (json.dumps(summary, indent=2) + "\n").encode())
    return summary


def _servo_steps(
    tof: ToFSource,
    servo: ServoSink,
    plan: BenchPlan,
    now: Callable[[], float],
    sleep: Callable[[float], None],
) -> list[list[Any]]:
    rows: list[list[Any]] = []
    last = None
    # the bench clock minus a frame's own, at its least: the shortest delivery delay seen
    offset = math.inf
    t_prev = -math.inf
    for deg in plan.steps_deg:
        target = math.radians(deg)
        servo.command(target)
        start = t_prev = now()
        rows.append([f"{start:.6f}", f"{target:.6f}", ""])
        while now() - start < plan.hold_s:
            frame = tof.poll()  # the loopback devices deliver the measured angle with a frame
            if frame is not None and math.isfinite(frame.timestamp_s):
                offset = min(offset, now() - frame.timestamp_s)
            angle = getattr(servo, "measured_servo_rad", None)
            if angle is not None and angle != last:
                # stamped when the simulator sampled it (its frame's time on this clock), not
                # when it arrived: a delivery held up by a busy machine bunches the samples,
                # and the servo then looks faster than it is to servo-identify
                t = frame.timestamp_s + offset if frame is not None else now()
                # a frame delivered later than the shortest delay, sampled before the row
                # ahead of it (this step's command), is stamped with that row's time: the
                # shaft, settled at the end of a hold, has not moved since, and servo-identify
                # needs the rows in order
                t = t_prev = max(t, t_prev)
                rows.append([f"{t:.6f}", f"{target:.6f}", f"{angle:.6f}"])
                last = angle
            sleep(0.002)
    return rows


def _frames(
    tof: ToFSource,
    out: Path,
    plan: BenchPlan,
    clock: Callable[[], float],
    sleep: Callable[[float], None],
) -> list[str]:
    folder = out / "frames"
    folder.mkdir(exist_ok=True)
    first = len(list(folder.glob("*.json")))
    names: list[str] = []
    deadline = clock() + plan.timeout_s
    while len(names) < plan.frames and clock() < deadline:
        frame = tof.poll()
        if frame is None:
            sleep(0.005)
            continue
        name = f"frames/{first + len(names):04d}.json"
        write_atomic(out / name, json.dumps(frame.to_json_dict()).encode())
        names.append(name)
    return names


def _append_manifest(out: Path, names: list[str], plan: BenchPlan) -> int:
    import yaml

    path = out / "manifest.yaml"
    doc: dict[str, Any] = {"frames": []}
    if path.exists():
        loaded = yaml.safe_load(path.read_text(encoding="utf-8"))
        if isinstance(loaded, dict) and isinstance(loaded.get("frames"), list):
            doc = loaded
    for name in names:
        doc["frames"].append(
            {
                "file": name,
                "distance_m": plan.distance_m,
                "tilt_deg": plan.tilt_deg,
                "tilt_azimuth_deg": plan.tilt_azimuth_deg,
            }
        )
    write_atomic(path, yaml.safe_dump(doc, sort_keys=False).encode())
    return len(names)
