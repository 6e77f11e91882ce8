"""Bad command-line input: a one-line error and exit 2, never a traceback and never a hang
(hardening issue). Exit 1 keeps meaning "the job ran and a landing failed"."""

from __future__ import annotations

import json
import os

import pytest

from qr01.cli import EXIT_BAD_INPUT, main


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own errors
        code = e.code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


@pytest.fixture
def files(tmp_path):
    f = {}
    f["utf8"] = tmp_path / "bad.json"
    f["utf8"].write_bytes(b"\xff\xfe\x00bad")
    f["deep"] = tmp_path / "deep.json"
    f["deep"].write_text("[" * 5000)
    f["bigint"] = tmp_path / "big.json"
    f["bigint"].write_text(
        json.dumps({"distance_mm": [0] * 64, "target_status": [5] * 64}).replace(
            '"distance_mm": [0', '"distance_mm": [1' + "0" * 5000
        )
    )
    f["fifo"] = tmp_path / "fifo"
    os.mkfifo(f["fifo"])
    f["toml"] = tmp_path / "bad.toml"
    f["toml"].write_bytes(b"[gear]\nleg_m = \xff\n")
    f["file"] = tmp_path / "a_file"
    f["file"].write_text("x")
    return f


@pytest.mark.parametrize(
    "argv, words",
    [
        (["perceive", "{utf8}"], "not UTF-8"),
        (["perceive", "{deep}"], "nested too deeply"),
        (["perceive", "{bigint}"], "not valid JSON"),
        (["perceive", "/dev/zero"], "not a regular file"),  # an unbounded read before
        (["perceive", "{fifo}"], "not a regular file"),  # blocked for ever before
        (["simulate", "--config", "{toml}"], "not UTF-8"),
        (["simulate", "--config", "{fifo}"], "not a regular file"),
        (["simulate", "--seed", "-1"], "--seed"),
        (["perceive", "--rays", "--seed", "-1"], "--seed"),
        (["fly", "--seed", "-1", "--devices", "sim"], "--seed"),
        (["simulate", "--wind-from-deg", "inf"], "--wind-from-deg"),
        (["simulate", "--out", "{file}"], "is a file"),
        (["simulate", "--out", "{file}/sub"], "under a file"),
        (["sim", "serve", "--devices-port", "70000"], "65535"),
        (["fly", "--connect", "serial0:57600", "--devices", "sim"], "--connect"),
        (["fly", "--connect", "udpin:127.0.0.1:99999", "--devices", "sim"], "65535"),
        (["fly", "--link", "dds", "--dds-domain", "233", "--devices", "sim"], "[0, 232]"),
        (["fly", "--dds-domain", "3", "--devices", "sim"], "--dds-domain needs --link dds"),
        (["fly", "--link", "dds", "--plane-fixes", "--devices", "sim"], "--plane-fixes needs"),
        (
            ["fly", "--link", "dds", "--dds-namespace", "px4-6", "--devices", "sim"],
            "--dds-namespace",
        ),
        (["fly", "--dds-namespace", "px4_6", "--devices", "sim"], "--dds-namespace needs --link"),
        (
            ["sim", "px4", "--bridge-only", "--dds-namespace", "px4_6"],
            "--dds-namespace needs --link dds",
        ),
        (["sim", "serve", "--max-time-s", "nan"], "--max-time-s"),
        (["campaign", "--trials", "2", "--seed", "-1", "--out", "{file}x"], "--seed"),
        (["campaign", "--trials", "2", "--out", "{file}"], "is a file"),  # a traceback before
        (["campaign", "--trials", "2", "--out", "{file}/sub"], "cannot create the folder"),
    ],
)
def test_bad_input_is_a_clear_error(argv, words, files, capsys):
    argv = [a.format(**{k: str(v) for k, v in files.items()}) for a in argv]
    code, err = _run(argv, capsys)
    assert code == EXIT_BAD_INPUT, err
    assert words in err
