"""Campaign trials flown on vision-model and on vision-render, the same seeds: does the fast
model stand in for the rendered path in flight?

    PYTHONPATH=src .venv/bin/python bench/bench_vision_flights.py --trials 0-11 [--seed 0]
        [--out docs/bench/vision_flights.json]

Per trial of ``qr01 campaign --seed S --slope-deg 0:25``: landed or not, the share of camera
frames that gave a pose, the largest horizontal estimate-minus-truth distance while armed,
and the wall time. vision-render takes about a minute of wall time per trial; run two of these
on two cores with disjoint ``--trials`` (e.g. 0,2,4 and 1,3,5) and merge.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from qr01.campaign.scenarios import trial_scenario
from qr01.config import load_config
from qr01.sim.run import run_mission


def _indices(text: str) -> list[int]:
    if "-" in text:
        lo, hi = (int(v) for v in text.split("-"))
        return list(range(lo, hi + 1))
    return [int(v) for v in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", default="0-11", help="A-B or a comma list")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/bench/vision_flights.json"))
    args = ap.parse_args()
    cfg = load_config()
    rows = []
    for i in _indices(args.trials):
        sc = trial_scenario(f"{args.seed}:{i}", "0:25", 0.0)
        row: dict = {"trial": i}
        for mode in ("vision-model", "vision-render"):
            t0 = time.perf_counter()
            r = run_mission(cfg, sc, "linkage", localization=mode)
            s = r.series
            err = np.hypot(s["x"] - s["true_x"], s["y"] - s["true_y"])
            air = s["armed"] > 0.5
            loc = r.localization or {}
            row[mode] = {
                "landed": r.landings[0].landed,
                "failure": r.landings[0].failure,
                "pose_frac": loc.get("camera_poses", 0) / max(1, loc.get("camera_frames", 0)),
                "err_max_m": float(np.nanmax(err[air])) if air.any() else None,
                "wall_s": time.perf_counter() - t0,
                "sim_s": r.sim_time_s,
            }
        rows.append(row)
        print(json.dumps(row), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
