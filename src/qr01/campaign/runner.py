"""Run a campaign's trials in local processes or on a Ray cluster, one row per trial.

Each trial is a pure function of (config, campaign parameters, index): the scenario comes from
:func:`~qr01.campaign.scenarios.campaign_scenario` and the simulation is deterministic, so the
results do not depend on the executor, the number of workers or the order of completion. Only
the driver writes rows, so a task that Ray retries cannot be stored twice.
"""

from __future__ import annotations

import contextlib
import logging
import math
import multiprocessing as mp
import os
import signal
import socket
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Protocol

from qr01.campaign.scenarios import PX4, CampaignError, CampaignParams, campaign_scenario
from qr01.campaign.stats import failure_reason
from qr01.campaign.store import CampaignStore
from qr01.config import VehicleConfig
from qr01.sim.run import LandingOutcome, run_mission, sim_time_budget_s
from qr01.world import Scenario

if TYPE_CHECKING:
    from pathlib import Path


class Px4Executor(Protocol):
    """Trials flown on PX4 SITL instances (:class:`qr01.campaign.px4.Px4Setup`; a protocol
    so that this module does not import the PX4 one, which builds on it)."""

    @property
    def instances(self) -> tuple[int, ...]:
        """The PX4 instance numbers, one trial on each at a time (empty on Ray)."""
        ...

    @property
    def ray_instances(self) -> int:
        """0 for local workers; above 0, Ray tasks (what a ``local`` cluster declares)."""
        ...

    def ray_resources(self) -> dict[str, float]:
        """The custom resources a ``local`` Ray cluster declares for these trials."""
        ...

    def slots(self) -> int:
        """How many trials fly at once."""
        ...

    def rows(
        self, cfg: VehicleConfig, params: CampaignParams, indices: list[int], out: Path
    ) -> Generator[dict[str, Any] | TrialError, None, None]: ...


IN_FLIGHT_PER_WORKER = 2  # keeps workers busy while bounding what an interrupt discards
TIMEOUT_PER_SIM_BUDGET = 4.0  # wall s per simulated s of the budget: a quarter of real time
# A trial keeps one core busy, so workers beyond the cores add no throughput, only start-up
# (each spawned worker imports MuJoCo and qr01: about 1 s and 100 MB). 4x leaves room to
# oversubscribe on purpose; --workers 100000 would try to spawn a process per trial.
WORKERS_PER_CORE = 4


def default_workers() -> int:
    """Cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def max_workers() -> int:
    """The most local workers a campaign may ask for: :data:`WORKERS_PER_CORE` per core."""
    return WORKERS_PER_CORE * default_workers()


def check_workers(workers: int) -> int:
    """``workers`` if in [1, :func:`max_workers`].

    Raises
    ------
    CampaignError
        Naming ``--workers`` and the allowed range.
    """
    hi = max_workers()
    if not 1 <= workers <= hi:
        raise CampaignError(
            f"--workers must be in [1, {hi}] ({WORKERS_PER_CORE} per core, "
            f"{default_workers()} cores here: a trial is CPU-bound), got {workers}"
        )
    return workers


# ---------------------------------------------------------------------------- one trial


def _opt(v: float | None) -> float | None:
    """None for missing or NaN: Arrow nulls compare equal, NaNs do not."""
    return None if v is None or math.isnan(v) else float(v)


def _wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def scenario_columns(params: CampaignParams, index: int, sc: Scenario) -> dict[str, Any]:
    """The scenario part of a row."""
    p, w = sc.planes[0], sc.wind
    vx, vy, _ = w.mean_mps
    speed = math.hypot(vx, vy)
    return {
        "trial": index,
        "campaign_seed": params.seed,
        "scenario_seed": sc.seed,
        "slope_deg": p.slope_deg,
        "aspect_deg": p.aspect_deg % 360.0,
        "plane_size_m": p.size_m[0],
        "plane_height_m": p.centre_m[2],
        "plane_x_m": p.centre_m[0],
        "plane_y_m": p.centre_m[1],
        "wind_mps": speed,
        # Wind.steady blows toward from_deg + 180
        "wind_from_deg": math.degrees(math.atan2(-vy, -vx)) % 360.0 if speed > 0 else 0.0,
        "gust_sigma_mps": w.gust_sigma_mps,
        "start_yaw_deg": sc.start_yaw_deg,
        "tof_noise": sc.tof_noise,
        "gear": params.gear,
        "localization": params.localization,
        "autopilot": params.autopilot,
    }


def outcome_columns(o: LandingOutcome) -> dict[str, Any]:
    """The landing part of a row: ``qr01 simulate``'s landing summary plus derived errors."""
    success = o.landed if o.attempted else bool(o.correctly_refused)
    est_s, est_a = _opt(o.est_slope_deg), _opt(o.est_aspect_deg)
    return {
        "success": bool(success),
        "attempted": o.attempted,
        "landed": o.landed,
        "correctly_refused": o.correctly_refused,
        "failure": None if success else (o.failure or "unknown"),
        "failure_reason": None if success else failure_reason(o.failure or "unknown"),
        "est_slope_deg": est_s,
        "est_aspect_deg": est_a,
        "slope_error_deg": None if est_s is None else est_s - o.slope_deg,
        "aspect_error_deg": None if est_a is None else _wrap180(est_a - o.aspect_deg),
        "pad_left_contact": bool(o.pads_in_contact[0]),
        "pad_right_contact": bool(o.pads_in_contact[1]),
        "tilt_at_rest_deg": _opt(o.tilt_at_rest_deg),
        "touchdown_speed_mps": _opt(o.touchdown_speed_mps),
        "slide_m": _opt(o.slide_m),
        "descent_time_s": _opt(o.descent_time_s),
        "onboard_landed": o.onboard_landed,
        "onboard_failure": o.onboard_failure,
    }


def max_horizontal_error_m(series: dict[str, Any]) -> float | None:
    """Largest horizontal distance between the estimate the vehicle flew on and the truth
    over a run (m); None when it flew on the truth."""
    import numpy as np

    dx = np.asarray(series.get("x", []), float) - np.asarray(series.get("true_x", []), float)
    dy = np.asarray(series.get("y", []), float) - np.asarray(series.get("true_y", []), float)
    e = np.hypot(dx, dy)
    e = e[np.isfinite(e)]
    return float(e.max()) if e.size else None


EXCEPTION, TIMEOUT = "exception", "timeout"  # why a trial errored


@dataclass(frozen=True)
class TrialError:
    """A trial that gave no landing outcome: its simulation raised, or ran out of time.

    Not a row: it is kept apart from the outcomes (``errors/`` in the campaign folder), so
    it does not count as a landing failure, and a resume runs the trial again.

    Attributes
    ----------
    trial : int
        The trial index.
    reason : {"exception", "timeout"}
        Why there is no outcome.
    error : str
        ``Type: message`` of the exception.
    traceback : str
        The formatted traceback, where in the simulation it happened.
    wall_s : float
        Wall time of the attempt in its worker (s).
    worker : str
        ``host:pid`` that ran it.
    finished_unix : float
        When the attempt ended (Unix s).
    """

    trial: int
    reason: str
    error: str
    traceback: str
    wall_s: float
    worker: str
    finished_unix: float

    def to_json(self) -> dict[str, Any]:
        """Plain JSON object (``errors/trial-NNNNNN.json``, with the session added)."""
        return asdict(self)


class TrialInterruptedError(RuntimeError):
    """The simulation saw a KeyboardInterrupt: its partial result must not be stored."""


class TrialAbortedError(RuntimeError):
    """The simulation ended the run itself (unstable physics, ``sim.max_wall_s``): a defect
    to look at, recorded as errored like an exception, not as a failed landing."""


class TrialTimeoutError(BaseException):
    """A trial ran past ``campaign.trial_timeout_s``. Not an Exception, so that no
    ``except Exception`` in the simulation swallows it, and not a KeyboardInterrupt, which
    ``run_mission`` turns into an "interrupted" result."""


def trial_timeout_s(cfg: VehicleConfig) -> float:
    """Wall time a trial may take (s): ``campaign.trial_timeout_s``, by default
    :data:`TIMEOUT_PER_SIM_BUDGET` x the simulated-time budget of a one-plane mission."""
    t = cfg.campaign.trial_timeout_s
    return TIMEOUT_PER_SIM_BUDGET * sim_time_budget_s(1) if t is None else t


IMPORT_RETRY_S = 0.01  # how soon an alarm that came during an import is tried again


def _importing(frame: Any) -> bool:
    """Whether ``frame`` runs inside an import (importlib's frames are on the stack)."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def trial_watchdog(timeout_s: float) -> Iterator[None]:
    """Raise :class:`TrialTimeoutError` in the block once ``timeout_s`` of wall time passed.

    SIGALRM's handler runs in the main thread between two bytecodes, and the simulation
    returns to Python at every physics step, so a stuck trial is stopped within a step and
    its worker stays usable (no pool to kill and respawn). The exception is held back while
    a module is being imported: raised there, it would leave the module half-initialised in
    ``sys.modules`` and every later trial of the worker would fail on it. Outside the main
    thread (where signals cannot be handled) or without ``setitimer`` there is no watchdog.
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(
        signal, "setitimer"
    ):
        yield
        return
    armed = True

    def on_alarm(signum: int, frame: Any) -> None:
        if not armed:  # an alarm delivered late, after the block, is ignored
            return
        if _importing(frame):
            signal.setitimer(signal.ITIMER_REAL, IMPORT_RETRY_S)
            return
        raise TrialTimeoutError(f"trial ran past campaign.trial_timeout_s = {timeout_s:g} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        yield
    finally:
        armed = False
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)


def _worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _trial_error(index: int, reason: str, err: BaseException, t0: float) -> TrialError:
    return TrialError(
        trial=index,
        reason=reason,
        error=f"{type(err).__name__}: {err}",
        traceback="".join(traceback.format_exception(err)),
        wall_s=time.perf_counter() - t0,
        worker=_worker_name(),
        finished_unix=time.time(),
    )


def _fly(cfg: VehicleConfig, params: CampaignParams, index: int) -> dict[str, Any]:
    """Trial ``index``'s scenario and outcome columns; raises whatever the simulation raises."""
    sc = campaign_scenario(params, index)
    row = scenario_columns(params, index, sc)
    result = run_mission(cfg, sc, params.gear, localization=params.localization)
    if result.interrupted:
        raise TrialInterruptedError(f"trial {index} interrupted")
    if result.aborted is not None:  # the loop's own guards: unstable physics, wall clock
        raise TrialAbortedError(result.aborted)
    row |= outcome_columns(result.landings[0])
    row["est_error_max_m"] = max_horizontal_error_m(result.series)
    row["sim_time_s"] = result.sim_time_s
    return row


def run_trial(
    cfg: VehicleConfig, params: CampaignParams, index: int
) -> dict[str, Any] | TrialError:
    """Fly trial ``index`` and return its row (without the session columns).

    A simulation that raises, or runs past :func:`trial_timeout_s`, gives a
    :class:`TrialError` instead of a row: an exception is a defect of the code or the
    machine, not a landing outcome, so it must neither count as a failed landing nor stay in
    the campaign for good (a resume runs the trial again). One such trial does not end the
    campaign.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        with trial_watchdog(trial_timeout_s(cfg)):
            row = _fly(cfg, params, index)
    except TrialTimeoutError as err:
        return _trial_error(index, TIMEOUT, err, t0)
    except TrialInterruptedError:
        raise
    except Exception as err:
        return _trial_error(index, EXCEPTION, err, t0)
    row |= {
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
        "worker": _worker_name(),
        "finished_unix": time.time(),
    }
    return row


# ------------------------------------------------------------------------ local processes

_WORKER: dict[str, Any] = {}


def _init_worker(cfg: VehicleConfig, params: CampaignParams, driver_pid: int) -> None:
    # Ctrl-C reaches the whole process group: only the driver handles it, so that a worker
    # never returns a half-flown (interrupted) run as a result
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER["cfg"], _WORKER["params"] = cfg, params
    # the driver's pid as the driver passed it: read here, getppid() would already be the
    # reaper's when the driver died while this worker started, and the watch below would
    # never end (a worker orphaned by a SIGTERM to its driver lived on for 37 min)
    threading.Thread(target=_exit_with_parent, args=(driver_pid,), daemon=True).start()


def _exit_with_parent(ppid: int, period_s: float = 0.5) -> None:
    """End this worker once the driver is gone (``kill -9``): a pool worker would otherwise
    wait forever for its next task."""
    while os.getppid() == ppid:
        time.sleep(period_s)
    os._exit(1)


def _run_in_worker(index: int) -> dict[str, Any] | TrialError:
    return run_trial(_WORKER["cfg"], _WORKER["params"], index)


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Stop now: queued trials are cancelled, running ones killed (they rerun on resume)."""
    pool.shutdown(wait=False, cancel_futures=True)
    kill = getattr(pool, "kill_workers", None)  # Python >= 3.14
    if kill is not None:
        kill()
        return
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        proc.kill()


def local_rows(
    cfg: VehicleConfig, params: CampaignParams, indices: Iterable[int], workers: int
) -> Generator[dict[str, Any] | TrialError, None, None]:
    """Rows (or errors) of ``indices`` in completion order, from ``workers`` spawned
    processes."""
    # spawn, not fork: the driver runs threads (rich's refresh, the pool's manager) and fork
    # with threads can deadlock; spawn also behaves the same on macOS and Windows
    pool = ProcessPoolExecutor(
        workers,
        mp_context=mp.get_context("spawn"),
        initializer=_init_worker,
        initargs=(cfg, params, os.getpid()),
    )
    todo, pending = iter(indices), set[Future[dict[str, Any] | TrialError]]()
    ok = False
    try:
        while True:
            while len(pending) < IN_FLIGHT_PER_WORKER * workers:
                i = next(todo, None)
                if i is None:
                    break
                pending.add(pool.submit(_run_in_worker, i))
            if not pending:
                break
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield f.result()
        ok = True
    finally:
        if ok:
            pool.shutdown(wait=True)
        else:
            _kill_pool(pool)


# ----------------------------------------------------------------------------------- Ray

RAY_LOCAL = "local"


def check_ray_address(address: str) -> str:
    """``auto``, ``local``, ``HOST:PORT`` or ``ray://HOST:PORT``.

    Raises
    ------
    CampaignError
        Naming ``--ray`` for anything else.
    """
    a = address.strip()
    if a in ("auto", RAY_LOCAL):
        return a
    rest = a.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not (0 < int(port) < 65536):
        raise CampaignError(
            f"--ray {address!r}: expected auto, local, HOST:PORT or ray://HOST:PORT"
        )
    return a


#: How long the probe of a Ray head's address waits (s): loopback or a LAN answers in ms.
RAY_PROBE_TIMEOUT_S = 3.0


def probe_address(address: str, timeout_s: float = RAY_PROBE_TIMEOUT_S) -> None:
    """Check that something accepts TCP connections at ``HOST:PORT`` (or ``ray://HOST:PORT``)
    before Ray's own client, which waits for ever on an address where nothing listens
    (``--ray 127.0.0.1:1`` hung in its GCS client).

    Raises
    ------
    CampaignError
        Naming ``--ray`` and why nothing answered.
    """
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except (OSError, ValueError) as err:
        why = (
            "no answer"
            if isinstance(err, TimeoutError)
            else (getattr(err, "strerror", None) or err)
        )
        raise CampaignError(
            f"--ray {address}: nothing accepts connections there within {timeout_s:g} s ({why})"
        ) from None


def ray_connect(
    address: str, num_cpus: int | None = None, resources: dict[str, float] | None = None
) -> bool:
    """Connect to (or, for ``local``, start) a Ray cluster; True if this call started Ray.
    ``resources``: the custom resources a ``local`` cluster declares (``qr01_px4`` for
    ``--px4``); another cluster's nodes declare their own.

    Raises
    ------
    CampaignError
        Naming ``--ray`` if ray is not installed or the cluster cannot be reached.
    """
    try:
        import ray
    except ModuleNotFoundError:
        raise CampaignError(
            "--ray needs the ray package: pip install 'qr01[ray]' (ray>=2.9)"
        ) from None
    if ray.is_initialized():
        return False
    if address not in ("auto", RAY_LOCAL):
        probe_address(address)
    kwargs: dict[str, Any] = {
        "include_dashboard": False,
        "log_to_driver": False,
        "logging_level": logging.WARNING,
    }
    try:
        if address == RAY_LOCAL:
            ray.init(num_cpus=num_cpus, resources=resources, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as err:
        raise CampaignError(f"--ray {address}: cannot connect to a Ray cluster: {err}") from None
    return True


def ray_rows(
    cfg: VehicleConfig, params: CampaignParams, indices: Iterable[int]
) -> Generator[dict[str, Any] | TrialError, None, None]:
    """Rows (or errors) of ``indices`` in completion order, as Ray tasks on the connected
    cluster."""
    import ray

    task = ray.remote(num_cpus=1)(run_trial)
    cfg_ref, params_ref = ray.put(cfg), ray.put(params)
    width = IN_FLIGHT_PER_WORKER * max(1, int(ray.cluster_resources().get("CPU", 1)))
    yield from ray_completed(
        indices, width, lambda i: task.remote(cfg_ref, params_ref, i), _cancel_at_once
    )


def ray_completed(
    indices: Iterable[int],
    width: int,
    submit: Callable[[int], Any],
    stop: Callable[[list[Any]], None],
) -> Generator[dict[str, Any] | TrialError, None, None]:
    """What the Ray tasks of ``indices`` return, in completion order, ``width`` at a time.

    Parameters
    ----------
    indices : iterable of int
        The trials, submitted in this order.
    width : int
        Tasks in flight at most.
    submit : callable
        ``submit(i)`` starts trial ``i``'s task and returns its ObjectRef.
    stop : callable
        Gets the refs still running when the caller stops early (an interrupt).

    A task whose worker or node died (killed, out of memory) yields an errored trial, run
    again on resume: before, Ray's exception ended the whole campaign with a traceback.
    """
    import ray

    todo = iter(indices)
    pending: dict[Any, tuple[int, float]] = {}  # ObjectRef -> (trial, submitted at)
    try:
        while True:
            while len(pending) < width and (i := next(todo, None)) is not None:
                pending[submit(i)] = (i, time.perf_counter())
            if not pending:
                return
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i, t0 = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except ray.exceptions.RayError as err:
                    row = _trial_error(i, EXCEPTION, err, t0)
                yield row
    finally:
        if pending:
            stop(list(pending))


def _cancel_at_once(refs: list[Any]) -> None:
    """Kill the running tasks: an in-process trial holds nothing outside its worker."""
    import ray

    for ref in refs:
        ray.cancel(ref, force=True)


# ------------------------------------------------------------------------------ campaign


@dataclass
class SessionInfo:
    """How this invocation ran: what ``trials_per_minute`` of a fresh run is measured on.

    ``trials_run`` counts the rows written (landing outcomes), ``trials_errored`` the trials
    that raised or timed out (recorded in ``errors/``, run again on resume).
    """

    executor: str
    workers: int
    trials_run: int
    wall_s: float
    interrupted: bool
    trials_errored: int = 0


def run_campaign(
    cfg: VehicleConfig,
    store: CampaignStore,
    *,
    workers: int | None = None,
    ray_address: str | None = None,
    ray_num_cpus: int | None = None,
    px4: Px4Executor | None = None,
    on_row: Callable[[dict[str, Any] | TrialError], None] | None = None,
) -> SessionInfo:
    """Run every trial of ``store`` not finished yet, appending each row as it finishes.

    Parameters
    ----------
    cfg : VehicleConfig
    store : CampaignStore
    workers : int, optional
        Local processes, 1 .. :func:`max_workers` (default: every core). Ignored with
        ``ray_address``.
    ray_address : str, optional
        Run on Ray instead: ``auto``, ``local`` (start one here) or an address.
    ray_num_cpus : int, optional
        CPUs of a ``local`` Ray cluster (default: every core).
    px4 : Px4Setup, optional
        Fly on PX4 SITL (:mod:`qr01.campaign.px4`), one trial per instance at a time; the
        campaign's ``autopilot`` must be ``px4``. Ignores ``workers``; on Ray
        (``px4.ray_instances``), ``ray_address`` connects the cluster as without ``px4``.
    on_row : callable, optional
        Called with each row, or :class:`TrialError`, after it is written (progress).

    A KeyboardInterrupt (Ctrl-C, or SIGTERM turned into one by the CLI) stops the workers at
    once; the rows written so far stay, the running trials rerun on resume.

    Raises
    ------
    CampaignError
        For ``workers`` out of range (naming ``--workers``), a bad or unreachable Ray address.
    qr01.campaign.store.StoreWriteError
        If a row or an error record cannot be written (a full disk): the workers are stopped
        first (the running trials rerun on resume), the rows written before stay.
    """
    params, todo = store.params, store.todo()
    session = {"session": uuid.uuid4().hex[:12], "session_start_unix": time.time()}
    started_ray = False
    if (px4 is not None) != (params.autopilot == PX4):
        raise CampaignError(
            f"a campaign of autopilot {params.autopilot} cannot run "
            + ("on PX4" if px4 is not None else "without --px4")
        )
    if px4 is not None:
        if px4.ray_instances and ray_address is not None:
            address = check_ray_address(ray_address)
            started_ray = ray_connect(address, ray_num_cpus, px4.ray_resources())
        n = px4.slots()
        where = f"ray:{ray_address}" if px4.ray_instances else ",".join(map(str, px4.instances))
        executor, rows = f"px4:{where}", px4.rows(cfg, params, todo, store.out)
    elif ray_address is not None:
        started_ray = ray_connect(check_ray_address(ray_address), ray_num_cpus)
        import ray

        n = int(ray.cluster_resources().get("CPU", 1))
        executor, rows = f"ray:{ray_address}", ray_rows(cfg, params, todo)
    else:
        n = min(check_workers(workers or default_workers()), len(todo) or 1)
        executor, rows = f"local:{n}", local_rows(cfg, params, todo, n)
    t0, count, errored, interrupted = time.perf_counter(), 0, 0, False
    try:
        for res in rows:
            if isinstance(res, TrialError):
                store.record_error(res.to_json() | session | {"executor": executor})
                errored += 1
            else:
                res |= session | {"executor": executor}
                store.append(res)
                count += 1
            if on_row is not None:
                on_row(res)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        rows.close()
        if started_ray:
            import ray

            ray.shutdown()
    return SessionInfo(executor, n, count, time.perf_counter() - t0, interrupted, errored)
