"""Paired campaigns side by side: the same seeds flown in process and on real PX4 SITL.

    python bench/campaign_pairs.py IN_PROCESS_DIR PX4_DIR [MORE_DIRS ...] [--pairs] [--json]

Each folder is a ``qr01 campaign`` folder (its ``trials/``, so also one still running). For
every campaign: success
with its Wilson 95 % interval, tilt at rest, touchdown speed, mission time and descent time
(median, p95 and max over the trials that landed), the slope estimate's error, and the
real-time factor of PX4 trials; then, for the first folder against each other one, the trials
both share and where their outcomes differ (with the failures' reasons).

Mission time is the simulated time from the start of the mission to the end of the run: in
process the whole run (``sim_time_s``); on PX4 the run less PX4's boot and EKF2 alignment
before it was ready for takeoff (``sim_time_s - mission_start_s``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from qr01.campaign.stats import wilson_interval
from qr01.campaign.store import SCHEMA, TRIALS_DIR


def _rows(folder: Path) -> dict[int, dict[str, Any]]:
    """The finished rows of a campaign folder, also while it runs (its trial files; the
    store's lock is not taken)."""
    rows = {}
    for path in sorted((folder / TRIALS_DIR).glob("trial-*.parquet")):
        for r in pq.read_table(path, schema=SCHEMA).to_pylist():
            rows[r["trial"]] = r
    return rows


def _label(folder: Path, rows: dict[int, dict[str, Any]]) -> str:
    r = next(iter(rows.values()))
    who = "PX4 SITL" if r.get("autopilot") == "px4" else "in-process"
    return f"{who}, {r['localization']} ({folder.name})"


def mission_time_s(r: dict[str, Any]) -> float | None:
    """Simulated mission time of a row (s), see the module docstring."""
    if r["sim_time_s"] is None:
        return None
    return r["sim_time_s"] - (r.get("mission_start_s") or 0.0)


def _stat(values: list[float | None]) -> str:
    v = np.array([x for x in values if x is not None], float)
    if not v.size:
        return "-"
    return f"{np.median(v):.2f} / {np.percentile(v, 95):.2f} / {v.max():.2f}"


def campaign_stats(rows: dict[int, dict[str, Any]]) -> dict[str, str]:
    """The side-by-side entries of one campaign."""
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows.values())
    lo, hi = wilson_interval(k, n)
    landed = [r for r in rows.values() if r["landed"]]
    rtf = [r.get("real_time_factor") for r in rows.values()]
    slope_err = [abs(r["slope_error_deg"]) for r in landed if r["slope_error_deg"] is not None]
    return {
        "success": f"{k}/{n} ({100 * k / n:.1f} %)",
        "Wilson 95 %": f"{100 * lo:.1f}-{100 * hi:.1f} %",
        "tilt at rest [deg]": _stat([r["tilt_at_rest_deg"] for r in landed]),
        "touchdown speed [m/s]": _stat([r["touchdown_speed_mps"] for r in landed]),
        "mission time [s]": _stat([mission_time_s(r) for r in landed]),
        "descent start to touchdown [s]": _stat([r["descent_time_s"] for r in landed]),
        "abs slope estimate error [deg]": _stat(slope_err),  # type: ignore[arg-type]
        "real-time factor (PX4 lockstep)": _stat(rtf) if any(x is not None for x in rtf) else "-",
    }


def differences(a: dict[int, dict[str, Any]], b: dict[int, dict[str, Any]]) -> list[str]:
    """Lines on the trials both campaigns flew whose outcomes differ."""
    both = sorted(set(a) & set(b))
    out = [f"{len(both)} paired trials"]
    for i in both:
        if bool(a[i]["success"]) != bool(b[i]["success"]):
            ra, rb = a[i], b[i]
            out.append(
                f"trial {i} (slope {ra['slope_deg']:.1f} deg, wind {ra['wind_mps']:.2f} m/s): "
                f"{'ok' if ra['success'] else ra['failure']} | "
                f"{'ok' if rb['success'] else rb['failure']}"
            )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--json", action="store_true", help="print the entries as JSON")
    ap.add_argument(
        "--pairs",
        action="store_true",
        help="compare folders 1 with 2, 3 with 4, ... (default: the first with each other)",
    )
    args = ap.parse_args(argv)
    runs = [_rows(f) for f in args.folders]
    labels = [_label(f, r) for f, r in zip(args.folders, runs, strict=True)]
    stats = [campaign_stats(r) for r in runs]
    if args.json:
        print(json.dumps(dict(zip(labels, stats, strict=True)), indent=1))
        return 0
    print("| (median / p95 / max over landed trials) | " + " | ".join(labels) + " |")
    print("|---|" + "---:|" * len(labels))
    for key in stats[0]:
        print(f"| {key} | " + " | ".join(s[key] for s in stats) + " |")
    pairs = (
        [(k, k + 1) for k in range(0, len(runs) - 1, 2)]
        if args.pairs
        else [(0, k) for k in range(1, len(runs))]
    )
    for a, b in pairs:
        print(f"\n{labels[a]} against {labels[b]}:")
        for line in differences(runs[a], runs[b]):
            print(f"- {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
