"""``qr01 campaign --px4``: instances, ports, scheduling, rows and resume without PX4; and, opted
in (``pytest -m px4`` with ``QR01_PX4_BIN``), four trials on two real PX4 SITL at once."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Generator, Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from conftest import loopback_netns_prefix

from qr01.campaign import CampaignError, CampaignParams, CampaignStore, run_campaign
from qr01.campaign import px4 as cpx4
from qr01.campaign.px4 import (
    InstancePool,
    Px4Setup,
    Px4TrialError,
    instance_numbers,
    px4_row,
    schedule,
)
from qr01.campaign.scenarios import PX4, campaign_scenario, config_digest, reproduce_command
from qr01.cli import main
from qr01.sim.px4_sitl import PX4_BIN_ENV, claim_instance

SRC = Path(__file__).resolve().parents[2] / "src"


def _params(cfg, **kw) -> CampaignParams:
    base = dict(
        trials=4,
        seed=3,
        slope_deg=(0.0, 25.0),
        wind_mps=2.0,
        noise=True,
        gear="linkage",
        config_sha256=config_digest(cfg),
        localization="gps",
        autopilot=PX4,
    )
    return CampaignParams(**(base | kw))


# ------------------------------------------------------------------ instances and ports


def test_instances_from_a_base_must_all_be_free():
    assert instance_numbers(2, 2, lambda n: True) == [2, 3]
    with pytest.raises(CampaignError, match=r"PX4 instance 3 is in use.*--px4-instance-base"):
        instance_numbers(2, 2, lambda n: n != 3)
    with pytest.raises(CampaignError, match=r"--px4-instance-base must be in \[0, 8\]"):
        instance_numbers(2, 9, lambda n: True)
    with pytest.raises(CampaignError, match=r"--px4-instances must be in \[1, 10\]"):
        instance_numbers(0, None, lambda n: True)


def test_without_a_base_the_lowest_free_instances_are_taken():
    taken = {0, 1, 5, 6}
    assert instance_numbers(3, None, lambda n: n not in taken) == [2, 3, 4]
    with pytest.raises(CampaignError, match=r"only 6 PX4 instances are free"):
        instance_numbers(7, None, lambda n: n not in taken)


def test_the_pool_gives_each_instance_to_one_trial_at_a_time():
    pool = InstancePool([3, 2])
    assert [pool.take(), pool.take()] == [2, 3] and len(pool) == 0
    with pytest.raises(IndexError):
        pool.take()
    pool.give(3)
    with pytest.raises(ValueError, match="not taken"):
        pool.give(3)
    with pytest.raises(ValueError, match="not taken"):
        pool.give(7)


def test_schedule_never_runs_two_trials_on_one_instance():
    busy: set[int] = set()
    lock = threading.Lock()
    seen: list[tuple[int, int]] = []
    both = threading.Barrier(2, timeout=60)  # the first two trials must run at the same time

    def trial(index: int, instance: int) -> int:
        with lock:
            assert instance not in busy, f"instance {instance} given twice"
            busy.add(instance)
            seen.append((index, instance))
        if index < 2:
            both.wait()
        with lock:
            busy.remove(instance)
        return index

    with ThreadPoolExecutor(8) as ex:  # more threads than instances: the pool must limit
        got = list(schedule(range(12), [4, 2], lambda i, n: ex.submit(trial, i, n)))
    assert sorted(got) == list(range(12))
    assert sorted(i for i, _ in seen) == list(range(12)) and {n for _, n in seen} == {2, 4}


def test_a_trial_that_raises_ends_the_schedule_with_its_error():
    def trial(index: int, instance: int) -> int:
        if index == 1:
            raise KeyboardInterrupt  # as TrialInterruptedError comes back from a worker
        return index

    with ThreadPoolExecutor(1) as ex, pytest.raises(KeyboardInterrupt):
        list(schedule(range(4), [2], lambda i, n: ex.submit(trial, i, n)))


# ------------------------------------------------------------------ rows


def _summary(cfg, params: CampaignParams, index: int, **kw: Any) -> dict[str, Any]:
    """A ``qr01 sim px4`` summary.json of a landing on trial ``index``'s plane."""
    plane = campaign_scenario(params, index).planes[0]
    landing = {
        "slope_deg": plane.slope_deg,
        "aspect_deg": plane.aspect_deg,
        "est_slope_deg": plane.slope_deg + 0.5,
        "est_aspect_deg": plane.aspect_deg,
        "attempted": True,
        "landed": True,
        "failure": None,
        "pads_in_contact": [True, True],
        "tilt_at_rest_deg": 1.2,
        "touchdown_speed_mps": 0.15,
        "slide_m": 1e-5,
        "descent_time_s": 7.0,
        "correctly_refused": None,
        "interrupted": False,
        "onboard_landed": None,
        "onboard_failure": None,
    }
    s = {
        "landings": [landing],
        "sim_time_s": 30.0,
        "wall_time_s": 20.0,
        "real_time_factor": 1.5,
        "aborted": None,
        "px4": {"exited_by_itself": False, "ended": "mission over"},
        "fly": {"error": None},
    }
    return s | kw


def test_a_row_from_sim_px4s_summary(cfg):
    params = _params(cfg)
    row = px4_row(params, 1, _summary(cfg, params, 1), 3)
    assert row["success"] and row["autopilot"] == "px4" and row["px4_instance"] == 3
    assert row["slope_error_deg"] == pytest.approx(0.5)
    assert row["real_time_factor"] == 1.5 and row["sim_time_s"] == 30.0
    assert row["slope_deg"] == campaign_scenario(params, 1).planes[0].slope_deg


def test_an_aborted_mission_is_a_failed_landing_and_a_dead_px4_no_outcome(cfg):
    params = _params(cfg)
    row = px4_row(params, 0, _summary(cfg, params, 0, aborted="the autopilot left offboard"), 2)
    assert not row["success"] and "left offboard" in row["failure"]
    assert row["failure_reason"] == "mission aborted: the autopilot left offboard"
    gone = _summary(cfg, params, 0, px4={"exited_by_itself": True, "ended": "PX4 exited"})
    with pytest.raises(Px4TrialError, match="instance 2"):
        px4_row(params, 0, gone, 2)
    with pytest.raises(Px4TrialError, match="connect"):
        px4_row(params, 0, _summary(cfg, params, 0, fly={"error": "could not connect"}), 2)


def test_px4_flies_gps_or_vision_and_a_campaign_stays_on_its_autopilot(cfg, tmp_path):
    with pytest.raises(CampaignError, match=r"--localization with --px4.*gps, vision-model"):
        _params(cfg, localization="truth")
    CampaignStore(tmp_path / "c", _params(cfg)).close()
    with pytest.raises(CampaignError, match=r"--px4 px4 \(now in-process\)"):
        CampaignStore(tmp_path / "c", _params(cfg, autopilot="in-process"))
    cmd = reproduce_command(_params(cfg), 2)
    assert cmd.startswith("qr01 sim px4 --trial 3:2 --slope-deg 0:25 --wind-mps 2")


def test_resume_runs_only_the_trials_not_done_on_px4(cfg, tmp_path, monkeypatch):
    """run_campaign with --px4 asks PX4 for exactly the trials still to do, and stores what
    comes back as every campaign does: a resume after an interrupt loses and repeats none."""
    asked: list[list[int]] = []

    def fake_rows(cfg_, params, indices: Iterable[int], setup, out) -> Generator[Any, None, None]:
        todo = list(indices)
        asked.append(todo)
        for k, i in enumerate(todo):
            if len(asked) == 1 and k == 2:
                raise KeyboardInterrupt  # the first session is stopped after two trials
            row = px4_row(params, i, _summary(cfg, params, i), setup.instances[k % 2])
            yield row | {"wall_s": 20.0, "worker": "test", "finished_unix": 1.0 + i}

    monkeypatch.setattr(cpx4, "px4_rows", fake_rows)
    setup = Px4Setup(Path("/bin/true"), (2, 3))
    with CampaignStore(tmp_path / "c", _params(cfg)) as store:
        first = run_campaign(cfg, store, px4=setup)
    assert first.interrupted and first.trials_run == 2 and first.executor == "px4:2,3"
    with CampaignStore(tmp_path / "c", _params(cfg)) as store:
        assert store.todo() == [2, 3]
        second = run_campaign(cfg, store, px4=setup)
        table = store.table()
    assert asked == [[0, 1, 2, 3], [2, 3]] and not second.interrupted
    assert table.column("trial").to_pylist() == [0, 1, 2, 3]
    assert set(table.column("px4_instance").to_pylist()) == {2, 3}
    with CampaignStore(tmp_path / "c", _params(cfg)) as store:  # without --px4: refused
        with pytest.raises(CampaignError, match="without --px4"):
            run_campaign(cfg, store, workers=1)


@pytest.mark.parametrize(
    ("keep", "landed", "kept"),
    [("failed", True, False), ("failed", False, True), ("all", True, True)],
)
def test_which_trial_folders_are_kept(cfg, tmp_path, monkeypatch, keep, landed, kept):
    """A trial's folder (its ULog, console, fly/ run) stays if it failed, or with keep="all"
    always; PX4's working folder and etc overlay never stay (the ULog was copied out)."""
    import qr01.sim.px4_run as px4_run

    params = _params(cfg)

    def fake_run_px4(cfg_, scenario, out: Path, **kw: Any) -> Any:
        for name in ("px4", "px4-etc", "fly"):
            (out / name).mkdir(parents=True)
        (out / "px4.ulg").write_bytes(b"ULog")
        summary = _summary(cfg, params, 1)
        summary["landings"][0] |= {"landed": landed, "failure": None if landed else "tipped"}
        return px4_run.Px4RunResult(summary, out)

    monkeypatch.setattr(px4_run, "run_px4", fake_run_px4)
    row = cpx4.run_px4_trial(cfg, params, 1, 2, Path("/bin/true"), tmp_path, keep)
    assert row["success"] == landed
    folder = cpx4.trial_folder(tmp_path, 1)
    assert folder.exists() == kept
    if kept:
        assert sorted(p.name for p in folder.iterdir()) == ["fly", "px4.ulg"]
    with pytest.raises(ValueError, match="keep must be one of failed, all"):
        Px4Setup(Path("/bin/true"), (2,), keep="none")


# ------------------------------------------------------------------ the CLI


def _fake_build(tmp_path: Path) -> Path:
    px4 = tmp_path / "build" / "bin" / "px4"
    px4.parent.mkdir(parents=True)
    px4.write_text("#!/bin/sh\nexit 0\n")
    px4.chmod(0o755)
    posix = tmp_path / "build" / "etc" / "init.d-posix"
    (posix / "airframes").mkdir(parents=True)
    (posix / "rcS").write_text("")
    return px4


def _campaign(out: Path, *extra: str) -> list[str]:
    return ["campaign", "--trials", "2", "--localization", "gps", "--out", str(out), *extra]


def test_cli_refuses_a_missing_or_non_executable_binary(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(PX4_BIN_ENV, raising=False)
    out = tmp_path / "c"
    assert main(_campaign(out, "--px4")) == 2
    assert "--px4-bin" in capsys.readouterr().err
    assert main(_campaign(out, "--px4", "--px4-bin", str(tmp_path / "nope"))) == 2
    assert "does not exist" in capsys.readouterr().err
    px4 = _fake_build(tmp_path)
    px4.chmod(0o644)
    assert main(_campaign(out, "--px4", "--px4-bin", str(px4))) == 2
    err = capsys.readouterr().err
    assert "not executable" in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert not out.exists()  # nothing written for rejected flags
    assert main(_campaign(out, "--px4-instances", "2")) == 2
    assert "--px4-instances needs --px4" in capsys.readouterr().err
    assert main(_campaign(out, "--px4-keep", "all")) == 2
    assert "--px4-keep needs --px4" in capsys.readouterr().err


def test_cli_refuses_an_instance_that_is_taken(tmp_path, capsys):
    px4 = _fake_build(tmp_path)
    try:
        held = claim_instance(9)  # as another qr01 sim px4 would hold it
    except Exception:
        pytest.skip("PX4 instance 9 is in use on this machine")
    try:
        code = main(
            _campaign(
                tmp_path / "c",
                *("--px4", "--px4-bin", str(px4), "--px4-instances", "1"),
                *("--px4-instance-base", "9"),
            )
        )
    finally:
        held.release()
    assert code == 2
    assert "PX4 instance 9 is in use" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_cli_px4_flags_that_do_not_fit_ray_or_workers(tmp_path, capsys):
    """Refused before anything connects (a Ray address here that nothing serves) and before
    the folder is made, each in one line naming the flag."""
    out = tmp_path / "c"
    cases = [
        (("--px4", "--workers", "2"), "--workers and --px4 cannot be combined"),
        (("--px4", "--ray", "local", "--px4-instance-base", "3"), "--px4-instance-base needs"),
        (("--px4", "--ray", "127.0.0.1:1", "--px4-instances", "2"), "qr01_px4 resource"),
        (("--px4", "--ray", "local", "--px4-instances", "11"), "--px4-instances must be in"),
    ]
    for flags, words in cases:
        assert main(_campaign(out, *flags)) == 2, flags
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_a_px4_setup_is_local_instances_or_ray_slots_never_both(tmp_path):
    px4 = _fake_build(tmp_path)
    assert Px4Setup(px4, (0, 1)).slots() == 2 and not Px4Setup(px4, (0, 1)).ray
    assert Px4Setup(px4, (), ray_instances=3).ray_resources() == {cpx4.PX4_RAY_RESOURCE: 3.0}
    for bad in ({"instances": ()}, {"instances": (0,), "ray_instances": 2}):
        with pytest.raises(ValueError, match="instances"):
            Px4Setup(px4, **bad)


def test_a_ray_node_that_cannot_fly_px4_gives_a_trial_error_not_a_crash(cfg, tmp_path):
    """What a Ray task returns on a node without a usable PX4 (here: a build that exits at
    once, or a network that is not loopback only): an error row, recorded and retried on
    resume, never an exception that would end the driver's campaign."""
    from qr01.campaign.runner import TrialError

    params = _params(cfg, trials=1)
    res = cpx4.run_px4_trial_on_node(cfg, params, 0, _fake_build(tmp_path), tmp_path, "failed")
    assert isinstance(res, TrialError) and res.trial == 0 and res.error, res
    missing = cpx4.run_px4_trial_on_node(cfg, params, 0, tmp_path / "nope", tmp_path, "failed")
    assert isinstance(missing, TrialError) and "does not exist" in missing.error


# ------------------------------------------------------------------ real PX4 (opt in)


@pytest.mark.px4
def test_four_trials_on_two_px4_instances_at_once(request, tmp_path):
    px4_bin = os.environ.get(PX4_BIN_ENV)
    if not px4_bin:
        pytest.skip(f"set {PX4_BIN_ENV} to PX4 SITL's build/px4_sitl_default/bin/px4")
    prefix = loopback_netns_prefix(request)
    out = tmp_path / "c"
    cmd = [*prefix, sys.executable, "-m", "qr01.cli", "campaign", "--px4", "--px4-bin", px4_bin]
    cmd += ["--px4-instances", "2", "--trials", "4", "--wind-mps", "2", "--localization", "gps"]
    cmd += ["--out", str(out), "--json", "--no-plots"]
    if os.environ.get("QR01_PX4_TEST_INSTANCE_BASE"):  # a machine whose other PX4s use 0, 1
        cmd += ["--px4-instance-base", os.environ["QR01_PX4_TEST_INSTANCE_BASE"]]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=3600, env=env)
    assert r.returncode in (0, 1), r.stderr[-3000:]
    summary = json.loads(r.stdout)
    assert summary["trials"] == 4 and summary["errored"] == 0
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert sorted(r["trial"] for r in rows) == [0, 1, 2, 3]
    assert {r["px4_instance"] for r in rows} == set(summary["px4"]["instances"])
    assert all(r["autopilot"] == "px4" and r["real_time_factor"] > 0 for r in rows)
    # both instances flew at once: two trials of different instances overlap in time
    spans = [
        (r["finished_unix"] - r["wall_s"], r["finished_unix"], r["px4_instance"]) for r in rows
    ]
    assert any(a0 < b1 and b0 < a1 and na != nb for a0, a1, na in spans for b0, b1, nb in spans), (
        spans
    )
    for r in rows:  # a failed trial keeps its run and ULog, a successful one leaves nothing
        folder = out / "px4-runs" / f"trial-{r['trial']:06d}"
        assert (folder / "px4.ulg").is_file() if not r["success"] else not folder.exists()


@pytest.mark.px4
def test_two_trials_as_ray_tasks_each_on_a_px4_of_its_own(request, tmp_path):
    """``--px4 --ray local --px4-instances 2``: the trials run as Ray tasks, two at once, each
    claiming a free PX4 instance of the node (this machine) and its ports."""
    px4_bin = os.environ.get(PX4_BIN_ENV)
    if not px4_bin:
        pytest.skip(f"set {PX4_BIN_ENV} to PX4 SITL's build/px4_sitl_default/bin/px4")
    pytest.importorskip("ray")
    prefix = loopback_netns_prefix(request)
    out = tmp_path / "c"
    cmd = [*prefix, sys.executable, "-m", "qr01.cli", "campaign", "--px4", "--px4-bin", px4_bin]
    cmd += ["--ray", "local", "--px4-instances", "2", "--trials", "2", "--wind-mps", "2"]
    cmd += ["--localization", "gps", "--out", str(out), "--json", "--no-plots"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=3600, env=env)
    assert r.returncode in (0, 1), r.stderr[-3000:]
    summary = json.loads(r.stdout)
    assert summary["trials"] == 2 and summary["errored"] == 0, summary
    assert summary["px4"]["instances"] == "ray:local"
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert sorted(r["trial"] for r in rows) == [0, 1]
    assert all(r["executor"] == "px4:ray:local" and r["real_time_factor"] > 0 for r in rows)
    assert all(0 <= r["px4_instance"] <= 9 for r in rows)
    a, b = ((r["finished_unix"] - r["wall_s"], r["finished_unix"]) for r in rows)
    assert a[0] < b[1] and b[0] < a[1], (a, b)  # both flew at once
    assert rows[0]["px4_instance"] != rows[1]["px4_instance"]
