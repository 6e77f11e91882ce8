"""End to end over MAVLink: `qr01 sim serve` and `qr01 fly` as two processes on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest
from conftest import LineReader, attacker_args, free_udp_port, udp_ports_of

from qr01.config import load_config, override
from qr01.config.toml_out import to_toml
from qr01.hw.signing import write_key
from qr01.log.summary import verdict_agreement

PLANES = "15:200"


def _qr01(*args: str) -> list[str]:
    return [sys.executable, "-m", "qr01.cli", *args]


def _serve(out, mav_port, dev_port, *extra) -> tuple[subprocess.Popen, LineReader]:
    """``qr01 sim serve``, returned once it says it waits for a client (its model is built
    and its device key written), however long a loaded machine takes for that."""
    # at --speed 2 PX4's 1 s offboard-loss timeout is half a second of wall time: a fly
    # process held up that long on a loaded machine sent the stand-in home (AUTO.RTL, in
    # runs of the suite at load 8-9); these tests are about the link, not that failsafe
    patient = out.with_name(out.name + "-patient.toml")  # beside the run folder, not in it
    patient.write_text(to_toml(override(load_config(), autopilot={"offboard_loss_timeout_s": 5.0})))
    server = subprocess.Popen(
        _qr01(
            "sim",
            "serve",
            "--config",
            str(patient),
            "--planes",
            PLANES,
            "--gear",
            "kinematic",
            "--speed",
            "2",
            "--mavlink",
            f"udpout:127.0.0.1:{mav_port}",
            "--devices-port",
            str(dev_port),
            "--out",
            str(out),
            "--max-time-s",
            "200",
            *extra,
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    said = LineReader(server.stdout)
    said.wait_for("waiting for a client")
    return server, said


def _fly(mav_port, dev_port, out, *extra):
    return subprocess.Popen(
        _qr01(
            "fly",
            "--out",
            str(out),
            "--no-plots",
            "--connect",
            f"udpin:127.0.0.1:{mav_port}",
            "--devices",
            "sim",
            "--devices-port",
            str(dev_port),
            "--planes",
            PLANES,
            "--json",
            *extra,
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_serve_and_fly_land_on_a_slope(tmp_path, signed):
    mav, dev = free_udp_port(), free_udp_port()
    extra = []
    if signed:  # both ends with one MAVLink 2 key, as qr01 fly and a provisioned PX4
        extra = ["--signing-key", str(write_key(tmp_path / "mavlink.key", bytes(range(32))))]
    server, _ = _serve(tmp_path, mav, dev, *extra)
    try:
        fly = _fly(mav, dev, tmp_path / "fly", *extra)
        out, err = fly.communicate(timeout=300)  # a hang, not a slow machine, fails here
        assert fly.returncode == 0, err + out  # the summary says why
        report = json.loads(out)
        assert report["landings"][0]["landed"] and report["aborted"] is None
        server.wait(timeout=30)  # the server notices the client left and writes its summary
    finally:
        server.kill()
    summary = json.loads((tmp_path / "summary.json").read_text())
    # qr01 fly wrote the run folder qr01 simulate writes, with the same summary fields
    flown = json.loads((tmp_path / "fly" / "summary.json").read_text())
    # (plus the real-time loop's own account, which only a vehicle has)
    assert flown == report and set(flown) - {"onboard"} == set(summary)
    assert set(flown["landings"][0]) == set(summary["landings"][0])
    assert flown["source"] == "fly" and summary["source"] == "sim serve"
    for name in ("timeseries.parquet", "run.mcap", "report.html"):
        assert (tmp_path / "fly" / name).stat().st_size > 0, name
    o = summary["landings"][0]
    # the same outcome fields as qr01 simulate, judged from the physics in the server
    for key in (
        "slope_deg",
        "aspect_deg",
        "est_slope_deg",
        "landed",
        "failure",
        "pads_in_contact",
        "tilt_at_rest_deg",
        "touchdown_speed_mps",
        "slide_m",
    ):
        assert key in o
    assert o["landed"] and o["pads_in_contact"] == [True, True] and o["tilt_at_rest_deg"] < 5
    assert abs(o["est_slope_deg"] - 15.0) < 2.0
    assert summary["success"] is True
    # the vehicle's own verdict (land detector, ToF plane, IMU) says what the physics says
    agreement = verdict_agreement(summary["landings"], flown["landings"])
    assert agreement == {"planes": 1, "agree": 1, "disagreements": []}
    assert flown["landings"][0]["slide_m"] is None  # not observable onboard
    # both ends of the device channel count what they sent and refused: nothing refused
    for devices in (flown["devices"], summary["devices"]):
        assert devices["sent"] > 100 and devices["received"] > 100
        assert sum(devices["refused"].values()) == 0
    # the control loop kept its rate with the sensor and the log in their own threads
    ticks = flown["onboard"]["tick_interval_s"]
    assert flown["onboard"]["threads"] and ticks["n"] > 100
    assert abs(ticks["median"] - 0.04) < 0.01  # 25 Hz; the median is robust to load
    # every message each end took was signed with the key; nothing was refused
    for link in (flown["link"], summary["link"]):
        assert link["signed"] is signed
        if signed:
            assert link["signed_ok"] > 100 and link["refused"] == {}


def test_a_local_attacker_is_refused_both_ways_while_the_key_holder_lands(tmp_path):
    """Hardening II, items 1 and 3 as one attack from other processes on the machine, for the
    whole flight: packets claiming to be the autopilot (1:1) to fly's port and claiming to be
    fly (1:191) to the stand-in's, signed with a random key at 2^48-2 and with a wrong key at
    today's time, and a flood of two-message datagrams to fly's port. Before, any one of
    them ended the flight (fly: "no autopilot telemetry"; the stand-in: RTL)."""
    mav, dev = free_udp_port(), free_udp_port()
    key_file = write_key(tmp_path / "mavlink.key", bytes(range(32)))
    extra = ["--signing-key", str(key_file)]
    server, _ = _serve(tmp_path, mav, dev, *extra)
    attackers: list[subprocess.Popen] = []
    try:
        served_from = udp_ports_of(server.pid) - {dev}  # the stand-in's MAVLink socket
        assert len(served_from) == 1, served_from
        fly = _fly(mav, dev, tmp_path / "fly", *extra)
        random_key = os.urandom(32)
        poisons = [(random_key, {"timestamp": 2**48 - 2}), (bytes(range(100, 132)), {})]
        for key, ts in poisons:
            attackers.append(_attack(mav, "autopilot", 1, 1, key, count=150, every_s=0.2, **ts))
            for port in served_from:
                attackers.append(
                    _attack(port, "setpoint", 1, 191, key, count=150, every_s=0.2, **ts)
                )
        flood = _attack(mav, "flood2", 1, 1, None, count=3000, every_s=0.005, listen_s=1.0)
        out, err = fly.communicate(timeout=150)
        assert fly.returncode == 0, err
        report = json.loads(out)
        assert report["landings"][0]["landed"] and report["aborted"] is None
        flooded = json.loads(flood.communicate(timeout=60)[0])
        server.wait(timeout=30)
    finally:
        server.kill()
        for a in attackers:
            a.kill()
    assert flooded["sent"] == 3000 and flooded["received"] == 0  # fly never answered it
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["success"] is True
    # the stand-in refused the forged set-points; every packet of the key holder verified
    assert summary["link"]["refused"]["SET_POSITION_TARGET_LOCAL_NED"] > 20
    assert summary["link"]["stale_timestamp"] == 0
    flown = report["link"]
    assert flown["stale_timestamp"] == 0
    assert flown["ignored_other_addresses"] + flown["bad_signature"] > 1000


def test_a_key_provisioned_by_another_process_ends_fly_at_once_with_the_reason(tmp_path):
    """Item 4: an unkeyed autopilot takes a first SETUP_SIGNING from anyone (PX4's rule);
    the unsigned `qr01 fly` was then ignored and waited up to --max-time-s (1800 s)."""
    mav, dev = free_udp_port(), free_udp_port()
    server, _ = _serve(tmp_path, mav, dev)
    try:
        (served_from,) = udp_ports_of(server.pid) - {dev}
        attack = attacker_args(served_from, "setup_signing", key=bytes(range(7, 39)), count=1)
        subprocess.run(attack, check=True, timeout=120, capture_output=True)
        fly = _fly(mav, dev, tmp_path / "fly", "--max-time-s", "1800")
        out, err = fly.communicate(timeout=150)  # not 1800 s
    finally:
        server.kill()
    assert fly.returncode == 1 and "Traceback" not in err
    assert "locked out" in err + out and "--signing-key" in err + out


def _attack(port: int, what: str, sysid: int, compid: int, key, **options) -> subprocess.Popen:
    return subprocess.Popen(
        attacker_args(port, what, sysid, compid, key, **options),
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )


def test_fly_aborts_when_the_link_is_lost(tmp_path):
    mav, dev = free_udp_port(), free_udp_port()
    server, _ = _serve(tmp_path, mav, dev)
    fly = _fly(mav, dev, tmp_path / "fly")
    try:
        fly_said = LineReader(fly.stderr)
        fly_said.wait_for("PX4 found")  # the link is up: losing it now is what is tested
        time.sleep(2.0)  # into the mission, whatever phase a loaded machine reached
        server.kill()
        # Detection takes mission.link_loss_timeout_s (0.8 s median measured); the deadline
        # only keeps a hang from passing, so it is generous for a loaded machine.
        fly.wait(timeout=60)
    finally:
        fly.kill()
        server.kill()
    said = fly_said.text() + (fly.stdout.read() if fly.stdout else "")
    assert fly.returncode == 1, said
    assert "link lost" in said
    # the run is still written, marked aborted
    flown = json.loads((tmp_path / "fly" / "summary.json").read_text())
    assert flown["aborted"].startswith("link lost") and flown["success"] is False


def test_signals_while_fly_flies_and_writes_its_folder_lose_nothing(tmp_path):
    """SIGTERM into the mission, then one every 50 ms while the links and devices close and
    the folder is written (as a supervisor that repeats its stop would): exit 130 with the
    whole folder. Before, one landing while the links closed lost the folder."""
    import signal

    mav, dev = free_udp_port(), free_udp_port()
    server, _ = _serve(tmp_path, mav, dev)
    fly = _fly(mav, dev, tmp_path / "fly")
    try:
        fly_said = LineReader(fly.stderr)
        fly_said.wait_for("PX4 found")
        time.sleep(2.0)  # into the mission
        fly.send_signal(signal.SIGTERM)
        for _ in range(60):  # keep signalling until fly has exited
            time.sleep(0.05)
            if fly.poll() is not None:
                break
            fly.send_signal(signal.SIGTERM)
        fly.wait(timeout=60)
    finally:
        fly.kill()
        server.kill()
    said = fly_said.text()
    assert fly.returncode == 130, said
    assert "Traceback" not in said
    flown = json.loads((tmp_path / "fly" / "summary.json").read_text())
    assert flown["interrupted"] is True and flown["source"] == "fly"
    for name in ("run.mcap", "report.html", "timeseries.parquet"):
        assert (tmp_path / "fly" / name).stat().st_size > 0, name


def test_fly_without_hardware_is_a_clear_error(tmp_path):
    res = subprocess.run(
        _qr01("fly", "--devices", "pi", "--planes", PLANES),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert "VL53L5CX" in res.stderr or "vl53l5cx" in res.stderr


@pytest.mark.parametrize("bad", [["--planes", "x"], ["--speed", "100"]])
def test_serve_rejects_bad_input(bad):
    res = subprocess.run(_qr01("sim", "serve", *bad), capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "error" in res.stderr
