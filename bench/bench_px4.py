"""Real PX4 SITL against the in-process autopilot on the same scenarios (docs/px4.md).

For each case it runs ``qr01 sim px4`` (PX4 SITL on the simulation) and ``qr01 simulate``
(the in-process PX4-like autopilot) with the same scenario flags, then measures from the
physics (MuJoCo's truth: truth.parquet for PX4, timeseries.parquet in process) the climb and
horizontal step responses, the descent, the touchdown speed, the tilt at rest and the mission
time, and writes ``OUT/results.json`` (and, with --plot, a comparison figure).

Cases: the thesis world (``--thesis``: the default three planes, seed 0) and ``--trials N``
campaign trials ``--trial S:i --slope-deg 0:25 --wind-mps 2`` (one random plane each, wind
up to 2 m/s). PX4 binds every interface: run this inside a loopback-only network namespace::

    ip netns exec px4ns env PYTHONPATH=src python bench/bench_px4.py \\
        --px4-bin $QR01_PX4_BIN --thesis --trials 20 --config slow.toml --out runs/bench_px4
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from qr01.campaign.stats import wilson_interval
from qr01.log.series import PHASES
from qr01.log.store import read_series

PY = sys.executable


def _run(cmd: list[str], log: Path) -> tuple[int, dict | None, float]:
    t0 = time.monotonic()
    with log.open("w") as f:
        r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=f, text=True, timeout=1800)
    wall = time.monotonic() - t0
    try:
        return r.returncode, json.loads(r.stdout), wall
    except ValueError:
        return r.returncode, None, wall


# ------------------------------------------------------------------------------ metrics


def _phase_spans(t: np.ndarray, phase: np.ndarray, target: np.ndarray, k: int = 0) -> dict:
    """First start and end time of each phase of target ``k``."""
    spans: dict[str, list[float]] = {}
    for i, name in enumerate(PHASES):
        on = np.flatnonzero((phase == i) & (target == k))
        if len(on):
            spans[name] = [float(t[on[0]]), float(t[on[-1]])]
    return spans


def _rise(t: np.ndarray, y: np.ndarray, y0: float, y1: float) -> dict[str, float | None]:
    """Step response of y from y0 to y1 over t: 10-90 % rise time, time to 90 %, overshoot
    (in y's unit, beyond y1), settling time into 5 % of the step."""
    step = y1 - y0
    frac = (y - y0) / step if abs(step) > 1e-6 else np.zeros_like(y)
    i10 = np.flatnonzero(frac >= 0.1)
    i90 = np.flatnonzero(frac >= 0.9)
    if not len(i10) or not len(i90):
        return {"rise_s": None, "t90_s": None, "overshoot_m": None, "settle_s": None}
    out_band = np.flatnonzero(np.abs(frac - 1.0) > 0.05)
    settle = float(t[out_band[-1]] - t[0]) if len(out_band) else 0.0
    return {
        "rise_s": float(t[i90[0]] - t[i10[0]]),
        "t90_s": float(t[i90[0]] - t[0]),
        "overshoot_m": float(max(0.0, (np.max(frac) - 1.0) * abs(step))),
        "settle_s": settle,
    }


def trajectory_metrics(traj: dict[str, np.ndarray], spans: dict, plane_xy: tuple) -> dict:
    """Climb, transit, descent and mission time of the first target from the truth
    ``traj`` (t, x, y, z, vz, armed) and the mission's phase spans (same clock)."""
    t = traj["t"]
    m: dict[str, Any] = {}
    if "takeoff" in spans and "transit" in spans:
        a, b = spans["takeoff"][0], spans["transit"][1]
        sel = (t >= a) & (t <= b)
        tr = (t >= spans["transit"][0]) & (t <= spans["transit"][1])
        z0, z1 = float(traj["z"][sel][0]), float(np.median(traj["z"][tr]))
        m["climb"] = _rise(t[sel], traj["z"][sel], z0, z1) | {"from_m": z0, "to_m": z1}
    if "transit" in spans:
        a = spans["transit"][0]
        b = spans.get("approach", spans["transit"])[0]
        sel = (t >= a) & (t <= b + 5.0)
        xy = np.column_stack([traj["x"][sel], traj["y"][sel]])
        goal = np.asarray(plane_xy, dtype=float)
        d0 = goal - xy[0]
        dist = float(np.linalg.norm(d0))
        u = d0 / dist if dist > 0 else np.array([1.0, 0.0])
        along = (xy - xy[0]) @ u
        cross = (xy - xy[0]) @ np.array([-u[1], u[0]])
        m["transit"] = _rise(t[sel], along, 0.0, dist) | {
            "distance_m": dist,
            "cross_track_max_m": float(np.max(np.abs(cross))),
            "phase_s": float(b - a),
        }
    if "descend" in spans:
        a, b = spans["descend"][0], spans.get("touchdown", spans["descend"])[0]
        sel = (t >= a) & (t <= b)
        m["descent"] = {
            "duration_s": float(b - a),
            "mean_rate_mps": float(-np.mean(traj["vz"][sel])) if sel.any() else None,
            "height_m": float(traj["z"][sel][0] - traj["z"][sel][-1]) if sel.any() else None,
        }
    armed = np.flatnonzero(traj["armed"] > 0.5)
    if len(armed):
        m["mission_s"] = float(t[armed[-1]] - t[armed[0]])
    return m


def px4_case_metrics(folder: Path, summary: dict, plane_xy: tuple) -> dict:
    truth = read_series(folder / "truth.parquet")
    fly = read_series(folder / "fly" / "timeseries.parquet")
    t0 = summary["fly"]["t0_wall"]
    t_px4 = np.interp(t0 + fly["t"], truth["wall"], truth["t"])
    spans = _phase_spans(t_px4, fly["phase"], fly["target"])
    m = trajectory_metrics(truth, spans, plane_xy)
    m["spans"] = spans
    return m


def sim_case_metrics(folder: Path, plane_xy: tuple) -> dict:
    s = read_series(folder / "timeseries.parquet")
    spans = _phase_spans(s["t"], s["phase"], s["target"])
    m = trajectory_metrics(s, spans, plane_xy)
    m["spans"] = spans
    return m


def landing_numbers(summary: dict) -> dict:
    o = summary["landings"][0]
    return {
        "landed": bool(o["landed"]),
        "attempted": bool(o["attempted"]),
        "correctly_refused": o.get("correctly_refused"),
        "ok": bool(o["landed"] if o["attempted"] else o.get("correctly_refused")),
        "touchdown_speed_mps": o.get("touchdown_speed_mps"),
        "tilt_at_rest_deg": o.get("tilt_at_rest_deg"),
        "slide_m": o.get("slide_m"),
        "descent_time_s": o.get("descent_time_s"),
        "est_slope_deg": o.get("est_slope_deg"),
        "failure": o.get("failure"),
    }


# ------------------------------------------------------------------------------ driver


def scenario_planes(args_case: list[str], cfg_path: str | None) -> list[dict]:
    """The planes of a case (slope, aspect, centre), as qr01 simulate builds them."""
    from qr01.cli.simulate import add_arguments, scenario_from_args

    p = argparse.ArgumentParser()
    add_arguments(p)
    sc = scenario_from_args(p.parse_args(args_case))
    return [
        {"slope_deg": pl.slope_deg, "aspect_deg": pl.aspect_deg, "centre_m": list(pl.centre_m)}
        for pl in sc.planes
    ] + [{"wind_mps": float(np.linalg.norm(sc.wind.mean_mps))}]


def run_case(name: str, case: list[str], a: argparse.Namespace, out: Path) -> dict:
    d = out / name
    d.mkdir(parents=True, exist_ok=True)
    cfg = ["--config", a.config] if a.config else []
    info = scenario_planes(case, a.config)
    planes, wind = info[:-1], info[-1]["wind_mps"]
    plane_xy = tuple(planes[0]["centre_m"][:2])
    res: dict[str, Any] = {"name": name, "args": case, "planes": planes, "wind_mps": wind}
    px4_cmd = [PY, "-m", "qr01.cli", "sim", "px4", "--px4-bin", a.px4_bin, *case, *cfg]
    px4_cmd += ["--out", str(d / "px4"), "--json"] + ([] if a.plots else ["--no-plots"])
    code, s, wall = _run(px4_cmd, d / "px4.stderr")
    res["px4"] = {"exit": code, "wall_s": wall}
    if s is not None:
        b = s.get("bridge", {})
        res["px4"] |= {
            "success": s["success"],
            "landings": [landing_numbers({"landings": [o]}) for o in s["landings"]],
            "sim_time_s": s["sim_time_s"],
            "real_time_factor": s["real_time_factor"],
            "lockstep_capacity": b.get("lockstep_capacity"),
            "missed": b.get("missed"),
            "ticks": b.get("ticks"),
            "max_answer_wait_s": b.get("max_answer_wait_s"),
            "estimate": {
                k: s.get("px4", {}).get("estimate", {}).get(k)
                for k in ("pos_rms_m", "vel_rms_mps", "pos_max_m")
            },
            "aborted": s.get("aborted"),
        }
        try:
            res["px4"]["metrics"] = px4_case_metrics(d / "px4", s, plane_xy)
        except (OSError, KeyError, ValueError, IndexError) as err:
            res["px4"]["metrics_error"] = str(err)
    sim_cmd = [PY, "-m", "qr01.cli", "simulate", *case, *cfg, "--out", str(d / "sim")]
    sim_cmd += ["--json", "--no-plots"]
    code, s, wall = _run(sim_cmd, d / "sim.stderr")
    res["sim"] = {"exit": code, "wall_s": wall}
    if s is not None:
        res["sim"] |= {
            "success": s["success"],
            "landings": [landing_numbers({"landings": [o]}) for o in s["landings"]],
            "sim_time_s": s["sim_time_s"],
            "real_time_factor": s["real_time_factor"],
        }
        try:
            res["sim"]["metrics"] = sim_case_metrics(d / "sim", plane_xy)
        except (OSError, KeyError, ValueError, IndexError) as err:
            res["sim"]["metrics_error"] = str(err)
    return res


def aggregate(cases: list[dict]) -> dict:
    """Success per autopilot with Wilson intervals; per 5-deg slope bin; medians of the
    metrics of the trials."""
    out: dict[str, Any] = {}
    for side in ("px4", "sim"):
        ok = [lnd["ok"] for c in cases for lnd in c.get(side, {}).get("landings", [])]
        k, n = sum(ok), len(ok)
        lo, hi = wilson_interval(k, n) if n else (None, None)
        bins: dict[str, Any] = {}
        for c in cases:
            for pl, lnd in zip(c["planes"], c.get(side, {}).get("landings", []), strict=False):
                b = int(pl["slope_deg"] // 5) * 5
                bins.setdefault(f"{b}-{b + 5}", []).append(lnd["ok"])
        out[side] = {
            "landed_or_rightly_refused": k,
            "planes": n,
            "wilson95": [lo, hi],
            "by_slope_deg": {
                key: {"ok": sum(v), "n": len(v), "wilson95": list(wilson_interval(sum(v), len(v)))}
                for key, v in sorted(bins.items(), key=lambda kv: float(kv[0].split("-")[0]))
            },
        }
    caps = [c["px4"].get("lockstep_capacity") for c in cases if c.get("px4", {}).get("ticks")]
    rtfs = [c["px4"].get("real_time_factor") for c in cases if c.get("px4", {}).get("ticks")]
    caps = [v for v in caps if v]
    out["lockstep"] = {
        "real_time_factor_min": min(rtfs) if rtfs else None,
        "capacity_median": float(np.median(caps)) if caps else None,
        "capacity_min": min(caps) if caps else None,
        "missed_total": sum(c["px4"].get("missed") or 0 for c in cases if "px4" in c),
        "ticks_total": sum(c["px4"].get("ticks") or 0 for c in cases if "px4" in c),
    }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--px4-bin", required=True)
    p.add_argument("--config", default=None)
    p.add_argument("--out", type=Path, default=Path("runs/bench_px4"))
    p.add_argument("--thesis", action="store_true", help="also the thesis world (seed 0)")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--campaign-seed", type=int, default=1)
    p.add_argument("--slope-deg", default="0:25")
    p.add_argument("--wind-mps", type=float, default=2.0)
    p.add_argument("--plots", action="store_true", help="figures in every PX4 run folder")
    a = p.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    cases: list[tuple[str, list[str]]] = []
    if a.thesis:
        cases.append(("thesis", ["--seed", "0"]))
    for i in range(a.trials):
        trial = f"{a.campaign_seed}:{i}"
        cases.append(
            (f"trial{i:02d}", ["--trial", trial, "--slope-deg", a.slope_deg, "--wind-mps",
                               str(a.wind_mps)])
        )  # fmt: skip
    results: list[dict] = []
    path = a.out / "results.json"
    for name, case in cases:
        t0 = time.monotonic()
        res = run_case(name, case, a, a.out)
        results.append(res)
        px4_ok = [lnd["ok"] for lnd in res.get("px4", {}).get("landings", [])]
        sim_ok = [lnd["ok"] for lnd in res.get("sim", {}).get("landings", [])]
        print(
            f"{name}: px4 {px4_ok} sim {sim_ok} ({time.monotonic() - t0:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
        doc = {"config": a.config, "cases": results, "aggregate": aggregate(results)}
        path.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc["aggregate"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
