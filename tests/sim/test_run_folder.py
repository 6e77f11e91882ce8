"""Run folders: a rerun replaces the earlier run cleanly, bad --out is a clear error, and
SIGTERM still leaves a summary and a readable MCAP (hardening issue)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from qr01.log.run_folder import (
    MANIFEST,
    RunFolderError,
    default_run_folder,
    prepare_run_folder,
    record_outputs,
)


def _earlier_run(out):
    """A folder as a finished QR01 run leaves it: files and their manifest."""
    prepare_run_folder(out)
    written = [out / "summary.json", out / "fig41_pad_distance.png", out / "snapshots" / "a.png"]
    (out / "snapshots").mkdir()
    for f in written:
        f.write_text("old")
    record_outputs(out, written)
    return written


def test_a_rerun_removes_the_earlier_runs_files_and_nothing_else(tmp_path):
    out = tmp_path / "run"
    _earlier_run(out)
    (out / "notes.txt").write_text("mine")  # not written by QR01: kept
    prepare_run_folder(out)
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "notes.txt"]


def test_a_users_folder_with_a_summary_json_is_left_alone(tmp_path):
    """Before: any folder holding a summary.json lost its figures, report.html, metadata.yaml
    and snapshots (21 of a user's 23 files in one test)."""
    names = ["summary.json", "report.html", "metadata.yaml", "run.mcap", "timeseries.parquet"]
    names += [f"figure{i}.png" for i in range(15)] + ["clip.mp4", "notes.txt"]
    for n in names:
        (tmp_path / n).write_text("the user's")
    (tmp_path / "snapshots").mkdir()
    (tmp_path / "snapshots" / "touchdown.png").write_text("the user's")
    prepare_run_folder(tmp_path)
    kept = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert kept == sorted([*names, "snapshots/touchdown.png", MANIFEST])
    files = [p for p in tmp_path.rglob("*") if p.is_file() and p.name != MANIFEST]
    assert all(p.read_text() == "the user's" for p in files)


def test_a_manifest_cannot_point_outside_the_folder(tmp_path):
    out, victim = tmp_path / "run", tmp_path / "victim.txt"
    victim.write_text("x")
    out.mkdir()
    (out / MANIFEST).write_text(
        json.dumps({"started_ns": 0, "files": ["../victim.txt", str(victim)]})
    )
    prepare_run_folder(out)
    assert victim.exists()


def test_an_unfinished_runs_files_are_ours_and_older_ones_are_not(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("the user's, from before")
    old = time.time_ns() - 10**9
    os.utime(out / "summary.json", ns=(old, old))
    prepare_run_folder(out)  # the run starts, writes its MCAP live, and is killed
    (out / "run.mcap").write_text("partial")
    prepare_run_folder(out)
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "summary.json"]


def test_a_folder_that_is_not_a_run_is_left_alone(tmp_path):
    (tmp_path / "photo.png").write_bytes(b"x")
    prepare_run_folder(tmp_path)
    assert (tmp_path / "photo.png").exists()


def test_a_real_run_lists_every_file_it_wrote(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "qr01.cli",
            "simulate",
            "--planes",
            "5:0",
            "--localization",
            "truth",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    listed = set(json.loads((out / MANIFEST).read_text())["files"])
    on_disk = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()} - {MANIFEST}
    assert listed == on_disk and {"summary.json", "run.mcap", "report.html"} <= listed


def test_bad_out_is_a_clear_error(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(RunFolderError, match="is a file"):
        prepare_run_folder(f)
    with pytest.raises(RunFolderError, match="under a file"):
        prepare_run_folder(f / "sub")


def test_default_names_do_not_collide():
    assert default_run_folder() != default_run_folder()


def test_simulate_on_sigterm_writes_its_summary_and_mcap(tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "qr01.cli", "simulate", "--out", str(out), "--no-plots"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "COLUMNS": "120"},
    )
    deadline = time.monotonic() + 60
    while not (out / "run.mcap").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # flying by now
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["success"] is False
    with (out / "run.mcap").open("rb") as f:
        assert make_reader(f).get_summary() is not None  # finished file with its index


# ------------------------------------------------------- issue 21, item 12: interrupted runs


def test_unfinished_planes_are_interrupted_not_failed(cfg):
    from qr01.log.summary import Verdict, landing_outcome, run_success
    from qr01.ports import Attempt, AttemptOutcome
    from qr01.world import Plane, thesis_world

    plane = thesis_world(0).planes[1]
    done = Attempt(0, AttemptOutcome.REFUSED)
    none = Verdict(
        False, False, "never came to rest on the plane", (False, False), None, None, None, None
    )
    o = landing_outcome(cfg, plane, none, Attempt(1), interrupted=True)
    assert (o.attempted, o.interrupted, o.landed, o.correctly_refused) == (False, True, False, None)
    assert "never came to rest" not in (o.failure or "")
    # a run stopped before its planes were flown is not a successful one (it read as one)
    steep = Plane(35.0, 0.0, (3.0, 0.0, 0.4))  # beyond the gear's 28.45 deg: refusing is right
    assert not run_success([o])
    assert run_success([landing_outcome(cfg, steep, none, done, interrupted=True)])
    failed = landing_outcome(cfg, plane, none, Attempt(1))  # a run that ended on its own
    assert failed.attempted and not failed.interrupted
    assert not landing_outcome(cfg, plane, none, done, interrupted=True).interrupted


def test_signals_while_the_folder_is_written_lose_nothing(tmp_path):
    """SIGTERM while flying, then more SIGTERMs while the summary, figures and report are
    written: the first ends the flight, the others wait until the folder is complete.
    Before, a second signal lost report.html and the figures, and the planes not yet flown
    read as failed landings ("never came to rest")."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "qr01.cli",
            "simulate",
            "--localization",
            "truth",
            "--out",
            str(out),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "COLUMNS": "120"},
    )
    deadline = time.monotonic() + 120
    while not (out / "run.mcap").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # flying to the first plane by now
    proc.send_signal(signal.SIGTERM)
    for _ in range(40):  # keep signalling through the writing of the folder
        time.sleep(0.05)
        if proc.poll() is not None:
            break
        proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    unfinished = [o for o in summary["landings"] if o["interrupted"]]
    assert unfinished, summary["landings"]
    assert all(not o["attempted"] and not o["landed"] for o in unfinished)
    assert not any("never came to rest" in (o["failure"] or "") for o in unfinished)
    assert (out / "report.html").stat().st_size > 0
    assert list(out.glob("*.png")), sorted(p.name for p in out.iterdir())
    listed = set(json.loads((out / MANIFEST).read_text())["files"])
    assert {"summary.json", "report.html", "run.mcap"} <= listed
