"""The default mission's speed, as a ratio to raw MuJoCo stepping of the same model.

    .venv/bin/python bench/bench_mission.py [--repeats 3] [--out docs/bench/mission.json]

Each row is the thesis's three-plane mission (seed 0, ToF noise on), median of ``--repeats``,
and, in the same run, ``mj_step`` alone on the same model
(:func:`qr01.campaign.throughput.mj_step_real_time_factor`, the campaign's physics-limit
baseline). Until 2026-12-20 this bench timed a Python loop of single ``mj_step`` calls, 18 %
slower than ``nstep`` (17.7 against 15.0 us per step, CPU time), so ratios from before then
are that much higher. The ratio "mission / raw" is what the loop around MuJoCo costs and does
not depend on how busy the machine is as much as the raw numbers do. The time split is
measured inside the loop: physics (mj_step), sensing (ToF ray casting) and control (landing
node, autopilot, judge and time series).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from rich.console import Console
from rich.table import Table

from qr01.campaign.throughput import mj_step_real_time_factor
from qr01.config import load_config
from qr01.sim.run import run_mission
from qr01.sim.simulator import Simulator
from qr01.world import thesis_world


def raw_real_time_factor(cfg, gear: str) -> float:
    """mj_step alone on the mission's model at its start (simulated s per wall s)."""
    return mj_step_real_time_factor(Simulator(cfg, thesis_world(0), gear))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("docs/bench/mission.json"))
    args = ap.parse_args()
    cfg = load_config()
    table = Table(title="default mission (3 planes), median of repeats")
    cols = ("gear", "sim s", "wall s", "RTF", "raw mj_step RTF", "mission / raw")
    for col in (*cols, "physics %", "sensing %", "control %", "control us/tick", "landed"):
        table.add_column(col, justify="right")
    out = {}
    for gear in ("linkage", "kinematic"):
        runs, raws = [], []
        for _ in range(args.repeats):  # interleaved, so that load hits both alike
            runs.append(run_mission(cfg, thesis_world(0), gear))
            raws.append(raw_real_time_factor(cfg, gear))
        best = sorted(runs, key=lambda r: r.wall_time_s)[len(runs) // 2]
        total = sum(best.time_split_s.values())
        pct = {k: 100 * v / total for k, v in best.time_split_s.items()}
        rtf = statistics.median(r.real_time_factor for r in runs)
        raw = statistics.median(raws)
        ticks = best.sim_time_s * cfg.autopilot.control_hz
        control_us = 1e6 * best.time_split_s["control"] / ticks
        landed = sum(o.landed for o in best.landings)
        table.add_row(
            gear,
            f"{best.sim_time_s:.1f}",
            f"{best.wall_time_s:.2f}",
            f"{rtf:.1f}",
            f"{raw:.0f}",
            f"{rtf / raw:.3f}",
            f"{pct['physics']:.0f}",
            f"{pct['sensing']:.0f}",
            f"{pct['control']:.0f}",
            f"{control_us:.1f}",
            f"{landed}/3",
        )
        out[gear] = {
            "real_time_factor": rtf,
            "raw_mj_step_real_time_factor": raw,
            "ratio_to_raw": rtf / raw,
            "sim_time_s": best.sim_time_s,
            "wall_time_s": best.wall_time_s,
            "time_split_pct": pct,
            "control_us_per_tick": control_us,
            "landed": landed,
        }
    Console().print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
