"""Set-point latency and CPU of the mission's link to real PX4: uXRCE-DDS against MAVLink.

    ip netns exec NS env PYTHONPATH=src .venv/bin/python bench/bench_dds_latency.py \\
        --px4-bin $QR01_PX4_BIN --xrce-agent-bin $QR01_XRCE_AGENT_BIN \\
        --links mavlink,dds --repeat 2 [--planes 15:200] [--instance N --xrce-port P] \\
        [--fly-python CMD] --out runs/bench_dds

Each run is one ``qr01 sim px4`` (``--link mavlink`` or ``--link dds``, the thesis world unless
``--planes``) in a child process of this script, with three additions made in that child
only, none of which changes what is flown:

- PX4's logger gets ``etc/logging/logger_topics.txt`` in the run's ``px4-etc`` overlay, so
  that ``trajectory_setpoint`` is logged at every publication (PX4's default logs it every
  200 ms, which hides most arrivals), beside the topics ``qr01 sim px4`` reads from the ULog;
- every ``send_setpoint`` of the link is recorded: wall time (``time.monotonic``), the
  mission's clock (simulated time) and the NED position and velocity as float32, as they go
  on the wire;
- every lockstep tick of the bridge is recorded: wall time and the HIL_SENSOR time it sends,
  which is PX4's clock (lockstep: PX4's ``hrt_absolute_time`` is the simulator's time).

Latency of a set-point = PX4's ``trajectory_setpoint.timestamp`` of its first arrival (PX4
stamps it on arrival, on its clock: MAVLink's receiver always, the uXRCE-DDS client when the
sample's timestamp is 0, as QR01 sends it) minus PX4's clock at the mission tick that sent it.
Only fresh set-points count (a value the previous tick did not send, so the immediate send of
the tick and not the 20 Hz re-send is what arrives first), and only while PX4 is in OFFBOARD
(PX4's MAVLink receiver publishes set-points only then). That latency is in PX4's (simulated)
time, quantised by the lockstep tick (4 ms); the wall-clock latency lies between the wall
times at which PX4's clock reached the arrival stamp and the next tick (both reported).

CPU: user + system seconds of each process (qr01, px4, MicroXRCEAgent), read from
``/proc/PID/stat`` every 0.2 s (the last reading before it exited), and the total from
``wait4`` of the child (everything it and its children used), per simulated second.

``--fly-python CMD`` splits the QR01 side as on a vehicle: the child still runs ``qr01 sim
px4`` here (MuJoCo, the lockstep bridge, PX4 and the agent), but its mission is ``qr01 fly
--devices sim`` in a process of its own, started as ``CMD bench/bench_dds_latency.py
--fly-child ...`` from the checkout's root once PX4 is ready (the by-hand path of
docs/ros2.md). CMD is any Python with this checkout's qr01, for instance one that enters the
arm64 root of ``scripts/pi-root.sh`` with ``[dds]`` built by ``scripts/pi-dds.sh`` (the
wrapper is in docs/ros2.md); the run folder must be the same path on both sides
(bind-mounted). That ``fly`` records its own set-points (wall time on the same
``CLOCK_MONOTONIC``: a chroot under qemu-user shares the kernel's clock); its mission's clock
is the wall clock, so only latencies "from the send" exist, and its CPU (``wait4`` of CMD:
start, imports and flight) is reported as ``fly``, also per second of its flight (the wall
time of its ``summary.json``). It gets the link-loss limits of the in-process mission in
lockstep (``--config`` with ``[mission]``'s two timeouts).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

#: what PX4 logs in these runs: the topics qr01 sim px4 reads, trajectory_setpoint at every
#: publication (interval 0)
LOGGER_TOPICS = """trajectory_setpoint 0
vehicle_status 0
vehicle_land_detected 0
vehicle_local_position 20
estimator_innovations 20
"""
NAV_STATE_OFFBOARD = 14
CLK_TCK = os.sysconf("SC_CLK_TCK")


# ------------------------------------------------------------------------------ child


def child(argv: list[str], record: Path) -> int:
    """``qr01 sim px4 ARGV`` in this process, with the recordings of the module docstring."""
    import qr01.sim.px4_run as px4_run
    import qr01.sim.px4_sitl as px4_sitl
    from qr01.cli.main import main
    from qr01.sim.px4_bridge import Px4Bridge

    sent: list[tuple[float, ...]] = []
    ticks: list[tuple[float, int]] = []
    bridges: list[Any] = []
    overlay = px4_sitl.etc_overlay

    def etc_overlay(etc: Path, dest: Path) -> Path:
        out = overlay(etc, dest)
        (out / "logging").mkdir(exist_ok=True)
        (out / "logging" / "logger_topics.txt").write_text(LOGGER_TOPICS)
        return out

    px4_sitl.etc_overlay = etc_overlay  # type: ignore[assignment]

    record_setpoints(sent)
    step = Px4Bridge.step_once

    def step_once(self: Any) -> Any:
        if not bridges:
            bridges.append(self)
        ticks.append((time.monotonic(), int(self.time_usec)))
        return step(self)

    Px4Bridge.step_once = step_once  # type: ignore[method-assign]
    fly_python = os.environ.get("QR01_BENCH_FLY_PYTHON")
    fly_cpu: list[float] = []
    if fly_python:
        px4_run.MissionThread = external_mission(  # type: ignore[misc]
            shlex.split(fly_python), record.with_suffix(".fly.npz"), fly_cpu
        )
    status = main(["sim", "px4", *argv])
    sim_t0 = bridges[0]._sim_t0 if bridges else None
    np.savez(
        record,
        sent=np.asarray(sent, dtype=float).reshape(-1, 8),
        ticks=np.asarray(ticks, dtype=float).reshape(-1, 2),
        sim_t0=np.asarray([np.nan if sim_t0 is None else sim_t0]),
        period_us=np.asarray([bridges[0].period_us if bridges else np.nan]),
        fly_cpu_s=np.asarray(fly_cpu[:1] or [np.nan]),
    )
    return status


def record_setpoints(sent: list[tuple[float, ...]]) -> None:
    """Record every ``send_setpoint`` of both links into ``sent`` (module docstring)."""
    from qr01.hw.dds.link import DdsVehicle
    from qr01.hw.frames import enu_to_ned
    from qr01.hw.mavlink_link import MavlinkVehicle

    for cls in (DdsVehicle, MavlinkVehicle):
        send = cls.send_setpoint

        def send_setpoint(self: Any, sp: Any, time_s: float, send: Any = send) -> None:
            # as it goes on the wire (float32; NaN positions: that axis on velocity alone)
            ned = np.concatenate([enu_to_ned(sp.position_m), enu_to_ned(sp.velocity_mps)])
            sent.append((time.monotonic(), float(time_s), *map(float, ned.astype(np.float32))))
            send(self, sp, time_s)

        cls.send_setpoint = send_setpoint  # type: ignore[method-assign]


def fly_child(argv: list[str], record: Path) -> int:
    """``qr01 fly ARGV`` in this process, its set-points recorded into ``record``."""
    from qr01.cli.main import main

    sent: list[tuple[float, ...]] = []
    record_setpoints(sent)
    if os.environ.get("QR01_BENCH_DDS_UNICAST") == "1":
        # qemu-user refuses Cyclone's IP_MULTICAST_IF ("Unsupported"), so under emulation the
        # participant discovers by unicast to 127.0.0.1 (RTPS's port rule, which the agent's
        # Fast DDS listens on too); a real Pi needs no such thing
        import qr01.hw.dds.link as link

        config = link.cyclone_config
        link.cyclone_config = lambda multicast: config(False)  # type: ignore[assignment]
    try:
        return main(["fly", *argv])
    finally:
        np.savez(record, sent=np.asarray(sent, dtype=float).reshape(-1, 8))


def external_mission(python: list[str], record: Path, cpu: list[float]) -> Any:
    """A stand-in for ``qr01.sim.px4_run.MissionThread`` that runs the mission as ``qr01
    fly --devices sim`` under ``python`` (module docstring); ``cpu`` gets its CPU seconds."""
    from qr01.sim.px4_run import MissionThread
    from qr01.sim.px4_sitl import LOCKSTEP_HEARTBEAT_TIMEOUT_S

    class ExternalMission(MissionThread):  # type: ignore[misc]
        def run(self) -> None:
            if not self.wait_ready():
                return
            key = self.out.parent / "devices.key"  # where the other root can read it
            shutil.copy2(self.devices_key.path, key)
            # the link-loss limits the in-process mission has in lockstep (a loaded machine
            # slows PX4's 1 Hz heartbeat with the whole simulation); the rest as packaged
            cfg = self.out.parent / "fly-lockstep.toml"
            cfg.write_text(
                f"[mission]\nheartbeat_timeout_s = {LOCKSTEP_HEARTBEAT_TIMEOUT_S}\n"
                f"link_loss_timeout_s = {max(3.0, self.cfg.mission.link_loss_timeout_s)}\n"
            )
            argv = [
                "--config",
                str(cfg),
                "--devices",
                "sim",
                "--devices-port",
                str(self.devices_port),
            ]
            argv += ["--devices-key", str(key), "--out", str(self.out), "--no-plots"]
            argv += ["--seed", str(self.seed), "--max-time-s", str(self.max_time_s)]
            planes = os.environ.get("QR01_BENCH_FLY_PLANES")  # the parent's --planes
            argv += ["--planes", planes] if planes else []  # else both fly the thesis world
            if self.dds_domain is not None:
                argv += ["--link", "dds", "--dds-domain", str(self.dds_domain)]
                argv += ["--dds-namespace", self.dds_namespace] if self.dds_namespace else []
            else:
                argv += ["--connect", self.url]
            cmd = [*python, "bench/bench_dds_latency.py", "--fly-child", str(record), "--"]
            with (self.out.parent / "fly.console").open("w") as log:
                proc = subprocess.Popen(
                    cmd + argv, cwd=Path(__file__).resolve().parent.parent, stdout=log,
                    stderr=subprocess.STDOUT,
                )  # fmt: skip
                while True:  # wait4, not poll: the CPU of fly and its children
                    pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
                    if pid:
                        break
                    if self.cancel.wait(0.5):
                        proc.terminate()
                proc.returncode = os.waitstatus_to_exitcode(status)
            cpu.append(usage.ru_utime + usage.ru_stime)
            summary = self.out / "summary.json"
            if summary.is_file():
                self.result = _Written(json.loads(summary.read_text()))
            else:
                self.error = f"qr01 fly exited {proc.returncode} without a summary"

        def write(self, plots: bool = True) -> list[Path]:
            return []  # qr01 fly wrote its own run folder

    return ExternalMission


class _Written:
    """A mission result already written to its run folder: only its summary."""

    def __init__(self, summary: dict[str, Any]) -> None:
        self._summary = summary

    def summary(self) -> dict[str, Any]:
        return self._summary


# ------------------------------------------------------------------------------ parent


def _descendants(root: int) -> dict[int, tuple[str, float]]:
    """pid -> (command name, user + system CPU seconds) of ``root`` and its descendants."""
    procs: dict[int, tuple[int, str, float]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            text = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        comm = text[text.index("(") + 1 : text.rindex(")")]
        fields = text[text.rindex(")") + 2 :].split()
        ppid, utime, stime = int(fields[1]), int(fields[11]), int(fields[12])
        procs[int(entry)] = (ppid, comm, (utime + stime) / CLK_TCK)
    mine, todo = {}, [root]
    while todo:
        pid = todo.pop()
        if pid in procs:
            mine[pid] = (procs[pid][1], procs[pid][2])
            todo += [p for p, (pp, _, _) in procs.items() if pp == pid]
    return mine


def run_one(args: argparse.Namespace, link: str, out: Path) -> dict[str, Any]:
    """One ``qr01 sim px4 --link LINK`` in a child; its summary, CPU and latencies."""
    argv = ["--px4-bin", args.px4_bin, "--link", link, "--out", str(out), "--json"]
    argv += ["--no-plots"]
    if link == "dds":
        argv += ["--xrce-agent-bin", args.xrce_agent_bin, "--dds-domain", str(args.dds_domain)]
    if args.planes:
        argv += ["--planes", args.planes]
    if args.instance is not None:
        argv += ["--instance", str(args.instance)]
    if link == "dds" and args.xrce_port is not None:
        argv += ["--xrce-port", str(args.xrce_port)]
    record = out.with_suffix(".npz")
    cmd = [sys.executable, __file__, "--child", str(record), "--", *argv]
    env = dict(os.environ)
    if args.fly_python:
        env["QR01_BENCH_FLY_PYTHON"] = args.fly_python
        env["QR01_BENCH_FLY_PLANES"] = args.planes or ""
    with (out.parent / f"{out.name}.stderr").open("w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
        last: dict[int, tuple[str, float]] = {}
        stop = threading.Event()

        def sample() -> None:
            while not stop.is_set():
                last.update(_descendants(proc.pid))
                stop.wait(0.2)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        stdout = proc.stdout.read() if proc.stdout else ""
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        stop.set()
        sampler.join()
    summary = json.loads(stdout)
    per: dict[str, float] = {}
    for comm, cpu in last.values():
        name = "px4" if comm.startswith("px4") else "agent" if "XRCE" in comm else comm
        per[name] = per.get(name, 0.0) + cpu
    sim_s = float(summary["sim_time_s"])
    total = usage.ru_utime + usage.ru_stime
    if args.fly_python:  # the fly process by its own wait4; the rest of python is sim px4's
        per = {k: v for k, v in per.items() if k in ("px4", "agent")}
        per["fly"] = float(np.load(record)["fly_cpu_s"][0])
        per["sim"] = total - sum(per.values())
        fly_summary = out / "fly" / "summary.json"  # none when fly could not start
        flown = json.loads(fly_summary.read_text())["wall_time_s"] if fly_summary.is_file() else 0
        fly_rate = {
            "fly_wall_s": flown,
            "fly_cpu_per_wall_s": per["fly"] / flown if flown else None,
        }
    return {
        "link": link,
        "exit": proc.returncode,
        "success": summary["success"],
        "landed": [o["landed"] for o in summary["landings"]],
        "sim_time_s": sim_s,
        "wall_time_s": summary.get("wall_time_s"),
        "cpu_total_s": total,
        "cpu_per_sim_s": total / sim_s,
        "cpu_by_process_s": per,
        "cpu_by_process_per_sim_s": {k: v / sim_s for k, v in per.items()},
        "fly_python": args.fly_python,
        **(fly_rate if args.fly_python else {}),
        "latency": latencies(out / "px4.ulg", record, summary["fly"]["t0_sim"]),
    }


# ------------------------------------------------------------------------------ analysis


def latencies(ulg: Path, record: Path, t0_sim: float | None) -> dict[str, Any]:
    """Set-point latencies (module docstring) from the run's ULog and the recording;
    ``t0_sim`` is the simulated time at which the mission's clock started (s), None when
    the mission ran on the wall clock (``--fly-python``: its set-points in a record of
    their own)."""
    from pyulog import ULog

    rec = np.load(record)
    ticks, period_us = rec["ticks"], float(rec["period_us"][0])
    fly_record = record.with_suffix(".fly.npz")
    sent = np.load(fly_record)["sent"] if fly_record.is_file() else rec["sent"]
    log = ULog(str(ulg), ["trajectory_setpoint", "vehicle_status"])
    data = {d.name: d.data for d in log.data_list}
    tsp, st = data["trajectory_setpoint"], data["vehicle_status"]
    arr_t = tsp["timestamp"].astype(np.int64)
    fields = [f"{k}[{i}]" for k in ("position", "velocity") for i in range(3)]
    arr_p = np.stack([tsp[f] for f in fields], axis=1).astype(np.float32)
    st_t, st_nav = st["timestamp"].astype(np.int64), st["nav_state"]
    tick_wall, tick_us = ticks[:, 0], ticks[:, 1].astype(np.int64)

    def px4_now_us(wall: float) -> int:
        """PX4's clock at a wall instant: the latest HIL_SENSOR time sent before it."""
        i = int(np.searchsorted(tick_wall, wall, side="right")) - 1
        return int(tick_us[max(i, 0)])

    def wall_at(us: int) -> float:
        """When PX4's clock reached ``us`` (the tick that sent that sensor time)."""
        i = int(np.searchsorted(tick_us, us, side="left"))
        return float(tick_wall[min(i, len(tick_wall) - 1)])

    def offboard_at(us: int) -> bool:
        i = int(np.searchsorted(st_t, us, side="right")) - 1
        return i >= 0 and int(st_nav[i]) == NAV_STATE_OFFBOARD

    # the mission's clock is the simulation's time since t0_sim: PX4's clock at a tick is
    # that plus t0_sim minus the bridge's start (a cross-check of the tick record's mapping)
    sim_t0 = None if t0_sim is None else float(rec["sim_t0"][0]) - t0_sim
    sim_us, via_mission_us, wall_lo, wall_hi, lost = [], [], [], [], 0
    fresh = 0
    prev: np.ndarray | None = None
    for wall, t_mission, *ned in sent:
        p = np.asarray(ned, dtype=np.float32)
        is_new = prev is None or not np.array_equal(p, prev, equal_nan=True)
        prev = p
        now = px4_now_us(wall)
        if not is_new or not offboard_at(now):
            continue
        fresh += 1
        j0 = int(np.searchsorted(arr_t, now - int(period_us), side="left"))
        win = arr_p[j0 : j0 + 400]
        same = (win == p) | (np.isnan(win) & np.isnan(p))
        hit = np.flatnonzero(np.all(same, axis=1))
        if not len(hit):
            lost += 1
            continue
        ts = int(arr_t[j0 + hit[0]])
        sim_us.append(ts - now)
        if sim_t0 is not None:
            via_mission_us.append(ts - round((t_mission - sim_t0) * 1e6))
        wall_lo.append(max(0.0, wall_at(ts) - wall))
        wall_hi.append(wall_at(ts + int(period_us)) - wall)

    def stats(x: list[float], scale: float) -> dict[str, float] | None:
        if not x:
            return None
        a = np.asarray(x, dtype=float) * scale
        q = np.percentile(a, [50, 90, 99])
        return {"median": q[0], "p90": q[1], "p99": q[2], "max": float(a.max())}

    return {
        "fresh_setpoints": fresh,
        "matched": len(sim_us),
        "not_found": lost,
        "period_ms": period_us / 1e3,
        "px4_clock_ms": stats(sim_us, 1e-3),
        "px4_clock_from_mission_clock_ms": stats(via_mission_us, 1e-3),
        "wall_lower_ms": stats(wall_lo, 1e3),
        "wall_upper_ms": stats(wall_hi, 1e3),
    }


def main() -> int:
    if "--fly-child" in sys.argv:
        i = sys.argv.index("--fly-child")
        return fly_child(sys.argv[sys.argv.index("--") + 1 :], Path(sys.argv[i + 1]))
    if "--child" in sys.argv:
        i = sys.argv.index("--child")
        return child(sys.argv[sys.argv.index("--") + 1 :], Path(sys.argv[i + 1]))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--px4-bin", required=True)
    ap.add_argument("--xrce-agent-bin", default=os.environ.get("QR01_XRCE_AGENT_BIN"))
    ap.add_argument("--dds-domain", type=int, default=25)
    ap.add_argument("--instance", type=int, default=None, help="PX4's instance (sim px4's)")
    ap.add_argument("--xrce-port", type=int, default=None, help="the agent's UDP port")
    ap.add_argument("--links", default="mavlink,dds")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--planes", default=None, help="as qr01 sim px4 --planes (default thesis)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_dds"))
    ap.add_argument(
        "--fly-python",
        default=None,
        help="run the mission as qr01 fly under this Python command (module docstring)",
    )
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for k in range(args.repeat):
        for link in args.links.split(","):
            row = run_one(args, link, args.out / f"{link}{k}")
            rows.append(row)
            print(json.dumps(row), flush=True)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
