"""The time series of a run (``timeseries.parquet``), recorded from port messages.

:class:`SeriesRecorder` is a :class:`~qr01.ports.RunObserver`: every loop (simulation, the
stand-in, a real flight) feeds it the same messages at the mission rate, plus the
:class:`~qr01.ports.RecordTruth` of what only that loop knows (the simulator's true servo
angle and pose; on a real vehicle, the armed state and the plane it was given).
Columns a loop cannot fill are NaN. Angles in degrees where the name says so (this is an edge:
plots and Parquet), radians otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from qr01.control.mission import Phase
from qr01.ports import MissionRecord, RecordTruth, RunObserver

PHASES = [p.value for p in Phase]

COLUMNS = (
    "t",
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "yaw",
    "tilt_deg",
    "yaw_sp",
    "yaw_target",
    "servo_target",
    "servo_actual",
    "leg_left",
    "leg_right",
    "pad_distance_est",
    "est_slope_deg",
    "est_aspect_deg",
    "true_slope_deg",
    "true_aspect_deg",
    "n_valid",
    "phase",
    "target",
    "armed",
    "thrust_n",
    # what the vehicle flew on is x..tilt_deg (the odometry the node saw); the truth beside
    # it when the loop knows it (simulation with an estimator), and the estimate's 1-sigma
    "true_x",
    "true_y",
    "true_z",
    "true_vx",
    "true_vy",
    "true_vz",
    "true_yaw",
    "est_sd_x",
    "est_sd_y",
    "est_sd_z",
    "vision_valid",
    "vision_tags",
)


def column_arrays(cols: Mapping[str, Sequence[float]]) -> dict[str, np.ndarray]:
    """Growing columns as float arrays of one length, shape (n,) each.

    A signal raises KeyboardInterrupt between any two bytecodes, so a run stopped by Ctrl-C or
    SIGTERM can leave its last row appended to some columns only; that row is dropped here,
    so that an interrupted run still writes a valid table with every whole row.
    """
    n = min((len(v) for v in cols.values()), default=0)
    return {c: np.asarray(v[:n], dtype=float) for c, v in cols.items()}


def _nan(v: float | None) -> float:
    return math.nan if v is None else float(v)


def _truth_columns(truth: RecordTruth) -> dict[str, float]:
    """The columns a :class:`~qr01.ports.RecordTruth` fills (those it leaves None stay NaN)."""
    cols = {
        "armed": float(truth.armed),
        "true_slope_deg": truth.plane_slope_deg,
        "true_aspect_deg": truth.plane_aspect_deg,
        "servo_actual": _nan(truth.servo_actual_rad),
        "leg_left": _nan(truth.leg_left_rad),
        "leg_right": _nan(truth.leg_right_rad),
        "thrust_n": _nan(truth.thrust_n),
    }
    if truth.pose is not None:
        p, v = truth.pose.position_m, truth.pose.velocity_mps
        cols.update(true_x=p[0], true_y=p[1], true_z=p[2], true_vx=v[0], true_vy=v[1])
        cols.update(true_vz=v[2], true_yaw=truth.pose.yaw_rad)
    if truth.position_sd_m is not None:
        sx, sy, sz = truth.position_sd_m
        cols.update(est_sd_x=sx, est_sd_y=sy, est_sd_z=sz)
    if truth.vision is not None:
        cols.update(vision_valid=float(truth.vision.valid), vision_tags=truth.vision.n_tags)
    return cols


class SeriesRecorder(RunObserver):
    """Time series at the mission rate, as growing columns.

    The :class:`~qr01.ports.RecordTruth` fills ``armed``, ``true_slope_deg``,
    ``true_aspect_deg``, and when the loop knows them ``servo_target`` (the command as the
    actuator clipped it), ``servo_actual``, ``leg_left``, ``leg_right`` and ``thrust_n``; with
    an estimator the true pose ``true_x`` .. ``true_yaw`` (the odometry's columns are then the
    estimate), the estimate's position sds ``est_sd_x/y/z`` and the camera's
    ``vision_valid`` / ``vision_tags`` since the last row. The rest stays NaN.
    """

    def __init__(self) -> None:
        self.cols: dict[str, list[float]] = {c: [] for c in COLUMNS}

    def on_record(self, rec: MissionRecord) -> None:
        """Append one row."""
        t, odom, status, leg, truth = rec.time_s, rec.odom, rec.status, rec.leg, rec.truth
        p, v = odom.position_m, odom.velocity_mps
        n_targets = max(1, status.n_targets)
        row = {
            "t": t,
            "x": p[0],
            "y": p[1],
            "z": p[2],
            "vx": v[0],
            "vy": v[1],
            "vz": v[2],
            "yaw": odom.yaw_rad,
            "tilt_deg": math.degrees(odom.tilt_rad),
            "yaw_sp": _nan(status.yaw_setpoint_rad),
            "yaw_target": _nan(leg.yaw_target_rad if leg else None),
            "servo_target": _nan(
                truth.servo_target_rad
                if truth.servo_target_rad is not None
                else (leg.servo_target_rad if leg else None)
            ),
            "pad_distance_est": _nan(leg.pad_distance_m if leg else None),
            "est_slope_deg": _nan(leg.slope_deg if leg else None),
            "est_aspect_deg": _nan(leg.aspect_deg if leg else None),
            "n_valid": leg.estimate.n_valid if leg else 0,
            "phase": PHASES.index(status.phase),
            "target": min(status.target_index, n_targets - 1),
            **_truth_columns(truth),
        }
        for c in COLUMNS:
            self.cols[c].append(float(row[c]) if c in row else math.nan)

    def arrays(self) -> dict[str, np.ndarray]:
        """The columns as float arrays (whole rows only: :func:`column_arrays`)."""
        return column_arrays(self.cols)
