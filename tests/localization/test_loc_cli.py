"""The command modules, run as the main parser will run them (add_arguments + run)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml

from qr01.cli import calibrate_camera as cli_calibrate
from qr01.cli import localize as cli_localize
from qr01.cli import tagmap as cli_tagmap
from qr01.cli.main import COMMANDS, build_parser
from qr01.localization.render import look_down_pose


def _run(mod, argv, cfg) -> int:
    """Parse as ``qr01 NAME ...`` does (the main parser adds --config and --json)."""
    name = next(n for n, (m, _) in COMMANDS.items() if mod.__name__ == f"qr01.cli.{m}")
    return mod.run(build_parser(name).parse_args([name, *argv]), cfg)


def test_tagmap_writes_everything(cfg, tmp_path, capsys):
    out = tmp_path / "m"
    assert (
        _run(
            cli_tagmap,
            ["--size-m", "1.2x1", "--seed", "4", "--out", str(out), "--page", "A4", "--json"],
            cfg,
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    for name in ("map.yaml", "map.png", "tiles_A4.pdf", "coverage.json"):
        assert (out / name).is_file()
    data = yaml.safe_load((out / "map.yaml").read_text())
    assert len(data["tags"]) == summary["n_tags"]
    assert cv2.imread(str(out / "map.png"), cv2.IMREAD_GRAYSCALE).shape == (1000, 1200)
    assert "worst" in summary["coverage"]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--family", "tag36h11"], "--family"),
        (["--size-m", "5by7"], "WxH"),
        (["--png-mm-per-px", "0.3"], "whole number"),
    ],
)
def test_tagmap_bad_input(cfg, tmp_path, capsys, argv, needle):
    assert _run(cli_tagmap, [*argv, "--out", str(tmp_path / "x")], cfg) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err


@pytest.fixture(scope="module")
def map_dir(tmp_path_factory, small_map):
    d = tmp_path_factory.mktemp("map")
    small_map.save(d / "map.yaml")
    return d


def test_localize_pose_no_pose_and_bad_input(cfg, map_dir, renderer, tmp_path, capsys):
    R, t = look_down_pose(1.0, 1.0, 1.0, 25.0)
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), renderer.render(R, t, blur_px=0.6))
    assert _run(cli_localize, [str(frame), "--map", str(map_dir / "map.yaml"), "--json"], cfg) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["valid"] and np.linalg.norm(np.array(d["position_m"]) - t) < 3e-3

    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 180, np.uint8))
    assert _run(cli_localize, [str(blank), "--map", str(map_dir / "map.yaml"), "--json"], cfg) == 1
    assert json.loads(capsys.readouterr().out)["reason"] == "no tags detected"

    junk = tmp_path / "junk.png"
    junk.write_text("hello")
    bad_map = tmp_path / "bad.yaml"
    bad_map.write_text("family: tag36h11\ntags: []\n")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((240, 320), 180, np.uint8))
    for argv, needle in (
        ([str(junk), "--map", str(map_dir / "map.yaml")], "not an image"),
        ([str(frame), "--map", str(bad_map)], "family"),
        ([str(frame), "--map", str(map_dir / "map.yaml"), "--camera", str(bad_map)], "camera_info"),
        ([str(small), "--map", str(map_dir / "map.yaml")], "320x240"),
    ):
        assert _run(cli_localize, argv, cfg) == 2
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err


def test_calibrate_too_few_views_then_enough(cfg, tmp_path, capsys, board_views):
    files = []
    for k, img in enumerate(board_views(9)):
        files.append(tmp_path / f"v{k}.png")
        cv2.imwrite(str(files[-1]), img)
    out = tmp_path / "camera.yaml"
    assert _run(cli_calibrate, [*map(str, files[:2]), "--out", str(out)], cfg) == 2
    assert "need at least 5" in capsys.readouterr().err
    assert _run(cli_calibrate, [*map(str, files), "--out", str(out), "--json"], cfg) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["fx_px"] == pytest.approx(505.0, rel=0.01)
    info = yaml.safe_load(out.read_text())
    assert info["camera_name"] == cfg.camera.model and info["distortion_model"] == "plumb_bob"
