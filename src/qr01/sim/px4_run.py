"""``qr01 sim px4``: a landing mission flown by a real PX4 SITL on the QR01 simulation.

One command runs the three parts a PX4 SITL landing needs, all on loopback:

1. PX4 SITL as a subprocess: ``px4 -d -i N -w DIR/px4 <etc>``, with the QR01 airframe
   generated from the config (:mod:`qr01.sim.px4_airframe`). By default (``airframe="file"``)
   the airframe file goes into an overlay of PX4's ``etc`` folder, ``DIR/px4-etc``: symbolic
   links to every file of the build's ``etc`` plus ``init.d-posix/airframes/10250_qr01_qav250``,
   and PX4 starts with ``PX4_SYS_AUTOSTART=10250``; the PX4 build itself is never written to.
   With ``airframe="env"`` PX4 runs its stock ``10016_none_iris`` with every QR01 parameter
   as ``PX4_PARAM_<name>`` in its environment (its ``rcS`` sets them after the airframe).
   Both were flown (docs/px4.md). ``SDLOG_MODE 2`` makes PX4 log one ULog from boot to stop.
2. The simulator: :class:`~qr01.sim.px4_bridge.Px4Bridge` in this thread, MuJoCo in
   lockstep with PX4 on TCP 4560 + N, the ToF sensor and servo on the loopback device port,
   MuJoCo's ground truth recorded at ``truth_hz``.
3. The landing mission exactly as ``qr01 fly --devices sim`` runs it on the Pi:
   :func:`qr01.hw.fly.fly` with :class:`~qr01.hw.mavlink_link.MavlinkVehicle` on UDP
   14540 + N and :class:`~qr01.hw.devices.SimDevices` (its session key handed over in
   memory), in a thread, started once PX4 prints "Ready for takeoff!" (as a pilot would).

The instance number N is the first one free on this machine (:func:`claim_instance`): PX4
keeps its instance lock and daemon socket in ``/tmp`` (``/tmp/px4_lock-N``,
``/tmp/px4-sock-N``), which network namespaces do not separate, so two PX4 SITL with the same
instance cannot run at once even in two namespaces. PX4's startup scripts shift its ports with
the instance (simulator TCP 4560 + N, offboard UDP 14540 + N / 14580 + N, GCS 18570 + N) and
set MAV_SYS_ID N + 1; the bridge and the mission follow. Its working folder is the run's own.

When the mission ends (or PX4 goes away, or a signal) the bridge stops, PX4 is stopped by its
PID (SIGTERM, then SIGKILL), and the run folder ``DIR`` gets ``summary.json`` (landings judged
by MuJoCo's physics, joined with the mission's record, as ``qr01 simulate`` writes it),
``fly/`` (the mission's own run folder, judged from PX4's belief), ``truth.parquet``,
``px4.ulg`` (PX4's log), ``px4.log`` (its console), ``px4_estimate.png`` and
``px4_innovations.png`` (EKF2 against MuJoCo's truth) and ``report.html``.

PX4 binds its MAVLink UDP ports on every interface. Run this only inside a network
namespace whose only interface is loopback (:func:`check_loopback_only` refuses otherwise).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qr01.config import VehicleConfig
from qr01.ports import MissionRecord, RunObserver
from qr01.sim.px4_estimate import estimate_report
from qr01.sim.px4_sitl import (
    LOCKSTEP_HEARTBEAT_TIMEOUT_S,
    PX4_CLOSED,
    READY_TEXT,
    TRUTH_HZ,
    InstanceClaim,
    Log,
    Px4Launch,
    Px4Ports,
    Px4RunError,
    claim_instance,
    console_has,
    copy_ulogs,
    prepare_px4,
    px4_ports,
    start_px4,
    stop_process,
)
from qr01.world import Scenario

if TYPE_CHECKING:
    from qr01.sim.px4_dds import DdsSetup


# ------------------------------------------------------------------------------ mission


class SimClock:
    """The simulation's time as the mission thread's clock and sleep.

    In lockstep the bridge runs as fast as PX4 answers (``speed`` None: ahead of the wall
    clock on an idle machine, behind it on a loaded one). A mission that slept its tick
    period in wall seconds would then tick at a third of its rate at three times real time,
    so :meth:`sleep` waits for simulated time: the bridge calls :meth:`ticked` after every
    sensor period. Once :meth:`stop` is called (the lockstep is over and simulated time no
    longer moves) it sleeps in wall seconds, so the mission's link-loss checks still run.

    Parameters
    ----------
    now : callable
        The simulation's time (s).
    """

    WAIT_S = 0.05  # wall time between checks, should a notification be missed

    def __init__(self, now: Callable[[], float]):
        self.now = now
        self._cond = threading.Condition()
        self._stopped = False

    def ticked(self) -> None:
        """Simulated time moved (called by the lockstep loop)."""
        with self._cond:
            self._cond.notify_all()

    def stop(self) -> None:
        """Simulated time no longer moves: sleep in wall seconds from now on."""
        with self._cond:
            self._stopped = True
            self._cond.notify_all()

    def sleep(self, dt_s: float) -> None:
        """Return once ``dt_s`` of simulated time has passed (or, after :meth:`stop`, of
        wall time)."""
        target = self.now() + dt_s
        with self._cond:
            while not self._stopped and self.now() < target:
                self._cond.wait(self.WAIT_S)
            stopped = self._stopped
        if stopped:
            time.sleep(max(0.0, min(dt_s, target - self.now())))


class _Progress(RunObserver):
    """A RunObserver that keeps the mission's phase and target for the progress line."""

    def __init__(self) -> None:
        self.phase, self.target = "", 0

    def on_record(self, rec: MissionRecord) -> None:
        self.phase, self.target = rec.status.phase, rec.status.target_index + 1


class MissionThread(threading.Thread):
    """``qr01 fly --devices sim`` in a thread: :func:`qr01.hw.fly.fly` with
    :class:`~qr01.hw.mavlink_link.MavlinkVehicle` and :class:`~qr01.hw.devices.SimDevices`,
    recording ``run.mcap`` into ``out``. The run folder is written by the caller
    (:meth:`write`), after the lockstep has stopped.

    Parameters
    ----------
    cfg : VehicleConfig
    planes : sequence of Plane
    seed : int
    url : str
        pymavlink URL (PX4's onboard port, ``udpin:127.0.0.1:14540``).
    devices_port : int
    out : Path
        The mission's run folder.
    ready : callable
        True once PX4 is ready for takeoff; the mission starts then.
    ready_timeout_s, connect_timeout_s, max_time_s : float
        Wall-time limits (s).
    signing_key : bytes, optional
        MAVLink 2 signing key PX4 was provisioned with (:func:`prepare_px4`).
    plane_fixes : bool
        Send the landed-on plane's position as a vision fix (:func:`qr01.hw.fly.fly`); on
        when PX4 flies on vision.
    devices_key : SessionKey, optional
        The device channel's session key, handed over in memory (the bridge is in this
        process); default: its key file.
    sim_clock : callable, optional
        The simulation's time (s): the mission's clock (see :meth:`_clock`); default the
        wall clock.
    sim_sleep : callable, optional
        Sleep for this many seconds of the mission's clock (:meth:`SimClock.sleep`);
        default ``time.sleep`` (right for the wall clock only).
    dds_domain : int, optional
        Fly over uXRCE-DDS (:class:`~qr01.hw.dds.link.DdsVehicle` on this domain) instead
        of MAVLink on ``url``.
    dds_namespace : str
        The namespace of PX4's topics on that domain ("" for none).
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        planes: Sequence[Any],
        seed: int,
        url: str,
        devices_port: int,
        out: Path,
        ready: Callable[[], bool],
        *,
        ready_timeout_s: float = 120.0,
        connect_timeout_s: float = 60.0,
        max_time_s: float = 1800.0,
        signing_key: bytes | None = None,
        plane_fixes: bool = False,
        devices_key: Any | None = None,
        sim_clock: Callable[[], float] | None = None,
        sim_sleep: Callable[[float], None] | None = None,
        dds_domain: int | None = None,
        dds_namespace: str = "",
    ):
        super().__init__(name="qr01-fly", daemon=True)
        self.dds_domain, self.dds_namespace = dds_domain, dds_namespace
        self.signing_key, self.plane_fixes = signing_key, plane_fixes
        self.devices_key = devices_key
        self.cfg, self.planes, self.seed = cfg, tuple(planes), seed
        self.url, self.devices_port, self.out = url, devices_port, out
        self.ready = ready
        self.ready_timeout_s, self.connect_timeout_s = ready_timeout_s, connect_timeout_s
        self.max_time_s = max_time_s
        self.cancel = threading.Event()
        self.progress = _Progress()
        self.result: Any = None
        self.error: str | None = None
        self.t0_wall: float | None = None  # fly's clock origin (time.monotonic)
        self.t0_sim: float | None = None  # the same instant in simulated (PX4's) time
        self.sim_clock = sim_clock
        self.sim_sleep = sim_sleep or time.sleep
        self.waited_ready = False

    def _clock(self) -> float:
        """fly's clock: the simulation's time when it has one, else the wall clock. In
        lockstep, PX4 and MuJoCo run at whatever speed the machine allows (a third of real
        time on a loaded one); a mission timed on the wall clock then rested 3 s of wall time,
        1 s simulated, and the physics rightly refused a rest that short."""
        now = self.sim_clock() if self.sim_clock is not None else time.monotonic()
        if self.t0_wall is None:
            self.t0_wall = time.monotonic()  # fly() reads its clock first for t0
            self.t0_sim = self.sim_clock() if self.sim_clock is not None else None
        return now

    def wait_ready(self) -> bool:
        """Wait (at most ``ready_timeout_s``) for PX4 to say it is ready, setting
        ``waited_ready``; False when cancelled meanwhile (the mission must not start)."""
        deadline = time.monotonic() + self.ready_timeout_s
        while not self.ready() and time.monotonic() < deadline:
            if self.cancel.wait(0.1):
                return False
        self.waited_ready = self.ready()
        return True

    def run(self) -> None:
        from qr01.hw.dds.link import DdsLinkError
        from qr01.hw.devices import SimDevices
        from qr01.hw.fly import fly
        from qr01.hw.mavlink_link import LinkError, MavlinkVehicle
        from qr01.log.mcap_log import McapRecorder

        if not self.wait_ready():
            return
        # lockstep: PX4 and the simulation stall together on a loaded machine; PX4's 1 Hz
        # heartbeat is 1 Hz of simulated time (two sessions on two busy cores ran at a third of
        # real time while booting, at times a tenth: 3 s and then 10 s of wall-clock heartbeat
        # timeout ended missions whose telemetry still flowed; a dead PX4 shows in the
        # telemetry timeout within seconds)
        timeout = max(3.0, self.cfg.mission.link_loss_timeout_s)
        link: Any
        if self.dds_domain is not None:
            from qr01.hw.dds.link import DdsVehicle

            link = DdsVehicle(
                self.dds_domain, telemetry_timeout_s=timeout, namespace=self.dds_namespace
            )
        else:
            link = MavlinkVehicle(
                self.url,
                telemetry_timeout_s=timeout,
                heartbeat_timeout_s=max(
                    LOCKSTEP_HEARTBEAT_TIMEOUT_S, self.cfg.mission.heartbeat_timeout_s
                ),
                signing_key=self.signing_key,
            )
        devices = SimDevices(
            port=self.devices_port,
            n_zones=self.cfg.tof.zones_per_side**2,
            key=self.devices_key,
        )
        try:
            deadline = time.monotonic() + self.connect_timeout_s
            while True:
                try:
                    link.wait_for_autopilot(1.0)
                    break
                except (LinkError, DdsLinkError) as err:
                    if self.cancel.is_set() or time.monotonic() > deadline:
                        self.error = str(err)
                        return
            self.out.mkdir(parents=True, exist_ok=True)
            recorder = McapRecorder(self.cfg, self.out / "run.mcap")
            observers: list[RunObserver] = [recorder, self.progress]
            if self.dds_domain is not None:  # QR01's topics on the bus beside PX4's
                from qr01.hw.dds.ros_bus import RosBusPublisher

                observers.append(RosBusPublisher(self.cfg, link.bus))
            self.result = fly(
                self.cfg,
                link,
                devices,
                devices,
                self.planes,
                seed=self.seed,
                max_time_s=self.max_time_s,
                observers=observers,
                clock=self._clock,
                sleep=self.sim_sleep,
                plane_fixes=self.plane_fixes,
            )
        except Exception as err:  # reported in the summary, never a traceback
            self.error = f"{type(err).__name__}: {err}"
        finally:
            link.close()
            devices.close()

    def write(self, plots: bool = True) -> list[Path]:
        """Write the mission's run folder (as ``qr01 fly`` does) if it ran."""
        if self.result is None:
            return []
        from qr01.log.run_folder import write_run

        return write_run(self.result, self.out, plots=plots)


# ------------------------------------------------------------------------------ session


@dataclass
class Px4RunResult:
    """What :func:`run_px4` did.

    Attributes
    ----------
    summary : dict
        ``summary.json``.
    out : Path
    files : list of Path
        What was written.
    px4_exit : int or None
        PX4's exit status (None with ``bridge_only``).
    """

    summary: dict[str, Any]
    out: Path
    files: list[Path] = field(default_factory=list)
    px4_exit: int | None = None

    @property
    def success(self) -> bool:
        return bool(self.summary.get("success"))

    @property
    def interrupted(self) -> bool:
        return bool(self.summary.get("interrupted"))


def run_px4(
    cfg: VehicleConfig,
    scenario: Scenario,
    out: Path,
    *,
    px4_bin: Path | None = None,
    bridge_only: bool = False,
    gear: str | None = None,
    airframe: str = "file",
    speed: float | None = 1.0,
    max_time_s: float | None = None,
    boot_timeout_s: float = 60.0,
    stop_timeout_s: float = 10.0,
    plots: bool = True,
    log: Log = print,
    sim_port: int | None = None,
    devices_port: int | None = None,
    localization: str = "gps",
    signing_key: bytes | None = None,
    instance: int | None = None,
    dds: DdsSetup | None = None,
) -> Px4RunResult:
    """Fly ``scenario`` with PX4 SITL on the simulation and write the run folder ``out``.

    Parameters
    ----------
    cfg : VehicleConfig
    scenario : Scenario
    out : Path
        Run folder.
    px4_bin : Path, optional
        PX4's ``bin/px4``; required unless ``bridge_only``.
    bridge_only : bool
        Do not start PX4 or the mission: serve the bridge until PX4 (started by the user,
        with the mission in ``qr01 fly --devices sim``) disconnects or a signal comes.
    gear : {"linkage", "kinematic"}, optional
    airframe : {"file", "env"}
        See :func:`prepare_px4`.
    speed : float or None
        Simulated seconds per wall second once in lockstep (1: real time; None: as fast as
        PX4 and the physics answer, what ``qr01 campaign --px4`` uses). The mission runs on
        the simulation's clock either way (:class:`SimClock`).
    max_time_s : float, optional
        Simulated-time limit (s); default 90 s + 120 s per plane.
    boot_timeout_s : float
        Wall time PX4 has to connect to the bridge (s).
    stop_timeout_s : float
        Wall time between SIGTERM and SIGKILL (s).
    plots : bool
        Write the figures.
    log : callable
        Where progress lines go.
    sim_port, devices_port : int, optional
        TCP port PX4 connects to (default 4560 + the instance, PX4's rule) and the loopback
        device port (default 14600 + the instance, so that runs on other instances never
        share it).
    localization : {"gps", "vision-model"}
        What EKF2 fuses besides IMU and barometer (the bridge's ``localization``); the
        airframe is generated to match.
    signing_key : bytes, optional
        Provision PX4 with this MAVLink 2 signing key (its key file in the working folder,
        before boot) and fly the mission signed; needs a PX4 with signing (PX4 main after
        March 2026).
    instance : int, optional
        PX4's instance number (``-i``); default: the first free one (:func:`claim_instance`).
    dds : DdsSetup, optional
        Fly the mission over uXRCE-DDS (:mod:`qr01.sim.px4_dds`): the agent is started
        before PX4 and stopped after it; None: over MAVLink.

    Raises
    ------
    Px4RunError
        When PX4 cannot be started or never connects (bad input or a broken build).
    """

    if bridge_only == (px4_bin is not None):
        raise Px4RunError("give a PX4 binary, or bridge_only without one")
    if dds is not None and (bridge_only or signing_key is not None or localization != "gps"):
        raise Px4RunError("--link dds flies PX4 on GPS, unsigned, with PX4 started here")
    claim = claim_instance(instance) if px4_bin is not None else InstanceClaim(instance or 0)
    try:
        return _run_claimed(
            cfg, scenario, out, claim.instance, px4_bin=px4_bin, bridge_only=bridge_only,
            gear=gear, airframe=airframe, speed=speed, max_time_s=max_time_s,
            boot_timeout_s=boot_timeout_s, stop_timeout_s=stop_timeout_s, plots=plots, log=log,
            sim_port=sim_port, localization=localization, signing_key=signing_key, dds=dds,
            devices_port=devices_port,
        )  # fmt: skip
    finally:
        claim.release()


@dataclass
class _Session:
    """What one PX4 run started and how it ended: for its teardown and its summary."""

    launch: Px4Launch | None
    bridge: Any  # Px4Bridge (imported late: it pulls in MuJoCo)
    clock: SimClock
    out: Path  # the run folder
    ports: Px4Ports  # the instance's, by PX4's rule
    dds: DdsSetup | None  # the uXRCE-DDS link, or None for MAVLink
    stop: threading.Event = field(default_factory=threading.Event)
    proc: subprocess.Popen[bytes] | None = None
    agent: subprocess.Popen[bytes] | None = None
    mission: MissionThread | None = None
    ended: str = ""
    px4_gone: int | None = None  # PX4's status if it exited by itself
    px4_exit: int | None = None
    agent_exit: int | None = None
    refused: str | None = None  # the device channel's refusals, if any

    @property
    def instance(self) -> int:
        """PX4's instance number."""
        return self.ports.instance


@contextmanager
def _signals_set(stop: threading.Event) -> Iterator[None]:
    """SIGINT and SIGTERM set ``stop`` (main thread only: elsewhere signals are not ours),
    through the teardown too, so a second Ctrl-C cannot leave PX4 running."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in old:
        signal.signal(s, lambda *_: stop.set())
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _run_claimed(
    cfg: VehicleConfig,
    scenario: Scenario,
    out: Path,
    instance: int,
    *,
    px4_bin: Path | None,
    bridge_only: bool,
    gear: str | None,
    airframe: str,
    speed: float | None,
    max_time_s: float | None,
    boot_timeout_s: float,
    stop_timeout_s: float,
    plots: bool,
    log: Log,
    sim_port: int | None,
    devices_port: int | None,
    localization: str,
    signing_key: bytes | None,
    dds: DdsSetup | None,
) -> Px4RunResult:
    """:func:`run_px4` once the instance is this process's."""
    from qr01.sim.px4_bridge import Px4Bridge

    ports = px4_ports(instance)
    out.mkdir(parents=True, exist_ok=True)
    budget = max_time_s or 90.0 + 120.0 * len(scenario.planes)
    launch = (
        prepare_px4(
            cfg,
            px4_bin,
            out,
            airframe=airframe,
            instance=instance,
            localization=localization,
            signing_key=signing_key,
            base_env=None if dds is None else {**os.environ, **dds.px4_env(instance)},
        )
        if px4_bin is not None
        else None
    )
    bridge = Px4Bridge(
        cfg,
        scenario,
        port=ports.simulator_tcp if sim_port is None else sim_port,
        devices_port=ports.devices_udp if devices_port is None else devices_port,
        speed=speed,
        gear=gear,
        truth_hz=TRUTH_HZ,
        localization=localization,
    )
    s = _Session(launch, bridge, SimClock(lambda: bridge.sim.time_s), out, ports, dds)
    with _signals_set(s.stop):
        try:
            _start_processes(s, log)
            s.ended = _connect(bridge, s.proc, s.stop, boot_timeout_s, launch, bridge_only)
            if not s.ended:
                log("PX4 connected; lockstep")
                s.mission = _start_mission(s, cfg, scenario, budget, signing_key, localization)
                s.ended = _lockstep(bridge, s.proc, s.mission, s.stop, budget, log, s.clock)
        finally:
            summary, truth = _teardown(s, stop_timeout_s)
        # still held: a signal while the folder is written only marks the run interrupted
        log(f"session over: {s.ended}")
        return _write_run(cfg, s, summary, truth, px4_bin, airframe, plots, log)


def _start_processes(s: _Session, log: Log) -> None:
    """The XRCE-DDS agent (``s.dds``), then PX4 (unless the user starts it: bridge only)."""
    dds, instance = s.dds, s.instance
    if dds is not None:
        from qr01.sim.px4_dds import start_agent

        s.agent = start_agent(dds, s.out / "xrce_agent.log")
        log(
            f"XRCE-DDS agent started (pid {s.agent.pid}) on udp {dds.port}, "
            f"domain {dds.domain_id}, namespace {dds.namespace_of(instance) or '(none)'}"
        )
    if s.launch is not None:
        s.proc = start_px4(s.launch)
        log(
            f"PX4 started (pid {s.proc.pid}, instance {instance}), airframe "
            f"{s.launch.autostart_id}, in {s.launch.workdir}"
        )
    else:
        log(f"bridge on tcp 127.0.0.1:{s.bridge.port}: start PX4 and `qr01 fly --devices sim`")


def _start_mission(
    s: _Session,
    cfg: VehicleConfig,
    scenario: Scenario,
    budget: float,
    signing_key: bytes | None,
    localization: str,
) -> MissionThread | None:
    """``qr01 fly``'s mission in a thread on the instance's offboard port and the bridge's
    device port, on simulated time; None when PX4 is the user's (bridge only)."""
    launch, devices, dds = s.launch, s.bridge.devices, s.dds
    if launch is None or devices is None:
        return None
    mission = MissionThread(
        cfg,
        scenario.planes,
        scenario.seed,
        f"udpin:127.0.0.1:{s.ports.offboard_udp}",
        devices.port,
        s.out / "fly",
        lambda: console_has(launch.console_log, READY_TEXT),
        max_time_s=budget,
        signing_key=signing_key,
        plane_fixes=localization == "vision-model",
        devices_key=devices.session_key,
        sim_clock=s.clock.now,
        sim_sleep=s.clock.sleep,
        dds_domain=None if dds is None else dds.domain_id,
        dds_namespace="" if dds is None else dds.namespace_of(s.instance),
    )
    mission.start()
    return mission


def _teardown(s: _Session, stop_timeout_s: float) -> tuple[dict[str, Any], Any]:
    """Stop everything ``s`` started, PX4 and the agent by their PIDs; the bridge's summary
    and truth series, read before the bridge closes."""
    s.clock.stop()
    summary, truth = s.bridge.summary(interrupted=s.stop.is_set()), s.bridge.truth_series()
    s.px4_gone = _exited(s.proc, 2.0 if s.ended == PX4_CLOSED else 0.0)
    s.px4_exit = stop_process(s.proc, stop_timeout_s) if s.proc is not None else None
    s.agent_exit = stop_process(s.agent, stop_timeout_s) if s.agent is not None else None
    devices = s.bridge.devices
    s.refused = devices.channel.refusal_text() if devices is not None else None
    s.bridge.close()
    if s.mission is not None:
        s.mission.cancel.set()
        s.mission.join(15.0)
    return summary, truth


def _write_run(
    cfg: VehicleConfig,
    s: _Session,
    summary: dict[str, Any],
    truth: Any,
    px4_bin: Path | None,
    airframe: str,
    plots: bool,
    log: Log,
) -> Px4RunResult:
    """The run folder: truth series, the mission's folder, ULogs, EKF2's report, the summary
    (physics' landings joined with what PX4 and the mission said) and its HTML report."""
    from qr01.log.report import write_summary_report
    from qr01.log.store import write_json, write_series

    out = s.out
    summary["interrupted"] = s.stop.is_set()
    files = [write_series(truth, out / "truth.parquet")]
    summary["px4"] = _px4_summary(s, px4_bin, airframe)
    if s.mission is not None:
        files += _fly_summary(s, s.mission, summary, plots)
    if s.launch is not None:
        ulogs = copy_ulogs(s.launch.workdir, out)
        files += ulogs
        summary["px4"]["ulogs"] = [p.name for p in ulogs]
        if ulogs:
            summary["px4"]["estimate"] = estimate_report(cfg, ulogs[0], truth, out, plots, log)
    files.append(write_json(summary, out / "summary.json"))
    files.append(write_summary_report(out, summary))
    return Px4RunResult(summary, out, files, s.px4_exit)


def _px4_summary(s: _Session, px4_bin: Path | None, airframe: str) -> dict[str, Any]:
    """The summary's ``px4`` section: the build, airframe, instance, ports and how it ended."""
    started, instance, dds = s.launch is not None, s.instance, s.dds
    px4: dict[str, Any] = {
        "bin": str(px4_bin) if px4_bin is not None else None,
        "autostart": s.launch.autostart_id if s.launch is not None else None,
        "airframe": airframe if started else None,
        "instance": instance if started else None,
        "sim_port": s.bridge.port,
        "offboard_port": s.ports.offboard_udp if started else None,
        "exit": s.px4_exit,
        "exited_by_itself": s.px4_gone is not None,
        "ended": s.ended,
        "link": "mavlink" if dds is None else "dds",
    }
    if dds is not None:
        px4["dds"] = {
            "agent": str(dds.agent_bin),
            "domain_id": dds.domain_id,
            "port": dds.port,
            "namespace": dds.namespace_of(instance),
            "agent_exit": s.agent_exit,
        }
    return px4


def _fly_summary(
    s: _Session, mission: MissionThread, summary: dict[str, Any], plots: bool
) -> list[Path]:
    """Write the mission's run folder, put its ``fly`` section (and the vehicle's verdict
    against the physics') into ``summary`` and say why the run aborted; the files written."""
    from qr01.log.summary import verdict_agreement

    files = mission.write(plots)
    fly = mission.result.summary() if mission.result is not None else None
    summary["fly"] = {
        "run_folder": "fly",
        "error": mission.error,
        "aborted": fly["aborted"] if fly else None,
        "success": fly["success"] if fly else False,
        "waited_for_ready": mission.waited_ready,
        # fly's clock is simulated time: a row of fly/timeseries.parquet at t is at
        # truth.parquet's t0_sim + t; t0_wall is that instant on its "wall" column
        "clock": "simulated" if mission.t0_sim is not None else "wall",
        "t0_sim": mission.t0_sim,
        "t0_wall": mission.t0_wall,
    }
    if fly is not None:
        # the vehicle's own verdict (fly/summary.json) against the physics', plane by plane
        summary["fly"]["onboard_verdict"] = verdict_agreement(summary["landings"], fly["landings"])
    reason = mission.error or (fly["aborted"] if fly else "the mission did not run")
    reason = _abort_reason(reason, s.px4_gone, s.refused, s.launch)
    if reason and not s.stop.is_set():
        summary["aborted"] = reason
        summary["success"] = False
    return files


def _exited(proc: subprocess.Popen[bytes] | None, wait_s: float) -> int | None:
    """PX4's exit status if it has exited by itself (within ``wait_s``), else None."""
    if proc is None:
        return None
    try:
        return proc.wait(wait_s) if wait_s > 0 else proc.poll()
    except subprocess.TimeoutExpired:
        return None


def _abort_reason(
    reason: str | None, px4_gone: int | None, refused: str | None, launch: Px4Launch | None
) -> str | None:
    """What ended the run, said as what happened: PX4's exit rather than the heartbeat it
    stopped sending, and the device channel's refusals rather than the frames that never
    came."""
    if px4_gone is not None:
        where = f"; see {launch.console_log}" if launch is not None else ""
        then = f" (mission: {reason})" if reason else ""
        return f"PX4 exited with status {px4_gone}{where}{then}"
    if reason and refused:
        return f"{reason}; {refused}"
    return reason


def _connect(
    bridge: Any,
    proc: subprocess.Popen[bytes] | None,
    stop: threading.Event,
    timeout_s: float,
    launch: Px4Launch | None,
    bridge_only: bool,
) -> str:
    """Wait for PX4's TCP connection; "" once connected, else why not."""
    deadline = None if bridge_only else time.monotonic() + timeout_s
    while not bridge.wait_for_px4(0.25):
        if stop.is_set():
            return "interrupted before PX4 connected"
        if proc is not None and proc.poll() is not None:
            where = f"; see {launch.console_log}" if launch is not None else ""
            raise Px4RunError(f"PX4 exited with status {proc.returncode} before connecting{where}")
        if deadline is not None and time.monotonic() > deadline:
            where = f"; see {launch.console_log}" if launch is not None else ""
            raise Px4RunError(
                f"PX4 did not connect to tcp port {bridge.port} in {timeout_s:.0f} s{where}"
            )
    return ""


def _lockstep(
    bridge: Any,
    proc: subprocess.Popen[bytes] | None,
    mission: MissionThread | None,
    stop: threading.Event,
    budget_s: float,
    log: Log,
    clock: SimClock | None = None,
) -> str:
    """Step the bridge until the mission ends, PX4 goes, a signal or the time limit."""
    next_report = 10.0
    while True:
        if stop.is_set():
            return "interrupted"
        if not bridge.step_once().connected:
            return PX4_CLOSED
        if clock is not None:
            clock.ticked()
        t = bridge.sim.time_s
        if mission is not None and not mission.is_alive():
            return "mission over" if mission.result is not None else "mission could not start"
        if t >= budget_s:
            return f"time limit of {budget_s:.0f} s simulated"
        if t >= next_report:
            next_report += 10.0
            if proc is not None and proc.poll() is not None:
                return f"PX4 exited with status {proc.returncode}"
            phase = ""
            if mission is not None and mission.progress.phase:
                phase = f", plane {mission.progress.target} {mission.progress.phase}"
            st = bridge.stats
            log(f"sim {t:5.0f} s{phase}, PX4 armed {bridge.px4_armed}, missed {st.missed}")


__all__ = ["MissionThread", "Px4RunResult", "SimClock", "run_px4"]
