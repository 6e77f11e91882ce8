"""Campaign throughput: trials per minute with 1..K local workers, and on a local Ray cluster.

    .venv/bin/python bench/bench_campaign.py [--trials 20] [--gear linkage] [--out FILE.json]

Each row runs the same fresh campaign (seed 0, slopes 0-25 deg, wind up to 3 m/s, ToF noise
on) into a temporary folder and reports the campaign's own ``trials_per_minute``: from the start
of the run (worker start-up included) to its last finished trial. Ray is skipped if missing.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

from qr01.campaign import CampaignParams, CampaignStore, run_campaign, summarize
from qr01.campaign.runner import default_workers
from qr01.campaign.scenarios import config_digest
from qr01.campaign.store import deterministic
from qr01.config import load_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--gear", choices=("linkage", "kinematic"), default="linkage")
    ap.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    args = ap.parse_args()
    cfg = load_config()
    params = CampaignParams(args.trials, 0, (0.0, 25.0), 3.0, True, args.gear, config_digest(cfg))
    runs: list[tuple[str, dict]] = [
        (f"local:{k}", {"workers": k}) for k in range(1, default_workers() + 1)
    ]
    if importlib.util.find_spec("ray") is not None:
        runs.append(("ray:local", {"ray_address": "local", "ray_num_cpus": default_workers()}))
    rows, ref = [], None
    for name, kw in runs:
        with tempfile.TemporaryDirectory() as tmp, CampaignStore(Path(tmp), params) as store:
            run_campaign(cfg, store, **kw)
            table = store.table()
            s = summarize(table, params)
        same = ref is None or deterministic(table).equals(ref)
        ref = deterministic(table) if ref is None else ref
        rows.append(
            {
                "executor": name,
                "trials": s["trials"],
                "trials_per_minute": s["trials_per_minute"],
                "trial_wall_s_mean": s["trial_wall_s_mean"],
                "same_table": same,
            }
        )
    base = rows[0]["trials_per_minute"]
    t = Table(title=f"campaign throughput, {args.trials} trials, {args.gear} gear")
    for h in ("executor", "trials/min", "speed-up", "s per trial (in worker)", "same table"):
        t.add_column(h, justify="right")
    for r in rows:
        r["speedup"] = r["trials_per_minute"] / base
        t.add_row(
            r["executor"],
            f"{r['trials_per_minute']:.1f}",
            f"{r['speedup']:.2f}",
            f"{r['trial_wall_s_mean']:.2f}",
            str(r["same_table"]),
        )
    Console().print(t)
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main()
