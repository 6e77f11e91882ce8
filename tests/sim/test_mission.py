"""The landing mission end to end in simulation, judged from physics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qr01.cli import main
from qr01.log.store import read_series
from qr01.sim.run import run_mission
from qr01.world import Plane, Scenario, Wind, thesis_world

SUMMARY_KEYS = {
    "slope_deg",
    "aspect_deg",
    "est_slope_deg",
    "est_aspect_deg",
    "landed",
    "failure",
    "pads_in_contact",
    "tilt_at_rest_deg",
    "touchdown_speed_mps",
    "slide_m",
    "descent_time_s",
}


def _single(slope, aspect, seed=0, **kw):
    return Scenario(planes=(Plane(slope, aspect, (3.0, 0.0, 0.4)),), seed=seed, **kw)


def test_default_mission_lands_three_planes(cfg):
    res = run_mission(cfg, thesis_world(0))
    assert res.success
    assert len(res.landings) == 3
    for o in res.landings:
        assert o.landed and o.pads_in_contact == (True, True)
        assert o.tilt_at_rest_deg < 5.0 and o.slide_m < 0.02
        # ToF noise max(7.5 mm, 2.5 % r): about 0.8 deg of slope noise per frame at 1 m
        assert abs(o.est_slope_deg - o.slope_deg) < 2.0
        assert abs((o.est_aspect_deg - o.aspect_deg + 180) % 360 - 180) < 6.0
        assert o.touchdown_speed_mps < 0.5
    s = res.summary()
    assert SUMMARY_KEYS <= set(s["landings"][0])
    assert s["real_time_factor"] > 1.0


@pytest.mark.parametrize("slope", [0.0, 10.0, 20.0, 25.0])
def test_single_landings_matrix(cfg, slope):
    for aspect in (0.0, 135.0, 250.0):
        res = run_mission(cfg, _single(slope, aspect))
        o = res.landings[0]
        assert o.landed, (slope, aspect, o.failure)


def test_steep_plane_is_refused(cfg):
    res = run_mission(cfg, _single(35.0, 60.0))
    o = res.landings[0]
    assert not o.attempted and not o.landed and o.correctly_refused
    assert o.failure.startswith("refused")
    assert res.success  # a correct refusal is a success of the mission
    assert res.series["z"][-1] > 2.0  # climbed back, did not land


def test_lands_with_noise_and_steady_wind(cfg):
    sc = thesis_world(0)
    windy = Scenario(planes=sc.planes, wind=Wind.steady(2.0, 45.0), seed=3, tof_noise=True)
    res = run_mission(cfg, windy)
    assert all(o.landed for o in res.landings), [o.failure for o in res.landings]


def test_same_seed_same_run(cfg):
    sc = _single(15.0, 300.0, seed=9, wind=Wind.steady(1.0, 0.0, 0.3))
    a, b = run_mission(cfg, sc), run_mission(cfg, sc)
    np.testing.assert_array_equal(a.series["x"], b.series["x"])
    np.testing.assert_array_equal(a.series["servo_target"], b.series["servo_target"])
    assert a.landings == b.landings


def test_simulate_cli(tmp_path, capsys):
    code = main(
        [
            "simulate",
            "--planes",
            "20:30,35:0",
            "--gear",
            "kinematic",
            "--out",
            str(tmp_path),
            "--json",
            "--no-plots",
        ]
    )
    s = json.loads(capsys.readouterr().out)
    assert code == 0, s
    assert [o["landed"] for o in s["landings"]] == [True, False]
    assert s["landings"][1]["correctly_refused"] is True
    assert {"sim_time_s", "wall_time_s", "real_time_factor"} <= set(s)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["landings"] == s["landings"]
    series = read_series(tmp_path / "timeseries.parquet")
    assert len(series["t"]) > 100 and np.all(np.diff(series["t"]) > 0)


def test_simulate_rejects_bad_planes(tmp_path, capsys):
    assert main(["simulate", "--planes", "20;30", "--out", str(tmp_path)]) == 2
    assert "--planes item 1" in capsys.readouterr().err
    assert main(["simulate", "--planes", "95:0", "--out", str(tmp_path)]) == 2
    assert "slope_deg" in capsys.readouterr().err
