"""The Pi's footprint: ``qr01 fly`` and ``qr01 perceive`` run without MuJoCo, matplotlib or
pyarrow, checked in a fresh interpreter (an import cached by pytest would hide it)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("mujoco", "matplotlib", "pyarrow")

PROBE = """
import runpy, sys
sys.argv = ["qr01", *{argv!r}]
try:
    from qr01.cli.main import main
    code = main(sys.argv[1:])
except SystemExit as e:
    code = e.code
heavy = [m for m in {heavy!r} if m in sys.modules]
print("HEAVY=" + ",".join(heavy))
sys.exit(0)
"""


def _loaded(argv: list[str]) -> list[str]:
    code = PROBE.format(argv=argv, heavy=HEAVY)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    line = [x for x in out.stdout.splitlines() if x.startswith("HEAVY=")]
    assert line, out.stdout + out.stderr
    return [m for m in line[-1].removeprefix("HEAVY=").split(",") if m]


def _frame(tmp_path):
    path = tmp_path / "frame.json"
    path.write_text(json.dumps({"distance_mm": [1000] * 64, "target_status": [5] * 64}))
    return str(path)


@pytest.mark.parametrize(
    "argv",
    [["fly", "--help"], ["--help"], ["perceive", "FRAME"], ["perceive", "FRAME", "--json"]],
)
def test_pi_commands_stay_light(argv, tmp_path):
    argv = [_frame(tmp_path) if a == "FRAME" else a for a in argv]
    assert _loaded(argv) == []


def test_the_probe_sees_heavy_imports(tmp_path):
    # not vacuous: a command that does need MuJoCo shows up
    assert "mujoco" in _loaded(["stand", "--slope-deg", "5", "--duration-s", "0.1", "--json"])
