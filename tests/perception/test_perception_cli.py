"""``qr01 perceive``: exit codes, JSON keys, the readable table, and --rays."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qr01.cli import perceive as perceive_cli
from qr01.cli.main import build_parser

REQUIRED_KEYS = {
    "valid",
    "slope_deg",
    "aspect_deg",
    "distance_m",
    "normal",
    "n_valid",
    "n_inliers",
    "rms_m",
}


def run(cfg, argv):
    return perceive_cli.run(build_parser("perceive").parse_args(["perceive", *argv]), cfg)


def rays(cfg, capsys):
    assert run(cfg, ["--rays", "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def write_frame(tmp_path, distance_mm, status, name="frame.json"):
    p = tmp_path / name
    p.write_text(json.dumps({"distance_mm": list(distance_mm), "target_status": list(status)}))
    return str(p)


def level_distances(data, height_m=1.2):
    d = np.array(data["rays"])
    return (height_m / -d[:, 2] * 1000.0).tolist()


def test_rays_json(cfg, capsys):
    data = rays(cfg, capsys)
    assert {"origin_m", "rays", "range_kind"} <= set(data)
    assert data["origin_m"] == list(cfg.tof.position_body_m)
    assert len(data["rays"]) == 64 and data["range_kind"] == "radial"
    np.testing.assert_allclose(np.linalg.norm(data["rays"], axis=1), 1.0)


def test_rays_table(cfg, capsys):
    assert run(cfg, ["--rays"]) == 0
    out = capsys.readouterr().out
    assert "zone rays" in out and "63" in out


@pytest.mark.parametrize("method", ["svd", "robust"])
def test_valid_frame_json(cfg, capsys, tmp_path, method):
    path = write_frame(tmp_path, level_distances(rays(cfg, capsys)), [5] * 64)
    assert run(cfg, [path, "--servo-deg", "0", "--method", method, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert REQUIRED_KEYS <= set(out) and "reason" not in out
    assert out["valid"] is True and out["method"] == method
    assert out["slope_deg"] == pytest.approx(0.0, abs=1e-7)
    assert out["distance_m"] == pytest.approx(1.2)
    assert out["normal"] == pytest.approx([0.0, 0.0, 1.0], abs=1e-9)
    assert out["n_valid"] == 64 and out["n_inliers"] == 64 and out["rms_m"] < 1e-9


def test_no_estimate_still_exits_zero(cfg, capsys, tmp_path):
    d = [1000.0] * 64
    path = write_frame(tmp_path, d, [255] * 64)
    assert run(cfg, [path, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["valid"] is False and "fewer than 3 valid zones" in out["reason"]
    assert REQUIRED_KEYS <= set(out) and out["slope_deg"] is None and out["n_valid"] == 0


def test_shadowed_zones_are_reported(cfg, capsys, tmp_path):
    path = write_frame(tmp_path, level_distances(rays(cfg, capsys)), [5] * 64)
    assert run(cfg, [path, "--servo-deg", "-90", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["n_shadowed"] == 16 and out["n_valid"] == 48 and out["servo_deg"] == -90.0


def test_readable_table(cfg, capsys, tmp_path):
    path = write_frame(tmp_path, level_distances(rays(cfg, capsys)), [5] * 64)
    assert run(cfg, [path]) == 0
    out = capsys.readouterr().out
    assert "landing plane" in out and "slope" in out
    path = write_frame(tmp_path, [0.0] * 64, [5] * 64, "bad.json")
    assert run(cfg, [path]) == 0
    assert "no estimate" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("[]", "expected a JSON object"),
        ('{"distance_mm": [1]}', "missing key"),
        ("nonsense", "not valid JSON"),
        ('{"distance_mm": [1, 2], "target_status": [5, 5]}', "must have 64 values"),
    ],
)
def test_malformed_file_exits_non_zero_with_a_message(cfg, capsys, tmp_path, content, fragment):
    p = tmp_path / "bad.json"
    p.write_text(content)
    assert run(cfg, [str(p), "--json"]) != 0
    captured = capsys.readouterr()
    assert captured.out == "" and fragment in captured.err and "error" in captured.err


def test_bad_arguments_exit_non_zero(cfg, capsys, tmp_path):
    assert run(cfg, ["--json"]) != 0
    assert "FRAME.json" in capsys.readouterr().err
    assert run(cfg, [str(tmp_path / "missing.json")]) != 0
    assert "cannot read" in capsys.readouterr().err
    path = write_frame(tmp_path, [1000.0] * 64, [5] * 64)
    for bad in ("120", "nan"):
        assert run(cfg, [path, "--servo-deg", bad]) != 0
        assert "--servo-deg" in capsys.readouterr().err


def test_json_output_never_contains_nan(cfg, capsys, tmp_path):
    d = [None] * 60 + [1000.0] * 4  # null: no reading
    p = tmp_path / "f.json"
    p.write_text(json.dumps({"distance_mm": d, "target_status": [5] * 64}))
    assert run(cfg, [str(p), "--json"]) == 0
    text = capsys.readouterr().out
    assert "NaN" not in text and json.loads(text)["n_valid"] == 4
