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

from qr01.log.run_folder import RunFolderError, default_run_folder, prepare_run_folder


def test_a_rerun_leaves_no_stale_files(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    (out / "fig41_pad_distance.png").write_bytes(b"old")
    (out / "notes.txt").write_text("mine")  # not a run output: kept
    prepare_run_folder(out)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_folder_that_is_not_a_run_is_left_alone(tmp_path):
    (tmp_path / "photo.png").write_bytes(b"x")
    prepare_run_folder(tmp_path)
    assert (tmp_path / "photo.png").exists()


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
    assert summary["interrupted"] is True
    with (out / "run.mcap").open("rb") as f:
        assert make_reader(f).get_summary() is not None  # finished file with its index
