"""A campaign's trials on real PX4 SITL (``qr01 campaign --px4``): K instances at once.

Each trial is one ``qr01 sim px4`` session (:func:`qr01.sim.px4_run.run_px4`, the one PX4
trial path) on the trial's scenario, in a worker process of its own, with

- its own PX4 instance number N (PX4's lock ``/tmp/px4_lock-N`` is machine-wide), and so its
  own ports: simulator TCP 4560 + N and offboard UDP 14540 + N (PX4's startup scripts shift
  them with the instance), the loopback device channel on UDP 14600 + N;
- its own working folder, ``DIR/px4-runs/trial-NNNNNN``: PX4's working folder, its ``etc``
  overlay and the run folder of ``qr01 sim px4``. A trial that succeeded leaves nothing; a
  failed or errored one keeps its run folder (``px4.ulg``, ``px4.log``, ``summary.json``,
  ``truth.parquet``, ``fly/``) without PX4's working folder and overlay;
- the bridge unpaced (``speed=None``): the lockstep runs as fast as PX4 and the physics
  answer, ahead of the wall clock where the cores allow, and the mission runs on the
  simulation's clock (:class:`qr01.sim.px4_run.SimClock`).

The driver hands each trial a free instance and takes it back when the trial ends, so no two
running trials share an instance and at most K run at once (:class:`InstancePool`). Rows go
through the same store as in-process trials: resumable, lockable, the same table.

On Ctrl-C or SIGTERM the driver sends SIGTERM to the workers: ``run_px4`` then stops its PX4
by its PID and returns, instead of leaving PX4 running and holding its instance (a killed
worker would). A worker whose driver died (``kill -9``) does the same to itself.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable, Generator, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qr01.campaign.scenarios import CampaignError, CampaignParams, campaign_scenario
from qr01.config import VehicleConfig
from qr01.sim.px4_sitl import MAX_INSTANCE

PX4_RUNS_DIR = "px4-runs"
#: ``--px4-keep``: which trials keep their folder.
PX4_KEEP = ("failed", "all")
STOP_WAIT_S = 30.0  # wall time the workers get to stop their PX4 after SIGTERM


def instance_numbers(count: int, base: int | None, free: Callable[[int], bool]) -> list[int]:
    """The PX4 instances of a campaign: ``base .. base + count - 1`` (each must be free), or
    with ``base`` None the ``count`` lowest free ones.

    Parameters
    ----------
    count : int
        ``--px4-instances`` (1 .. 10).
    base : int, optional
        ``--px4-instance-base``.
    free : callable
        Whether an instance is free now (:func:`instance_free`).

    Raises
    ------
    CampaignError
        Naming the flag for a count or base out of range, or the instance that is taken.
    """
    if not 1 <= count <= MAX_INSTANCE + 1:
        raise CampaignError(f"--px4-instances must be in [1, {MAX_INSTANCE + 1}], got {count}")
    if base is None:
        found = [n for n in range(MAX_INSTANCE + 1) if free(n)][:count]
        if len(found) < count:
            raise CampaignError(
                f"--px4-instances {count}: only {len(found)} PX4 instances are free on this "
                "machine (/tmp/px4_lock-N is shared by every network namespace)"
            )
        return found
    if not 0 <= base <= MAX_INSTANCE + 1 - count:
        raise CampaignError(
            f"--px4-instance-base must be in [0, {MAX_INSTANCE + 1 - count}] for "
            f"--px4-instances {count} (instances 0-{MAX_INSTANCE}), got {base}"
        )
    wanted = list(range(base, base + count))
    for n in wanted:
        if not free(n):
            raise CampaignError(
                f"PX4 instance {n} is in use on this machine (/tmp/px4_lock-{n}, shared by "
                "every network namespace): wait for it, or pass another --px4-instance-base"
            )
    return wanted


def instance_free(instance: int) -> bool:
    """Whether neither a running PX4 nor another QR01 run holds ``instance`` now."""
    from qr01.sim.px4_sitl import Px4RunError, claim_instance

    try:
        claim_instance(instance).release()
    except Px4RunError:
        return False
    return True


class InstancePool:
    """The instances not flying a trial right now; the driver takes one per trial it
    submits and gives it back when the trial ends (whatever its result)."""

    def __init__(self, instances: Sequence[int]):
        if len(set(instances)) != len(instances) or not instances:
            raise ValueError(f"instances must be distinct and not empty, got {instances}")
        self._free = list(instances)
        self._all = frozenset(instances)

    def __len__(self) -> int:
        return len(self._free)

    def take(self) -> int:
        """The lowest free instance (IndexError if none)."""
        self._free.sort()
        return self._free.pop(0)

    def give(self, instance: int) -> None:
        if instance not in self._all or instance in self._free:
            raise ValueError(f"instance {instance} was not taken from this pool")
        self._free.append(instance)


def schedule(
    indices: Iterable[int],
    instances: Sequence[int],
    submit: Callable[[int, int], Future[Any]],
) -> Generator[Any, None, None]:
    """Run ``submit(index, instance)`` for every index, at most one trial per instance at a
    time, and yield the results in completion order.

    ``submit`` returns a Future (a process pool's in ``qr01 campaign --px4``). An instance
    goes back to the pool as soon as its trial's future is done, raised or not.
    """
    pool = InstancePool(instances)
    todo = iter(indices)
    pending: dict[Future[Any], int] = {}
    while True:
        while len(pool):
            i = next(todo, None)
            if i is None:
                break
            n = pool.take()
            pending[submit(i, n)] = n
        if not pending:
            return
        done, _ = wait(pending, return_when=FIRST_COMPLETED)
        for f in done:
            pool.give(pending.pop(f))
            yield f.result()


# ---------------------------------------------------------------------------- one trial


def trial_folder(campaign_dir: Path, index: int) -> Path:
    """Where trial ``index`` runs on PX4 (and stays if it failed)."""
    return campaign_dir / PX4_RUNS_DIR / f"trial-{index:06d}"


class Px4TrialError(RuntimeError):
    """The PX4 session gave no landing outcome (PX4 exited, the mission could not connect)."""


def _landing(summary: dict[str, Any]) -> Any:
    from qr01.log.summary import LandingOutcome

    d = dict(summary["landings"][0])
    d["pads_in_contact"] = tuple(d["pads_in_contact"])
    return LandingOutcome(**d)


def px4_row(
    params: CampaignParams, index: int, summary: dict[str, Any], instance: int | None
) -> dict[str, Any]:
    """A campaign row from ``qr01 sim px4``'s ``summary.json`` of trial ``index``.

    A mission that ended itself early (``aborted``: PX4 left offboard, a lost link) is a
    failed landing with that reason; a session without a mission outcome at all (PX4 exited,
    the mission never connected) raises.

    Raises
    ------
    Px4TrialError
        When the session has no landing outcome.
    """
    from qr01.campaign.runner import outcome_columns, scenario_columns

    px4, fly = summary.get("px4") or {}, summary.get("fly")
    if px4.get("exited_by_itself") or fly is None or fly.get("error"):
        why = summary.get("aborted") or (fly or {}).get("error") or px4.get("ended")
        raise Px4TrialError(f"trial {index} on PX4 instance {instance}: {why}")
    row = scenario_columns(params, index, campaign_scenario(params, index))
    row |= outcome_columns(_landing(summary))
    if summary.get("aborted") and row["success"]:
        row["success"] = False
        row["failure"] = f"mission aborted: {summary['aborted']}"
    if row["failure"] is not None:
        from qr01.campaign.stats import failure_reason

        row["failure_reason"] = failure_reason(row["failure"])
    row["est_error_max_m"] = None
    row["sim_time_s"] = summary["sim_time_s"]
    # PX4 boots and aligns EKF2 on simulated time before the mission may start
    row["mission_start_s"] = fly.get("t0_sim")
    row["real_time_factor"] = summary.get("real_time_factor")
    row["px4_instance"] = instance
    return row


def tidy_trial_folder(folder: Path, keep: bool) -> None:
    """Remove a trial's folder, or (``keep``) only PX4's working folder and ``etc``
    overlay: the ULog was copied out as ``px4.ulg``."""
    if not keep:
        shutil.rmtree(folder, ignore_errors=True)
        return
    for name in ("px4", "px4-etc"):
        shutil.rmtree(folder / name, ignore_errors=True)


def run_px4_trial(
    cfg: VehicleConfig,
    params: CampaignParams,
    index: int,
    instance: int | None,
    px4_bin: Path,
    campaign_dir: Path,
    keep: str = "failed",
) -> Any:
    """Fly trial ``index`` on PX4 instance ``instance`` (None: the lowest one free on this
    machine, claimed when the trial starts, as on a Ray node) and return its row, or a
    :class:`~qr01.campaign.runner.TrialError` (raised, timed out, no outcome).

    The trial's folder is kept (without PX4's working folder) if it failed or errored, or
    with ``keep="all"`` always; else removed. Raises
    :class:`~qr01.campaign.runner.TrialInterruptedError` when a signal stopped the session:
    its partial result must not be stored.
    """
    import resource

    from qr01.campaign.runner import (
        EXCEPTION,
        TIMEOUT,
        TrialInterruptedError,
        TrialTimeoutError,
        _trial_error,
        _worker_name,
        trial_timeout_s,
        trial_watchdog,
    )
    from qr01.sim.px4_run import run_px4

    t0 = time.perf_counter()
    # PX4 is this worker's only child while the trial runs: its CPU time is the children's
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    c0 = time.process_time()
    folder = trial_folder(campaign_dir, index)
    shutil.rmtree(folder, ignore_errors=True)  # an earlier, interrupted attempt
    result: Any
    try:
        with trial_watchdog(trial_timeout_s(cfg)):
            run = run_px4(
                cfg,
                campaign_scenario(params, index),
                folder,
                px4_bin=px4_bin,
                gear=params.gear,
                speed=None,
                plots=False,
                log=lambda _line: None,
                localization=params.localization,
                instance=instance,
            )
        if run.interrupted:
            raise TrialInterruptedError(f"trial {index} interrupted")
        if instance is None:  # the one run_px4 claimed on this node
            instance = (run.summary.get("px4") or {}).get("instance")
        result = px4_row(params, index, run.summary, instance)
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        result |= {
            "px4_cpu_s": children.ru_utime
            + children.ru_stime
            - children0.ru_utime
            - children0.ru_stime,
            "cpu_s": time.process_time() - c0,
            "wall_s": time.perf_counter() - t0,
            "worker": _worker_name(),
            "finished_unix": time.time(),
        }
    except TrialTimeoutError as err:
        result = _trial_error(index, TIMEOUT, err, t0)
    except TrialInterruptedError:
        tidy_trial_folder(folder, keep=False)
        raise
    except Exception as err:
        result = _trial_error(index, EXCEPTION, err, t0)
    succeeded = isinstance(result, dict) and result["success"]
    tidy_trial_folder(folder, keep=keep == "all" or not succeeded)
    return result


# ------------------------------------------------------------------------ the pool

_WORKER: dict[str, Any] = {}


@dataclass(frozen=True)
class Px4Setup:
    """How ``qr01 campaign --px4`` runs PX4.

    Attributes
    ----------
    px4_bin : Path
        PX4 SITL's ``bin/px4`` (checked by :func:`qr01.sim.px4_sitl.resolve_px4_bin`).
    instances : tuple of int
        The instance numbers to use, one trial on each at a time; empty on Ray, where each
        trial claims the lowest free instance of the node it runs on.
    keep : {"failed", "all"}
        Which trials keep their folder (:func:`run_px4_trial`).
    ray_instances : int
        0: local worker processes, one per instance. Above 0: Ray tasks on the connected
        cluster (:func:`px4_ray_rows`), each node flying as many at once as its
        :data:`PX4_RAY_RESOURCE` resource says; a ``--ray local`` cluster declares this many.
    """

    px4_bin: Path
    instances: tuple[int, ...]
    keep: str = "failed"
    ray_instances: int = 0

    def __post_init__(self) -> None:
        if self.keep not in PX4_KEEP:
            raise ValueError(f"keep must be one of {', '.join(PX4_KEEP)}, got {self.keep!r}")
        if (self.ray_instances > 0) == bool(self.instances):
            raise ValueError("give instances for local workers, or ray_instances for Ray")

    @property
    def ray(self) -> bool:
        """Whether the trials run as Ray tasks."""
        return self.ray_instances > 0

    def slots(self) -> int:
        """How many trials fly at once: the instances here, or the cluster's PX4 slots."""
        return len(self.instances) if not self.ray else ray_px4_slots()

    def ray_resources(self) -> dict[str, float]:
        """What a ``--ray local`` cluster declares: :data:`PX4_RAY_RESOURCE` slots."""
        return {PX4_RAY_RESOURCE: float(self.ray_instances)}

    def rows(
        self, cfg: VehicleConfig, params: CampaignParams, indices: list[int], out: Path
    ) -> Generator[Any, None, None]:
        """:func:`px4_rows` or :func:`px4_ray_rows` of this setup (what
        ``run_campaign(px4=...)`` calls)."""
        if self.ray:
            return px4_ray_rows(cfg, params, indices, self, out)
        return px4_rows(cfg, params, indices, self, out)


def _init_px4_worker(
    cfg: VehicleConfig, params: CampaignParams, driver_pid: int, setup: Px4Setup, out: Path
) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C
    _WORKER.update(cfg=cfg, params=params, setup=setup, out=out)
    threading.Thread(target=_stop_with_driver, args=(driver_pid,), daemon=True).start()


def _stop_with_driver(driver_pid: int, period_s: float = 0.5) -> None:
    """Once the driver is gone, SIGTERM this worker, so that a running ``run_px4`` stops its
    PX4 by its PID (it holds SIGTERM while PX4 runs); exit for good after
    :data:`STOP_WAIT_S`."""
    while os.getppid() == driver_pid:
        time.sleep(period_s)
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(STOP_WAIT_S)
    os._exit(1)


def _run_in_px4_worker(index: int, instance: int) -> Any:
    setup: Px4Setup = _WORKER["setup"]
    return run_px4_trial(
        _WORKER["cfg"], _WORKER["params"], index, instance, setup.px4_bin, _WORKER["out"],
        setup.keep,
    )  # fmt: skip


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """SIGTERM every worker (each stops its PX4 and returns), wait for them, then kill what
    is left."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        with contextlib.suppress(ProcessLookupError, TypeError):
            os.kill(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + STOP_WAIT_S
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.kill()


def px4_rows(
    cfg: VehicleConfig, params: CampaignParams, indices: Iterable[int], setup: Px4Setup, out: Path
) -> Generator[Any, None, None]:
    """Rows (or TrialErrors) of ``indices`` in completion order, flown on PX4 SITL, one
    worker process per instance of ``setup``."""
    pool = ProcessPoolExecutor(
        len(setup.instances),
        mp_context=mp.get_context("spawn"),
        initializer=_init_px4_worker,
        initargs=(cfg, params, os.getpid(), setup, Path(out).resolve()),
    )
    ok = False
    try:
        yield from schedule(
            indices,
            setup.instances,
            lambda i, n: pool.submit(_run_in_px4_worker, i, n),
        )
        ok = True
    finally:
        if ok:
            pool.shutdown(wait=True)
        else:
            _stop_pool(pool)


# ------------------------------------------------------------------------ on Ray

#: The Ray resource a node offers once per PX4 instance it may run at once (``ray start
#: --resources '{"qr01_px4": K}'``; ``--ray local`` declares ``--px4-instances``).
PX4_RAY_RESOURCE = "qr01_px4"


def ray_px4_slots() -> int:
    """The connected Ray cluster's :data:`PX4_RAY_RESOURCE` total.

    Raises
    ------
    CampaignError
        If no node offers it (the trials would wait for ever).
    """
    import ray

    slots = int(ray.cluster_resources().get(PX4_RAY_RESOURCE, 0))
    if slots < 1:
        raise CampaignError(
            f"--px4 --ray: no node of the Ray cluster offers the resource {PX4_RAY_RESOURCE}: "
            f"start each node that may run PX4 with ray start --resources "
            f"'{{\"{PX4_RAY_RESOURCE}\": K}}' (K PX4 instances at once), inside a "
            "loopback-only network namespace"
        )
    return slots


def run_px4_trial_on_node(
    cfg: VehicleConfig,
    params: CampaignParams,
    index: int,
    px4_bin: Path,
    campaign_dir: Path,
    keep: str,
) -> Any:
    """:func:`run_px4_trial` as a Ray task: on the lowest PX4 instance free on its node,
    after checking there what the driver checked here (the binary, only loopback), so that
    a node set up otherwise gives a trial error that says why, not a PX4 on its network."""
    from qr01.campaign.runner import EXCEPTION, _trial_error
    from qr01.sim.px4_sitl import Px4RunError, check_loopback_only, resolve_px4_bin

    t0 = time.perf_counter()
    try:
        resolve_px4_bin(px4_bin)
        check_loopback_only(False)
    except Px4RunError as err:
        return _trial_error(index, EXCEPTION, err, t0)
    return run_px4_trial(cfg, params, index, None, px4_bin, campaign_dir, keep)


def px4_ray_rows(
    cfg: VehicleConfig, params: CampaignParams, indices: Iterable[int], setup: Px4Setup, out: Path
) -> Generator[Any, None, None]:
    """Rows (or TrialErrors) of ``indices`` in completion order, flown on PX4 SITL as Ray
    tasks, at most one per :data:`PX4_RAY_RESOURCE` slot of the cluster at a time.

    Each task runs on one node, claims the lowest free instance there, and writes its
    folder under ``out`` on that node (the driver's own folder on ``--ray local``). On an
    interrupt the running tasks are cancelled gently first (Ray raises the interrupt in the
    task, whose PX4 session then stops its PX4 by its PID, as a local worker does on
    SIGTERM), and killed only after :data:`STOP_WAIT_S`.
    """
    import ray

    from qr01.campaign.runner import ray_completed

    # the node's PX4 slots alone say how many run at once, as --px4-instances does locally
    task = ray.remote(num_cpus=0, resources={PX4_RAY_RESOURCE: 1}, max_retries=0)(
        run_px4_trial_on_node
    )
    cfg_ref, params_ref = ray.put(cfg), ray.put(params)
    where = Path(out).resolve()
    yield from ray_completed(
        indices,
        ray_px4_slots(),
        lambda i: task.remote(cfg_ref, params_ref, i, setup.px4_bin, where, setup.keep),
        _cancel_gently,
    )


def _cancel_gently(refs: list[Any]) -> None:
    """Cancel running PX4 tasks: the interrupt first, a kill after :data:`STOP_WAIT_S`."""
    import ray

    for ref in refs:
        ray.cancel(ref, force=False)
    _, left = ray.wait(refs, num_returns=len(refs), timeout=STOP_WAIT_S)
    for ref in left:
        ray.cancel(ref, force=True)


def rtf_summary(table: Any) -> dict[str, Any]:
    """Real-time factors of the PX4 trials in ``table``: per trial (median, min, max of
    each lockstep's simulated over wall time) and overall: for each session (invocation),
    the simulated time of its trials over its wall time, start-up included, the instances
    together (``sessions``, and ``overall`` of the latest).
    """
    import numpy as np

    col = table.to_pydict() if table.num_rows else {}
    rtf = np.array([v for v in col.get("real_time_factor", []) if v is not None])
    out: dict[str, Any] = {"trials": int(rtf.size)}
    if rtf.size:
        out |= {
            "trial_median": float(np.median(rtf)),
            "trial_min": float(rtf.min()),
            "trial_max": float(rtf.max()),
        }
    per: dict[str, list[float]] = {}
    for ses, t0, t1, sim in zip(
        col.get("session", []),
        col.get("session_start_unix", []),
        col.get("finished_unix", []),
        col.get("sim_time_s", []),
        strict=True,
    ):
        e = per.setdefault(ses, [t0, t0, 0.0])
        e[1], e[2] = max(e[1], t1), e[2] + (sim or 0.0)
    sessions = [
        {"session": k, "sim_s": v[2], "wall_s": v[1] - v[0], "overall": v[2] / (v[1] - v[0])}
        for k, v in sorted(per.items(), key=lambda kv: kv[1][0])
        if v[1] > v[0]
    ]
    out["sessions"] = sessions
    if sessions:
        out["overall"] = sessions[-1]["overall"]
    return out


__all__ = [
    "PX4_KEEP",
    "PX4_RAY_RESOURCE",
    "InstancePool",
    "Px4Setup",
    "instance_free",
    "instance_numbers",
    "px4_ray_rows",
    "px4_row",
    "px4_rows",
    "ray_px4_slots",
    "rtf_summary",
    "run_px4_trial",
    "run_px4_trial_on_node",
    "schedule",
    "trial_folder",
]
