"""Dead-reckoning over the blind phase of vision-model landings: QR01's estimator against
PX4's EKF2 on the same campaign trials.

    .venv/bin/python bench/bench_blind_drift.py --trials 0:6,0:40,0:41,0:60 \\
        [--slope-deg 0:25] [--wind-mps 2] [--px4-runs DIR] [--run-px4 --instance 7]
        [--replay] [--imu-seeds N] [--json] [--out docs/bench/blind_drift.json]

docs/bench/blind_drift.json: ``--trials 0:1,...,0:17,0:40,0:41,0:60 --px4-runs DIR --replay
--imu-seeds 5`` (20 trials; PX4 runs at ``--speed 3``, instance 7; docs/localization.md).

For every trial the in-process run is flown here (``run_mission``, ``--localization
vision-model``, the very scenario of ``qr01 simulate --trial S:I``); the PX4 run is read
from ``DIR/px4-S_I`` (a ``qr01 sim px4 --trial S:I --slope-deg A:B --wind-mps W
--localization vision-model --out DIR/px4-S_I`` folder: its ``truth.parquet`` and
``px4.ulg``). ``--run-px4`` makes the missing ones first, one at a time (run this script
inside a network namespace with only loopback then, as ``qr01 sim px4`` requires).
``--replay`` also runs QR01's estimator on each PX4 run's own sensor data (``qr01@px4``:
the same inputs as EKF2, so only the filters differ); ``--imu-seeds N`` flies every trial
N more times in process with other IMU noise draws (``qr01/imuK``: the same flight
conditions, another realisation of the noise that the blind phase integrates).

The blind phase runs from the last vision fix before the touchdown (the start of the
longest gap between fixes while flying: the camera loses the tags over the plain plane) to
the touchdown, found in MuJoCo's truth: the first instant after the fix and after the
mission entered its descend phase at which the vertical speed is above -0.03 m/s once the
descent (faster than 0.1 m/s down) has begun. ``hover s`` is the part of it before the
descent started (the mission still aligning over the plane).
Over it, against the truth: the horizontal position error at the fix and at the touchdown
and their difference (the drift), the largest horizontal velocity error, and the tilt error
(the angle between the true and the estimated body z axis) at the fix and its mean.

In process the estimate is the odometry the landing node flies on, at the mission rate; on
PX4 EKF2's ``vehicle_local_position`` and ``vehicle_attitude`` (output predictor), and the
fixes are ``vehicle_visual_odometry`` (what the bridge sent, valid poses only).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qr01.config import VehicleConfig, load_config
from qr01.ports import MissionRecord, RunObserver

Array = NDArray[np.float64]
#: Touchdown: the first instant with the true vertical speed above this (m/s) ...
TOUCHDOWN_VZ_MPS = -0.03
#: ... once the vehicle has descended faster than this since the fix (m/s).
DESCENT_VZ_MPS = -0.1
#: ``--imu-seeds``: the first entropy word of the IMU noise generators.
IMU_SEED_TAG = 1234


@dataclass
class Track:
    """Estimate and truth at common instants, world ENU, body FLU; ``fixes``: times of valid
    vision poses (s); ``descents``: when the mission entered its descend phase (s)."""

    t: Array
    est_p: Array
    est_v: Array
    est_q: Array
    true_p: Array
    true_v: Array
    true_q: Array
    fixes: Array
    descents: Array


class _Recorder(RunObserver):
    """The node's odometry beside the truth at every mission tick."""

    def __init__(self) -> None:
        self.rows: list[list[float]] = []
        self.fixes: list[float] = []
        self.descents: list[float] = []
        self._phase = ""

    def on_record(self, rec: MissionRecord) -> None:
        odom, truth, t = rec.odom, rec.truth, rec.time_s
        pose = truth.pose
        est = [*odom.position_m, *odom.velocity_mps, *odom.quat_wxyz]
        self.rows.append([t, *est, *pose.position_m, *pose.velocity_mps, *pose.quat_wxyz])
        if truth.vision is not None and truth.vision.valid:
            self.fixes.append(float(truth.vision.time_s))
        if rec.status.phase == "descend" and self._phase != "descend":
            self.descents.append(t)
        self._phase = rec.status.phase

    def track(self) -> Track:
        a = np.asarray(self.rows, dtype=float)
        return Track(
            a[:, 0], a[:, 1:4], a[:, 4:7], a[:, 7:11], a[:, 11:14], a[:, 14:17], a[:, 17:21],
            np.asarray(self.fixes, dtype=float), np.asarray(self.descents, dtype=float),
        )  # fmt: skip


def in_process(
    cfg: VehicleConfig, trial: str, slope: str, wind: float, imu_seed: int | None = None
) -> Track:
    """Fly the trial in process on vision-model and record it. ``imu_seed``: draw the IMU's
    noise from ``default_rng([IMU_SEED_TAG, imu_seed])`` instead of the scenario's stream
    (the same flight conditions, another noise realisation: a patch of this measurement,
    not an option of the simulator)."""
    from qr01.campaign.scenarios import trial_scenario
    from qr01.sim import sensors
    from qr01.sim.run import run_mission

    rec = _Recorder()
    scenario = trial_scenario(trial, slope, wind)
    init = sensors.ImuModel.__init__
    if imu_seed is not None:

        def seeded(self: Any, noise: Any, rng: Any, enabled: bool = True) -> None:
            init(self, noise, np.random.default_rng([IMU_SEED_TAG, imu_seed]), enabled)

        sensors.ImuModel.__init__ = seeded  # type: ignore[method-assign]
    try:
        run_mission(cfg, scenario, observers=[rec], localization="vision-model")
    finally:
        sensors.ImuModel.__init__ = init  # type: ignore[method-assign]
    return rec.track()


def px4_track(cfg: VehicleConfig, folder: Path) -> Track:
    """EKF2's estimate and MuJoCo's truth from a ``qr01 sim px4`` run folder."""
    import pyarrow.parquet as pq

    from qr01.hw.frames import quat_ned_frd_to_enu_flu
    from qr01.log.ulog import interp_columns, load_ulog
    from qr01.sim.px4_estimate import estimate_vs_truth

    d = pq.read_table(folder / "truth.parquet").to_pydict()
    truth = {k: np.asarray(v, dtype=float) for k, v in d.items()}
    ulog = load_ulog(
        folder / "px4.ulg",
        ["vehicle_local_position", "vehicle_attitude", "vehicle_visual_odometry"],
    )
    ev = estimate_vs_truth(cfg, ulog, truth)
    t = ev["t"]
    att = ulog.topics["vehicle_attitude"]
    q_ned = np.column_stack([att[f"q[{i}]"] for i in range(4)])
    q_enu = np.array([quat_ned_frd_to_enu_flu(q) for q in q_ned])
    est_q = _unit(interp_columns(att["t"], _same_hemisphere(q_enu), t))
    tq = np.column_stack([truth[k] for k in ("qw", "qx", "qy", "qz")])
    true_q = _unit(interp_columns(truth["t"], _same_hemisphere(tq), t))
    return Track(
        t, ev["est_pos"], ev["est_vel"], est_q, ev["true_pos"], ev["true_vel"], true_q,
        ulog.topics["vehicle_visual_odometry"]["t"], _px4_descents(folder),
    )  # fmt: skip


def _px4_descents(folder: Path) -> Array:
    """When the mission of a PX4 run entered its descend phase, on PX4's clock (s): its
    series counts from the mission's start, ``t0_sim`` of the summary's ``fly``."""
    import pyarrow.parquet as pq

    from qr01.log.series import PHASES

    t0 = json.loads((folder / "summary.json").read_text())["fly"]["t0_sim"]
    d = pq.read_table(folder / "fly" / "timeseries.parquet", columns=["t", "phase"]).to_pydict()
    code = PHASES.index("descend")
    ph = np.asarray(d["phase"], dtype=float)
    start = np.flatnonzero((ph == code) & (np.r_[np.nan, ph[:-1]] != code))
    return np.asarray(d["t"], dtype=float)[start] + t0


def replay(cfg: VehicleConfig, folder: Path, est_cfg: Any = None) -> Track:
    """QR01's estimator on the very sensor data EKF2 had in a ``qr01 sim px4`` run: the
    ULog's ``sensor_combined`` (250 Hz), ``vehicle_air_data`` (baro) and
    ``vehicle_visual_odometry`` (the vision poses the bridge sent, PX4's local frame: the
    start pose is its origin; the logger drops about 3 % of the IMU samples, integrated
    across as one longer sample, which costs a few mrad of attitude in fast turns), zero
    velocity while ``vehicle_land_detected`` says landed, as
    :class:`qr01.sim.navigation.Navigation` feeds it; started at the true start pose. Only
    the filters differ then, not the flights."""
    import pyarrow.parquet as pq

    from qr01.hw.frames import frd_to_flu, ned_to_enu, quat_ned_frd_to_enu_flu
    from qr01.log.ulog import interp_columns, load_ulog
    from qr01.px4like.estimator import Estimator
    from qr01.sim.navigation import BARO_FUSION_HZ, ZERO_VELOCITY_HZ

    d = pq.read_table(folder / "truth.parquet").to_pydict()
    truth = {k: np.asarray(v, dtype=float) for k, v in d.items()}
    topics = ["sensor_combined", "vehicle_air_data", "vehicle_visual_odometry",
              "vehicle_land_detected"]  # fmt: skip
    u = load_ulog(folder / "px4.ulg", topics).topics
    imu, baro, vo, land = (u[k] for k in topics)
    p0 = np.array([truth[k][0] for k in ("x", "y", "z")])
    q0 = np.array([truth[k][0] for k in ("qw", "qx", "qy", "qz")])
    acc = frd_to_flu(np.column_stack([imu[f"accelerometer_m_s2[{i}]"] for i in range(3)]).T).T
    gyr = frd_to_flu(np.column_stack([imu[f"gyro_rad[{i}]"] for i in range(3)]).T).T
    # the logger drops about 3 % of the samples: the time since the previous logged one
    # integrates across a gap (gyro_integral_dt is one sample's)
    dt = np.r_[imu["gyro_integral_dt"][0] * 1e-6, np.diff(imu["t"])]
    ev_t = vo["timestamp_sample"] * 1e-6
    ev_p = ned_to_enu(np.column_stack([vo[f"position[{i}]"] for i in range(3)]).T).T + p0
    ev_q = [quat_ned_frd_to_enu_flu([vo[f"q[{i}]"][k] for i in range(4)]) for k in range(len(ev_t))]
    pv = np.column_stack([vo[f"position_variance[{i}]"] for i in (1, 0, 2)])
    av = np.column_stack([vo[f"orientation_variance[{i}]"] for i in (1, 0, 2)])
    landed = interp_columns(land["t"], land["landed"][:, None], imu["t"])[:, 0] > 0.5
    est = Estimator(est_cfg or cfg.estimator, 1.0 / float(np.median(dt)))
    est.initialize(float(imu["t"][0]), p0, q0)
    j_ev = j_baro = 0
    next_baro = next_rest = -math.inf
    rows = []
    for k in range(1, len(imu["t"])):
        t = float(imu["t"][k])
        est.predict(float(dt[k]), tuple(acc[k]), tuple(gyr[k]))
        while j_baro < len(baro["t"]) and baro["t"][j_baro] <= t:
            if baro["t"][j_baro] >= next_baro:
                next_baro = baro["t"][j_baro] + 1.0 / BARO_FUSION_HZ
                h = float(baro["baro_alt_meter"][j_baro]) - cfg.px4.home_alt_m
                est.fuse_height("baro", h, est.cfg.baro_noise_m)
            j_baro += 1
        if landed[k] and t >= next_rest:
            next_rest = t + 1.0 / ZERO_VELOCITY_HZ
            est.fuse_zero_velocity()
        while j_ev < len(ev_t) and ev_t[j_ev] <= t:
            cov = np.diag(np.r_[pv[j_ev], av[j_ev]])
            est.fuse_vision(ev_p[j_ev], ev_q[j_ev], cov, t)
            j_ev += 1
        if k % 5 == 0:
            rows.append([t, *est.p, *est.v, *est.q])
    a = np.asarray(rows)
    tt = a[:, 0]
    true_p = interp_columns(truth["t"], np.column_stack([truth[c] for c in ("x", "y", "z")]), tt)
    true_v = interp_columns(truth["t"], np.column_stack([truth[c] for c in ("vx", "vy", "vz")]), tt)
    tq = np.column_stack([truth[c] for c in ("qw", "qx", "qy", "qz")])
    true_q = _unit(interp_columns(truth["t"], _same_hemisphere(tq), tt))
    return Track(
        tt, a[:, 1:4], a[:, 4:7], a[:, 7:11], true_p, true_v, true_q, vo["t"], _px4_descents(folder)
    )


def _same_hemisphere(q: Array) -> Array:
    """Quaternions with consecutive signs alike, so that interpolating them is meaningful."""
    q = q.copy()
    for i in range(1, len(q)):
        if q[i] @ q[i - 1] < 0.0:
            q[i] = -q[i]
    return q


def _unit(q: Array) -> Array:
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _body_z(q: Array) -> Array:
    """World direction of body z for quaternions (n, 4) (w, x, y, z)."""
    w, x, y, z = q.T
    return np.column_stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def blind_window(tr: Track) -> tuple[float, float, float]:
    """(last fix, descent start, touchdown) in s: the start of the longest gap between fixes
    while the vehicle flew; the mission's descend phase that the vehicle is in then or enters
    next; the touchdown after both from the truth (module docstring)."""
    f = np.sort(tr.fixes)
    if len(f) < 2:
        raise ValueError("fewer than two vision fixes")
    gaps = np.diff(np.r_[f, tr.t[-1]])
    t_fix = float(f[int(np.argmax(gaps))])
    before, later = tr.descents[tr.descents <= t_fix], tr.descents[tr.descents > t_fix]
    if not len(before) and not len(later):
        raise ValueError("the mission never descended")
    t_down = float(before[-1] if len(before) else later[0])
    after = tr.t > max(t_fix, t_down)
    vz = tr.true_v[after, 2]
    descending = np.minimum.accumulate(vz) < DESCENT_VZ_MPS
    hit = np.flatnonzero(descending & (vz > TOUCHDOWN_VZ_MPS))
    if not len(hit):
        raise ValueError("no touchdown after the last fix")
    return t_fix, t_down, float(tr.t[after][hit[0]])


def blind_metrics(tr: Track) -> dict[str, float]:
    """The blind phase's numbers (module docstring): m, m/s, mrad, s."""
    t_fix, t_down, t_td = blind_window(tr)
    k = (tr.t >= t_fix) & (tr.t <= t_td)
    dp = (tr.est_p - tr.true_p)[k, :2]
    dv = (tr.est_v - tr.true_v)[k, :2]
    cos = np.clip(np.sum(_body_z(tr.est_q[k]) * _body_z(tr.true_q[k]), axis=1), -1.0, 1.0)
    tilt = np.arccos(cos) * 1e3
    dur = t_td - t_fix
    drift = float(np.linalg.norm(dp[-1] - dp[0]))
    z = tr.true_p[k, 2]
    hover = max(0.0, t_down - t_fix)
    return {
        "hover_s": hover,
        "t_fix_s": t_fix,
        "blind_s": dur,
        "z_fix_m": float(z[0]),
        "descent_m": float(z[0] - z[-1]),
        "pos_err_fix_m": float(np.linalg.norm(dp[0])),
        "pos_err_td_m": float(np.linalg.norm(dp[-1])),
        "drift_m": drift,
        "drift_rate_mps": drift / dur if dur > 0 else math.nan,
        "vel_err_fix_mps": float(np.linalg.norm(dv[0])),
        "vel_err_max_mps": float(np.max(np.linalg.norm(dv, axis=1))),
        "tilt_err_fix_mrad": float(tilt[0]),
        "tilt_err_mean_mrad": float(np.mean(tilt)),
    }


def run_px4(trial: str, slope: str, wind: float, out: Path, instance: int | None) -> None:
    """``qr01 sim px4`` for the trial into ``out`` (needs ``$QR01_PX4_BIN``)."""
    cmd = [sys.executable, "-m", "qr01", "sim", "px4", "--trial", trial, "--slope-deg", slope,
           "--wind-mps", str(wind), "--localization", "vision-model", "--speed", "3",
           "--no-plots", "--out", str(out)]  # fmt: skip
    if instance is not None:
        cmd += ["--instance", str(instance)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


COLUMNS = [
    ("blind_s", "blind s", ".2f"),
    ("hover_s", "hover s", ".2f"),
    ("z_fix_m", "z fix", ".2f"),
    ("descent_m", "down m", ".2f"),
    ("pos_err_fix_m", "|dp| fix", ".3f"),
    ("pos_err_td_m", "|dp| td", ".3f"),
    ("drift_m", "drift m", ".3f"),
    ("drift_rate_mps", "m/s", ".3f"),
    ("vel_err_fix_mps", "|dv| fix", ".3f"),
    ("vel_err_max_mps", "|dv| max", ".3f"),
    ("tilt_err_fix_mrad", "tilt fix", ".1f"),
    ("tilt_err_mean_mrad", "tilt mean", ".1f"),
]


def _table(rows: list[dict[str, Any]]) -> str:
    head = f"{'trial':>6} {'who':>9} " + " ".join(f"{h:>9}" for _, h, _ in COLUMNS)
    lines = [head]
    for r in rows:
        cells = " ".join(
            f"{r[k]:>9{fmt}}" if isinstance(r.get(k), float) else f"{'-':>9}"
            for k, _, fmt in COLUMNS
        )
        lines.append(f"{r['trial']:>6} {r['who']:>9} {cells}")
    group = {
        r["who"]: r["who"].split("/imu")[0] + ("/imu*" if "/imu" in r["who"] else "") for r in rows
    }
    for who in sorted(set(group.values())):
        sel = [r for r in rows if group[r["who"]] == who and "drift_m" in r]
        if sel:
            med = {k: float(np.median([r[k] for r in sel])) for k, _, _ in COLUMNS}
            cells = " ".join(f"{med[k]:>9{fmt}}" for k, _, fmt in COLUMNS)
            lines.append(f"{'median':>6} {who:>9} {cells}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", default="0:6,0:40,0:41,0:60")
    ap.add_argument("--slope-deg", default="0:25")
    ap.add_argument("--wind-mps", type=float, default=2.0)
    ap.add_argument("--px4-runs", type=Path, help="folder of px4-S_I run folders")
    ap.add_argument("--run-px4", action="store_true", help="make the missing PX4 runs")
    ap.add_argument("--instance", type=int, help="PX4 instance for --run-px4")
    ap.add_argument("--no-in-process", action="store_true")
    ap.add_argument("--replay", action="store_true", help="QR01's estimator on PX4's sensor data")
    ap.add_argument("--imu-seeds", type=int, default=0, help="N more in-process flights each")
    ap.add_argument("--config", type=Path)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", type=Path, help="also write the rows as JSON (docs/bench/...)")
    a = ap.parse_args(argv)
    cfg = load_config(a.config) if a.config else load_config()
    rows: list[dict[str, Any]] = []
    for trial in a.trials.split(","):
        for who, track in _tracks(cfg, trial, a):
            rows.append({"trial": trial, "who": who, **_safe(blind_metrics, track)})
            if not a.json:
                print(_table(rows[-1:]).split("\n")[1], flush=True)
    print(json.dumps(rows, indent=1) if a.json else _table(rows))
    if a.out is not None:
        a.out.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


def _tracks(cfg: VehicleConfig, trial: str, a: argparse.Namespace) -> list[tuple[str, Track]]:
    """The trial's tracks the flags ask for: (who, track)."""
    out = []
    if not a.no_in_process:
        out.append(("qr01", in_process(cfg, trial, a.slope_deg, a.wind_mps)))
        for k in range(1, a.imu_seeds + 1):
            out.append((f"qr01/imu{k}", in_process(cfg, trial, a.slope_deg, a.wind_mps, k)))
    if a.px4_runs is None:
        return out
    folder = a.px4_runs / f"px4-{trial.replace(':', '_')}"
    if a.run_px4 and not (folder / "px4.ulg").is_file():
        run_px4(trial, a.slope_deg, a.wind_mps, folder, a.instance)
    if (folder / "px4.ulg").is_file():
        out.append(("ekf2", px4_track(cfg, folder)))
        if a.replay:
            out.append(("qr01@px4", replay(cfg, folder)))
    return out


def _safe(fn: Any, tr: Track) -> dict[str, Any]:
    try:
        return dict(fn(tr))
    except ValueError as err:
        return {"error": str(err)}


if __name__ == "__main__":
    sys.exit(main())
