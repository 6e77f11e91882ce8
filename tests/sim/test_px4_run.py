"""`qr01 sim px4` without PX4: inputs, PX4's command line and environment, the network check,
stopping a child by its PID, the ULogs, and a bridge-only session against a fake PX4."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from qr01.config import VehicleConfig, override
from qr01.sim.px4_run import run_px4
from qr01.sim.px4_sitl import (
    PX4_BIN_ENV,
    Px4RunError,
    check_loopback_only,
    console_has,
    copy_ulogs,
    find_ulogs,
    interfaces_up,
    prepare_px4,
    px4_env,
    px4_etc_dir,
    resolve_px4_bin,
    stop_process,
)
from qr01.world import Plane, Scenario

sys.path.insert(0, str(Path(__file__).parent))
from px4_peer import FakePx4


@pytest.fixture
def build(tmp_path: Path) -> Path:
    """A fake PX4 SITL build folder: bin/px4 (executable) and etc/ with rcS and airframes."""
    root = tmp_path / "px4_sitl_default"
    (root / "bin").mkdir(parents=True)
    px4 = root / "bin" / "px4"
    px4.write_text("#!/bin/sh\nexit 0\n")
    px4.chmod(0o755)
    posix = root / "etc" / "init.d-posix"
    (posix / "airframes").mkdir(parents=True)
    (posix / "rcS").write_text("#!/bin/sh\n")
    (posix / "px4-rc.mavlinksim").write_text("simulator_mavlink start\n")
    (posix / "airframes" / "10016_none_iris").write_text("# stock\n")
    (root / "etc" / "init.d").mkdir()
    return px4


# ------------------------------------------------------------------------------ inputs


def test_no_binary_names_the_flag_and_the_variable():
    with pytest.raises(Px4RunError, match=r"--px4-bin.*QR01_PX4_BIN"):
        resolve_px4_bin(None, environ={})


def test_binary_from_the_environment(build):
    assert resolve_px4_bin(None, environ={PX4_BIN_ENV: str(build)}) == build.resolve()
    assert resolve_px4_bin(build, environ={PX4_BIN_ENV: "/nope"}) == build.resolve()


@pytest.mark.parametrize("case", ["missing", "folder", "not executable", "no etc"])
def test_bad_binaries_are_refused_with_one_line(build, tmp_path, case):
    if case == "missing":
        path, match = tmp_path / "nope" / "px4", "does not exist"
    elif case == "folder":
        path, match = build.parent, "not a file"
    elif case == "not executable":
        build.chmod(0o644)
        path, match = build, "not executable"
    else:
        path = tmp_path / "lonely" / "bin" / "px4"
        path.parent.mkdir(parents=True)
        path.write_text("#!/bin/sh\n")
        path.chmod(0o755)
        match = "no PX4 SITL etc folder"
    with pytest.raises(Px4RunError, match=match) as err:
        resolve_px4_bin(path, environ={})
    assert "\n" not in str(err.value)


def test_etc_is_beside_the_binary_folder(build):
    assert px4_etc_dir(build) == build.parent.parent / "etc"


# ------------------------------------------------------------------------------ network


def test_loopback_only_passes_and_other_interfaces_are_refused():
    assert check_loopback_only(False, [("lo", True)]) == ""
    with pytest.raises(Px4RunError, match=r"eth0.*netns.*--allow-network"):
        check_loopback_only(False, [("lo", True), ("eth0", False)])
    warning = check_loopback_only(True, [("lo", True), ("eth0", False)])
    assert warning.startswith("warning:") and "eth0" in warning


def test_interfaces_are_read_from_the_kernel():
    up = interfaces_up()
    assert all(isinstance(n, str) and isinstance(lo, bool) for n, lo in up)
    assert all(lo for n, lo in up if n == "lo")


# ------------------------------------------------------------------------------ launch


def test_command_line_and_airframe_overlay(cfg, build, tmp_path):
    out = tmp_path / "run"
    base = {"PATH": "/usr/bin", "PX4_SIM_MODEL": "none", "PX4_PARAM_FOO": "1", "HOME": "/root"}
    launch = prepare_px4(cfg, build, out, base_env=base)
    etc = out / "px4-etc"
    assert launch.argv == [str(build), "-d", "-i", "0", "-w", str(out / "px4"), str(etc)]
    assert launch.workdir.is_dir() and launch.console_log == out / "px4.log"
    # PX4's own scripts and airframes are links into the build; ours is a real file
    frames = etc / "init.d-posix" / "airframes"
    assert (frames / "10016_none_iris").is_symlink()
    assert (etc / "init.d-posix" / "rcS").resolve() == build.parent.parent / "etc/init.d-posix/rcS"
    ours = frames / "10250_qr01_qav250"
    assert ours.is_file() and not ours.is_symlink()
    assert "param set-default MPC_THR_HOVER" in ours.read_text()
    assert sorted(p.name for p in frames.iterdir()) == ["10016_none_iris", "10250_qr01_qav250"]
    assert not (build.parent.parent / "etc/init.d-posix/airframes/10250_qr01_qav250").exists()
    assert (out / "airframe" / "qr01_qav250.env").is_file()
    env = launch.env
    assert env["PX4_SYS_AUTOSTART"] == "10250" == str(launch.autostart_id)
    assert env["PX4_PARAM_SDLOG_MODE"] == "2"  # one log from boot to stop
    assert "PX4_SIM_MODEL" not in env and "PX4_PARAM_FOO" not in env
    assert env["PATH"] == "/usr/bin" and env["HOME"] == "/root"


def test_paths_are_absolute_for_a_relative_run_folder(cfg, build, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    launch = prepare_px4(cfg, build, Path("runs/a"), base_env={})
    assert all(Path(a).is_absolute() for a in launch.argv[5:])
    assert launch.workdir == tmp_path / "runs/a/px4" and launch.console_log.is_absolute()


def test_env_airframe_is_the_stock_quad_with_parameters(cfg, build, tmp_path):
    launch = prepare_px4(cfg, build, tmp_path / "run", airframe="env", base_env={})
    assert launch.autostart_id == 10016 and launch.env["PX4_SYS_AUTOSTART"] == "10016"
    assert launch.etc_dir == build.parent.parent / "etc"
    assert float(launch.env["PX4_PARAM_MPC_THR_HOVER"]) == pytest.approx(0.248, abs=0.01)
    assert launch.env["PX4_PARAM_COM_RC_IN_MODE"] == "4"
    assert not (tmp_path / "run" / "px4-etc").exists()


def test_bad_airframe_or_instance(cfg, build, tmp_path):
    with pytest.raises(Px4RunError, match="--airframe"):
        prepare_px4(cfg, build, tmp_path, airframe="gazebo")
    with pytest.raises(Px4RunError, match="instance"):
        prepare_px4(cfg, build, tmp_path, instance=12)


def test_px4_env_drops_what_would_change_the_startup():
    env = px4_env({"PX4_SIMULATOR": "sihsim", "PX4_HOME_LAT": "1", "X": "y"}, 10250, {"A": 1})
    assert env == {"X": "y", "PX4_SYS_AUTOSTART": "10250", "PX4_PARAM_A": "1"}


# ------------------------------------------------------------------------------ stop


def test_stop_a_child_by_its_pid_with_sigterm():
    child = subprocess.Popen(["sleep", "1000"])
    t0 = time.monotonic()
    assert stop_process(child, timeout_s=5.0) == -15
    assert time.monotonic() - t0 < 2.0 and child.poll() == -15


def test_a_child_that_ignores_sigterm_gets_sigkill():
    code = (
        "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        "print(1, flush=True); time.sleep(1000)"
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    assert child.stdout.readline().strip() == b"1"  # the handler is in place
    assert stop_process(child, timeout_s=0.3) == -9


def test_stopping_a_child_that_has_exited_returns_its_status():
    child = subprocess.Popen(["sh", "-c", "exit 3"])
    child.wait()
    assert stop_process(child) == 3


# ------------------------------------------------------------------------------ logs


def test_ulogs_are_found_and_copied_oldest_first(tmp_path):
    work = tmp_path / "px4"
    assert find_ulogs(work) == []
    day = work / "log" / "2026-01-01"
    day.mkdir(parents=True)
    a, b = day / "00_00_10.ulg", day / "00_01_00.ulg"
    a.write_bytes(b"ULog first")
    b.write_bytes(b"ULog second")
    os.utime(a, (1, 1))
    (day / "notes.txt").write_text("x")
    assert find_ulogs(work) == [a, b]
    out = tmp_path / "out"
    out.mkdir()
    assert copy_ulogs(work, out) == [out / "px4.ulg", out / "px4-2.ulg"]
    assert (out / "px4.ulg").read_bytes() == b"ULog first"


def test_console_text(tmp_path):
    log = tmp_path / "px4.log"
    assert not console_has(log, "Ready for takeoff")
    log.write_text("INFO  [commander] \x1b[32mReady for takeoff!\x1b[0m\n")
    assert console_has(log, "Ready for takeoff")


# ------------------------------------------------------------------------------ session


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_bridge_only_session_writes_the_run_folder(cfg: VehicleConfig, tmp_path):
    quiet = override(cfg, px4={"noise": {"enabled": False}})
    port = _free_tcp_port()
    peers: list[FakePx4] = []

    def px4_side() -> None:  # PX4 retries until the simulator listens, then runs 2 s
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                peer = FakePx4(port).start()
            except OSError:
                time.sleep(0.05)
                continue
            peers.append(peer)
            while len(peer.sensors) < 500:
                time.sleep(0.01)
            peer.close()
            return

    thread = threading.Thread(target=px4_side, daemon=True)
    thread.start()
    scenario = Scenario(planes=(Plane(10.0, 0.0, (3.0, 0.0, 0.4)),), tof_noise=False)
    result = run_px4(
        quiet,
        scenario,
        tmp_path,
        bridge_only=True,
        speed=5.0,
        plots=False,
        log=lambda _: None,
        sim_port=port,
        devices_port=0,
    )
    thread.join(5.0)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s == json.loads(json.dumps(result.summary))
    assert s["source"] == "sim px4" and len(s["landings"]) == 1 and not s["success"]
    assert s["px4"]["ended"] == "PX4 closed the simulator connection"
    assert s["bridge"]["ticks"] >= 499 and s["bridge"]["missed"] == 0
    assert (tmp_path / "report.html").is_file() and (tmp_path / "truth.parquet").is_file()
    from qr01.log.store import read_series

    truth = read_series(tmp_path / "truth.parquet")
    assert 95 <= len(truth["t"]) <= 120  # 50 Hz over the 2 s and a little the peer ran on
    assert np.allclose(np.diff(truth["t"]), 0.02)
    assert truth["t"][0] == pytest.approx(0.004) and truth["z"][0] < 0.2


_BRIDGE_ONLY = """
import signal
import sys
from pathlib import Path
from qr01.config import load_config
from qr01.sim.px4_run import run_px4
from qr01.world import thesis_world

# late signals must not kill the process (as the CLI's main and console_main arrange): this
# handler once run_px4 gives it back, ignored through the interpreter's shutdown
signal.signal(signal.SIGTERM, lambda signum, frame: None)
run_px4(load_config(), thesis_world(0), Path(sys.argv[1]), bridge_only=True, plots=False,
        log=lambda line: print(line, flush=True), sim_port=int(sys.argv[2]), devices_port=0)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
"""


def test_a_session_stopped_before_px4_came_writes_its_whole_folder(tmp_path):
    """SIGTERM to a bridge-only session no PX4 ever joined, then one every 20 ms while it
    writes: the folder is whole (report.html was a TypeError on the missing real-time
    factor, and a signal during the writing killed it half-way), and its planes are
    interrupted, not failed landings."""
    import signal

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", _BRIDGE_ONLY, str(out), str(_free_tcp_port())],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    for line in proc.stdout:  # the bridge listens: the session is under way
        if line.startswith("bridge on tcp"):
            break
    proc.send_signal(signal.SIGTERM)
    for _ in range(100):
        time.sleep(0.02)
        if proc.poll() is not None:
            break
        proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] is True and s["real_time_factor"] is None
    assert all(o["interrupted"] and not o["attempted"] for o in s["landings"]), s["landings"]
    assert (out / "report.html").stat().st_size > 0 and (out / "truth.parquet").is_file()


def test_run_needs_a_binary_or_bridge_only(cfg, tmp_path):
    with pytest.raises(Px4RunError):
        run_px4(cfg, Scenario(planes=()), tmp_path)


# ------------------------------------------------------------------------------ CLI


def _cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "qr01.cli", "sim", *args],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )


def test_cli_without_a_binary_is_bad_input():
    env = {k: v for k, v in os.environ.items() if k != PX4_BIN_ENV}
    r = _cli("px4", env=env)
    assert r.returncode == 2, r.stderr
    assert "QR01_PX4_BIN" in r.stderr and "Traceback" not in r.stderr
    r = _cli("px4", "--px4-bin", "/no/such/px4", env=env)
    assert r.returncode == 2 and "does not exist" in r.stderr


def test_cli_flags_of_another_action_are_refused():
    r = _cli("serve", "--px4-bin", "/x")
    assert r.returncode == 2 and "qr01 sim px4" in r.stderr


def test_cli_airframe(tmp_path):
    r = _cli("airframe", "--out", str(tmp_path / "af"), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert Path(info["airframe"]).name == "10250_qr01_qav250"
    assert (tmp_path / "af" / "qr01_qav250.env").is_file()
    assert info["params"]["CA_ROTOR_COUNT"] == 4
    assert _cli("airframe").returncode == 2


def test_a_signing_key_is_provisioned_where_px4_reads_it(cfg, build, tmp_path):
    """PX4 (mavlink_sign_control.cpp) reads <root>/mavlink/mavlink-signing-key.bin at boot:
    32 key bytes, then its uint64 timestamp (10 us units since 2015), little-endian."""
    import struct
    import time

    key = bytes(range(7, 39))
    launch = prepare_px4(cfg, build, tmp_path / "run", base_env={}, signing_key=key)
    f = launch.workdir / "mavlink" / "mavlink-signing-key.bin"
    raw = f.read_bytes()
    assert len(raw) == 40 and raw[:32] == key
    (ts,) = struct.unpack("<Q", raw[32:])
    assert abs(ts / 1e5 + 1_420_070_400 - time.time()) < 60
    assert f.stat().st_mode & 0o777 == 0o600
    unsigned = prepare_px4(cfg, build, tmp_path / "plain", base_env={})
    assert not (unsigned.workdir / "mavlink").exists()


# ------------------------------------------------------------------------------ instances


def test_ports_follow_px4s_rule_and_no_two_instances_share_one():
    from qr01.sim.px4_sitl import PX4_FIXED_PORTS, PX4_OTHER_PORTS, px4_ports

    every: dict[int, int] = {}
    for n in range(10):
        p = px4_ports(n)
        # PX4's startup scripts: simulator tcp 4560 + N, onboard udp 14540 + N
        assert (p.simulator_tcp, p.offboard_udp) == (4560 + n, 14540 + n)
        mine = {p.simulator_tcp, p.offboard_udp, p.devices_udp}
        mine |= {base + n for base in PX4_OTHER_PORTS}
        assert len(mine) == 3 + len(PX4_OTHER_PORTS)
        for port in mine:
            assert every.setdefault(port, n) == n, f"port {port} of instance {n} and {every[port]}"
    assert not set(PX4_FIXED_PORTS) & set(every)  # nor a port every PX4 uses
    with pytest.raises(Px4RunError, match=r"\[0, 9\]"):
        px4_ports(10)


def test_each_session_claims_its_own_px4_instance(tmp_path):
    from qr01.sim.px4_sitl import claim_instance

    first = claim_instance(lock_dir=tmp_path)
    second = claim_instance(lock_dir=tmp_path)  # a second qr01 sim px4 on this machine
    try:
        assert (first.instance, second.instance) == (0, 1)
        with pytest.raises(Px4RunError, match="instance 1 is in use"):
            claim_instance(1, lock_dir=tmp_path)
    finally:
        second.release()
    again = claim_instance(lock_dir=tmp_path)
    assert again.instance == 1  # released, free again (0 still held)
    again.release()
    first.release()


def test_an_instance_a_running_px4_holds_is_skipped(tmp_path):
    from qr01.sim.px4_sitl import claim_instance, px4_instance_busy

    # PX4 itself: a POSIX record lock on /tmp/px4_lock-N (platforms/posix main.cpp)
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
            "fcntl.lockf(fd, fcntl.LOCK_EX); print('locked', flush=True); time.sleep(60)",
            str(tmp_path / "px4_lock-0"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert px4_instance_busy(0, tmp_path) and not px4_instance_busy(1, tmp_path)
        claim = claim_instance(lock_dir=tmp_path)
        assert claim.instance == 1
        claim.release()
    finally:
        holder.kill()
        holder.wait()


def test_the_instance_reaches_px4_and_its_ports(cfg, build, tmp_path):
    launch = prepare_px4(cfg, build, tmp_path, instance=3)
    i = launch.argv.index("-i")
    assert launch.argv[i + 1] == "3"
