"""Monte Carlo campaigns: determinism across executors, resume after a kill, Wilson intervals,
re-running a trial alone, and the CLI."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import loopback_netns_prefix
from scipy.stats import binomtest

from qr01.campaign import (
    CampaignError,
    CampaignParams,
    CampaignStore,
    campaign_scenario,
    reproduce_command,
    run_campaign,
    trial_scenario,
    wilson_interval,
)
from qr01.campaign.scenarios import config_digest, parse_slope_range
from qr01.campaign.stats import bin_edges, by_bin, failure_reason
from qr01.campaign.store import COLUMNS, deterministic
from qr01.cli import main
from qr01.sim.run import LandingOutcome

N_TRIALS = 8
WIND = 2.0


def _params(cfg, **kw) -> CampaignParams:
    base = dict(
        trials=N_TRIALS,
        seed=7,
        slope_deg=(0.0, 25.0),
        wind_mps=WIND,
        noise=True,
        gear="kinematic",  # the faster gear: these tests check the machinery, not the gear
        config_sha256=config_digest(cfg),
    )
    return CampaignParams(**(base | kw))


def _cli_args(out: Path, trials: int = N_TRIALS, *extra: str) -> list[str]:
    return [
        "campaign",
        "--trials",
        str(trials),
        "--seed",
        "7",
        "--slope-deg",
        "0:25",
        "--wind-mps",
        str(WIND),
        "--gear",
        "kinematic",
        "--localization",
        "truth",  # as _params: these tests check the machinery
        "--out",
        str(out),
        *extra,
    ]


@pytest.fixture(scope="module")
def baseline(cfg, tmp_path_factory) -> pa.Table:
    """An uninterrupted campaign in one local worker: the reference table."""
    with CampaignStore(tmp_path_factory.mktemp("baseline"), _params(cfg)) as store:
        info = run_campaign(cfg, store, workers=1)
        assert info.trials_run == N_TRIALS and not info.interrupted
        return store.table()


# ----------------------------------------------------------------------- statistics


def _wilson_closed(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson (1927): (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)."""
    p = k / n
    c = p + z * z / (2 * n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (c - h) / (1 + z * z / n), (c + h) / (1 + z * z / n)


@pytest.mark.parametrize("k, n", [(0, 10), (10, 10), (7, 10), (981, 1000), (500, 500)])
def test_wilson_interval_on_known_counts(k, n):
    lo, hi = wilson_interval(k, n)
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert (lo, hi) == pytest.approx(_wilson_closed(k, n), abs=1e-12)
    assert (lo, hi) == pytest.approx((ref.low, ref.high), abs=1e-9)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


def test_wilson_interval_textbook_values():
    # 7/10 at 95 %: [0.3968, 0.8922] (e.g. Newcombe 1998, method 3); 0/10: upper 0.2775
    assert wilson_interval(7, 10) == pytest.approx((0.3968, 0.8922), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    with pytest.raises(ValueError):
        wilson_interval(1, 0)


def test_slope_bins_cover_the_range_and_keep_the_top_edge():
    edges = bin_edges(0.0, 25.0, 5.0)
    assert list(edges) == [0, 5, 10, 15, 20, 25]
    bins = by_bin([0.0, 4.99, 5.0, 25.0], [True, False, True, True], edges)
    assert [b["trials"] for b in bins] == [2, 1, 0, 0, 1]
    assert bins[0]["rate"] == 0.5 and bins[2]["rate"] is None
    assert list(bin_edges(3.0, 3.0, 5.0)) == [3.0, 3.0]


def test_failure_reasons_drop_numbers_but_keep_names():
    assert failure_reason("tilt at rest 6.1 deg; slide 2.3 cm") == "tilt at rest # deg; slide # cm"
    assert failure_reason("body or propeller contact: prop2") == "body or propeller contact: prop2"
    assert failure_reason(None) is None


# ------------------------------------------------------------------------ scenarios


def test_trial_scenario_equals_the_campaign_scenario(cfg):
    params = _params(cfg, slope_deg=(2.5, 21.0), wind_mps=2.75)
    for i in (0, 3, 41):
        assert trial_scenario(f"7:{i}", "2.5:21", 2.75) == campaign_scenario(params, i)
    off = _params(cfg, noise=False)
    assert trial_scenario("7:2", "0:25", WIND, tof_noise=False) == campaign_scenario(off, 2)
    assert "--no-tof-noise" in reproduce_command(off, 2)


@pytest.mark.parametrize("text, flag", [("7", "--trial"), ("-1:3", "--trial"), ("a:b", "--trial")])
def test_trial_scenario_rejects_bad_trials(text, flag):
    with pytest.raises(CampaignError, match=flag):
        trial_scenario(text, "0:25", 0.0)


@pytest.mark.parametrize("text", ["25:0", "0:90", "-1:5", "5", "x:y", "nan:5"])
def test_bad_slope_ranges_name_the_flag(text):
    with pytest.raises(CampaignError, match="--slope-deg"):
        parse_slope_range(text)


def test_reproduce_command_gives_the_same_outcome(cfg, baseline, tmp_path, capsys):
    """The command the results table prints re-runs the trial alone, to the same outcome."""
    params, i = _params(cfg), 5
    argv = shlex.split(reproduce_command(params, i))
    assert argv[:2] == ["qr01", "simulate"]
    capsys.readouterr()
    main([*argv[1:], "--json", "--no-plots", "--out", str(tmp_path / "rerun")])
    landing = json.loads(capsys.readouterr().out)["landings"][0]
    row = baseline.to_pylist()[i]
    assert row["trial"] == i
    for key in (
        "slope_deg",
        "aspect_deg",
        "landed",
        "attempted",
        "failure",
        "est_slope_deg",
        "est_aspect_deg",
        "tilt_at_rest_deg",
        "touchdown_speed_mps",
        "slide_m",
        "descent_time_s",
    ):
        assert landing[key] == row[key], key


def test_every_landing_field_is_a_column():
    cols = {name for name, _, _ in COLUMNS}
    for f in dataclasses.fields(LandingOutcome):
        if f.name == "pads_in_contact":
            assert {"pad_left_contact", "pad_right_contact"} <= cols
        elif f.name == "interrupted":
            continue  # an interrupted trial is never a row (TrialInterruptedError; rerun)
        else:
            assert f.name in cols, f.name


# ---------------------------------------------------------------------- determinism


def _check_table(table: pa.Table, n: int = N_TRIALS) -> None:
    assert table.column("trial").to_pylist() == list(range(n))  # each once, sorted


def test_same_seed_same_table_with_one_or_two_workers(cfg, baseline, tmp_path):
    _check_table(baseline)
    with CampaignStore(tmp_path, _params(cfg)) as store:
        run_campaign(cfg, store, workers=2)
        table = store.table()
    _check_table(table)
    assert deterministic(table).equals(deterministic(baseline))
    assert len(set(table.column("worker").to_pylist())) == 2


def test_same_table_on_a_ray_local_cluster(baseline, tmp_path, request):
    pytest.importorskip("ray", reason="ray is not installed (pip install 'qr01[ray]')")
    out = tmp_path / "ray"
    # Ray's processes listen on every interface: here, inside a loopback-only namespace
    cmd = [*loopback_netns_prefix(request, required=False), sys.executable, "-m", "qr01.cli"]
    cmd += _cli_args(out, N_TRIALS, "--ray", "local", "--no-plots", "--json")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(r.stdout)["trials"] == N_TRIALS
    table = pq.read_table(out / "results.parquet")
    assert set(table.column("executor").to_pylist()) == {"ray:local"}
    _check_table(table)
    assert deterministic(table).equals(deterministic(baseline))


_WORKER_DIES = """
import json, os, sys
import ray
from qr01.campaign.runner import TrialError, _cancel_at_once, ray_completed, ray_connect

def trial_or_die(i):
    if i == 1:
        os._exit(1)  # the worker dies as an out-of-memory kill would end it
    return {"trial": i}

ray_connect("local", num_cpus=1)
task = ray.remote(max_retries=0)(trial_or_die)
got = list(ray_completed(range(3), 2, task.remote, _cancel_at_once))
ray.shutdown()
print(json.dumps([r if isinstance(r, dict) else r.__dict__ for r in got]))
"""


def test_a_ray_task_whose_worker_dies_is_an_errored_trial_not_a_crash(request):
    pytest.importorskip("ray", reason="ray is not installed (pip install 'qr01[ray]')")
    cmd = [*loopback_netns_prefix(request, required=False), sys.executable, "-c", _WORKER_DIES]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.splitlines()[-1])
    assert sorted(g["trial"] for g in got if "reason" not in g) == [0, 2]
    (err,) = [g for g in got if "reason" in g]
    assert err["trial"] == 1 and err["reason"] == "exception", err
    assert "died" in err["error"].lower(), err


# --------------------------------------------------------------------------- resume


def _start(out: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "qr01.cli", *_cli_args(out, N_TRIALS, "--workers", "2")]
    # own session: the kill below takes the driver and its workers, as a crash of the job would
    return subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )


def _wait_rows(out: Path, n: int, proc: subprocess.Popen, timeout_s: float = 300.0) -> None:
    t0 = time.monotonic()
    while len(list((out / "trials").glob("trial-*.parquet"))) < n:
        assert proc.poll() is None, "campaign ended before it could be interrupted"
        assert time.monotonic() - t0 < timeout_s, "no trials written"
        time.sleep(0.05)


def test_resume_after_sigterm_and_kill_9(cfg, baseline, tmp_path, capsys):
    out = tmp_path / "camp"
    proc = _start(out)
    _wait_rows(out, 2, proc)
    proc.send_signal(signal.SIGTERM)  # graceful: rows kept, exit 130
    # the workers finish or drop their trial first; the deadline only catches a hang (a
    # loaded machine took over 30 s)
    assert proc.wait(timeout=180) == 130
    proc = _start(out)
    _wait_rows(out, 4, proc)
    os.killpg(proc.pid, signal.SIGKILL)  # no chance to clean up
    proc.wait(timeout=60)
    written = sorted(int(p.stem.split("-")[1]) for p in (out / "trials").glob("trial-*.parquet"))
    assert 4 <= len(written) < N_TRIALS
    capsys.readouterr()
    assert main([*_cli_args(out), "--workers", "2", "--json", "--no-plots"]) == 0
    summary = json.loads(capsys.readouterr().out)
    with CampaignStore(out, _params(cfg)) as store:
        table = store.table()
    _check_table(table)
    assert deterministic(table).equals(deterministic(baseline))
    assert summary["trials"] == N_TRIALS and summary["complete"]
    assert len(summary["sessions"]) >= 2  # throughput counts every run that wrote rows


def test_resume_with_other_parameters_is_refused(cfg, tmp_path):
    CampaignStore(tmp_path, _params(cfg)).close()
    with pytest.raises(CampaignError, match=re.escape("--wind-mps 2.0 (now 3.0)")):
        CampaignStore(tmp_path, _params(cfg, wind_mps=3.0))
    assert main(_cli_args(tmp_path, N_TRIALS, "--seed", "8")) == 2


# ------------------------------------------------------------------------------ CLI


def test_small_cli_campaign_json(tmp_path, capsys):
    out = tmp_path / "cli"
    capsys.readouterr()
    rc = main([*_cli_args(out, 3), "--workers", "1", "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == (0 if summary["succeeded"] == 3 else 1)
    for key in (
        "trials",
        "succeeded",
        "success_rate",
        "ci95",
        "by_slope",
        "failures",
        "trials_per_minute",
        "failed_trials",
    ):
        assert key in summary, key
    assert summary["trials"] == 3 and summary["trials_per_minute"] > 0
    lo, hi = summary["ci95"]
    assert lo <= summary["success_rate"] <= hi
    assert [b["range"] for b in summary["by_slope"]] == [
        [0, 5],
        [5, 10],
        [10, 15],
        [15, 20],
        [20, 25],
    ]
    assert sum(b["trials"] for b in summary["by_slope"]) == 3
    assert set(summary["by_slope"][0]) >= {"range", "trials", "succeeded", "rate", "ci95"}
    for name in (
        "summary.json",
        "results.parquet",
        "campaign.json",
        "campaign_success_vs_slope.png",
        "campaign_success_vs_wind.png",
        "campaign_estimate_errors.png",
    ):
        assert (out / name).is_file(), name
    assert json.loads((out / "summary.json").read_text())["trials"] == 3
    # this run against raw mj_step: recomputed from the rows it wrote (one worker)
    lim = summary["physics_limit"]
    sim_s = pq.read_table(out / "results.parquet").column("sim_time_s").to_pylist()
    assert lim["cores"] == 1 and lim["sim_s_per_trial"] == pytest.approx(sum(sim_s) / 3)
    assert lim["raw_real_time_factor"] > 1.0  # mj_step alone runs faster than real time
    expected = 60.0 * lim["raw_real_time_factor"] / lim["sim_s_per_trial"]
    assert lim["limit_per_minute"] == pytest.approx(expected)
    assert lim["fraction"] == pytest.approx(lim["trials_per_minute"] / expected)
    assert lim["fraction"] > 0.0


@pytest.mark.parametrize(
    "extra, flag",
    [
        (["--trials", "0"], "--trials"),
        (["--slope-deg", "20:10"], "--slope-deg"),
        (["--slope-deg", "0:81"], "--slope-deg"),
        (["--wind-mps", "-1"], "--wind-mps"),
        (["--ray", "not-an-address"], "--ray"),
        (["--workers", "0"], "--workers"),
    ],
)
def test_bad_input_names_the_flag_and_exits_2(tmp_path, capsys, extra, flag):
    out = tmp_path / "bad"
    assert main([*_cli_args(out, 2), *extra]) == 2
    assert flag in capsys.readouterr().err
    assert not out.exists()  # nothing written for rejected input
