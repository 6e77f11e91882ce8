"""The default mission's speed: real-time factor in both gear modes and where the time goes.

    .venv/bin/python bench/bench_mission.py [--repeats 3] [--out docs/bench/mission.json]

Each row is the thesis's three-plane mission (seed 0, ToF noise on), median of ``--repeats``.
The time split is measured inside the loop: physics (mj_step), sensing (ToF ray casting) and
control (perception, leg controller, mission, autopilot, logging).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from rich.console import Console
from rich.table import Table

from qr01.config import load_config
from qr01.sim.run import run_mission
from qr01.world import thesis_world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("docs/bench/mission.json"))
    args = ap.parse_args()
    cfg = load_config()
    table = Table(title="default mission (3 planes), median of repeats")
    for col in (
        "gear",
        "sim s",
        "wall s",
        "real-time factor",
        "physics %",
        "sensing %",
        "control %",
        "landed",
    ):
        table.add_column(col, justify="right")
    out = {}
    for gear in ("linkage", "kinematic"):
        runs = [run_mission(cfg, thesis_world(0), gear) for _ in range(args.repeats)]
        best = sorted(runs, key=lambda r: r.wall_time_s)[len(runs) // 2]
        total = sum(best.time_split_s.values())
        pct = {k: 100 * v / total for k, v in best.time_split_s.items()}
        rtf = statistics.median(r.real_time_factor for r in runs)
        landed = sum(o.landed for o in best.landings)
        table.add_row(
            gear,
            f"{best.sim_time_s:.1f}",
            f"{best.wall_time_s:.2f}",
            f"{rtf:.1f}",
            f"{pct['physics']:.0f}",
            f"{pct['sensing']:.0f}",
            f"{pct['control']:.0f}",
            f"{landed}/3",
        )
        out[gear] = {
            "real_time_factor": rtf,
            "sim_time_s": best.sim_time_s,
            "wall_time_s": best.wall_time_s,
            "time_split_pct": pct,
            "landed": landed,
        }
    Console().print(table)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
