"""How fast qr01 fly notices that its autopilot is gone (docs/reliability.md).

    .venv/bin/python bench/bench_link_loss.py [--kills 5] [--out docs/bench/link_loss.json]

Each round starts ``qr01 sim serve`` and ``qr01 fly --devices sim`` on free loopback ports,
waits until the vehicle is airborne, kills the server with SIGKILL and measures, from qr01
fly's own run record (its ``events``, stamped with the wall clock when they happen), the time
from the kill to the moment fly declared the link lost, and checks that the run folder was
written and what the legs did.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

PY = [sys.executable, "-m", "qr01.cli"]


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one_round(out: Path) -> dict:
    mav, dev = _port(), _port()
    serve = subprocess.Popen(
        [*PY, "sim", "serve", "--planes", "10:0", "--gear", "kinematic",
         "--mavlink", f"udpout:127.0.0.1:{mav}", "--devices-port", str(dev),
         "--out", str(out / "serve")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    time.sleep(1.5)
    fly = subprocess.Popen(
        [*PY, "fly", "--connect", f"udpin:127.0.0.1:{mav}", "--devices", "sim",
         "--devices-port", str(dev), "--planes", "10:0", "--no-plots",
         "--out", str(out / "fly")],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(7.0)  # armed and climbing by now
    killed = time.time()
    os.kill(serve.pid, signal.SIGKILL)
    _, err = fly.communicate(timeout=30)
    exited = time.time()
    summary = json.loads((out / "fly" / "summary.json").read_text())
    lost = next(e for e in summary["events"] if e["what"].startswith("link lost"))
    legs = [e["what"] for e in summary["events"] if e["what"].startswith("legs")]
    return {
        "fly_exit_code": fly.returncode,
        "detected_s": lost["unix_s"] - killed,
        "kill_to_exit_s": exited - killed,
        "aborted": summary["aborted"],
        "legs": legs,
        "stderr_tail": err.strip().splitlines()[-1:] if err else [],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("docs/bench/link_loss.json"))
    ap.add_argument("--work", type=Path, default=Path("runs/bench_link_loss"))
    a = ap.parse_args()
    rounds = [one_round(a.work / f"round{i}") for i in range(a.kills)]
    seen = [r["detected_s"] for r in rounds]
    doc = {
        "rounds": rounds,
        "detected_median_s": statistics.median(seen),
        "detected_max_s": max(seen),
        "kill_to_exit_max_s": max(r["kill_to_exit_s"] for r in rounds),
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps({k: v for k, v in doc.items() if k != "rounds"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
