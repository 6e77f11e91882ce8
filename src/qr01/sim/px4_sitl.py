"""PX4 SITL as a process QR01 starts and stops: finding the binary and its ROMFS, the
loopback-only network check, an instance number of its own (PX4's machine-wide lock), the
working folder with the generated airframe, start and stop by PID, and its ULogs.

:mod:`qr01.sim.px4_run` flies the mission on it; :mod:`qr01.sim.px4_dds` adds the agent.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import signal
import socket
import struct
import subprocess
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from qr01.config import VehicleConfig
from qr01.hw.devices import DEVICES_PORT
from qr01.hw.mavlink_link import SITL_OFFBOARD_PORT
from qr01.sim.px4_airframe import (
    DEFAULT_AUTOSTART_ID,
    DEFAULT_MODEL_NAME,
    airframe_params,
    write_airframe,
)

#: environment variable that names the PX4 binary when ``--px4-bin`` is not given
PX4_BIN_ENV = "QR01_PX4_BIN"
#: PX4's generic SITL quad, for ``airframe="env"``
STOCK_AIRFRAME_ID = 10016
READY_TEXT = "Ready for takeoff"
PX4_CLOSED = "PX4 closed the simulator connection"
#: wall time without a PX4 heartbeat before the mission calls the link lost (s)
LOCKSTEP_HEARTBEAT_TIMEOUT_S = 30.0
#: PX4 instance N's simulator link is TCP 4560 + N (px4-rc.mavlinksim): the bridge listens
SIMULATOR_TCP_PORT = 4560
#: + instance: PX4's onboard MAVLink link sends there (px4-rc.mavlink)
OFFBOARD_PORT = SITL_OFFBOARD_PORT
#: PX4 SITL's other ports per instance (px4-rc.mavlink: GCS 18570 + N, 14580 + N; 14280 + N
#: and 13030 + N for the other links), and the ones every instance shares (14550 the GCS it
#: sends to, 8888 uXRCE-DDS)
PX4_OTHER_PORTS = (18570, 14580, 14280, 13030)
PX4_FIXED_PORTS = (14550, 8888)
MAX_INSTANCE = 9  # PX4's offboard port 14540 + N is shared from instance 10 on
TRUTH_HZ = 50.0
#: PX4 settings of the run, not of the vehicle: one log from boot to shutdown
RUN_PARAMS: dict[str, str] = {"SDLOG_MODE": "2"}
#: environment variables of PX4's startup scripts that would change what it starts
PX4_ENV_PREFIXES = ("PX4_SIM", "PX4_SYS_AUTOSTART", "PX4_PARAM_", "PX4_HOME_", "PX4_GZ_")
SIOCGIFFLAGS = 0x8913
IFF_UP, IFF_LOOPBACK = 0x1, 0x8

Log = Callable[[str], None]


class Px4RunError(ValueError):
    """Bad input for ``qr01 sim px4`` (a missing binary, a network that is not loopback
    only); the message is one line and says what to do."""


@dataclass(frozen=True)
class Px4Ports:
    """The loopback ports of one PX4 instance's session: PX4's rule, and QR01's device channel.

    Attributes
    ----------
    instance : int
    simulator_tcp : int
        The bridge listens; PX4's ``simulator_mavlink`` connects (4560 + N).
    offboard_udp : int
        PX4's onboard MAVLink link, where the mission listens (14540 + N).
    devices_udp : int
        The ToF sensor and servo channel of the bridge (14600 + N), so that sessions on two
        instances never share it.
    """

    instance: int
    simulator_tcp: int
    offboard_udp: int
    devices_udp: int


def px4_ports(instance: int) -> Px4Ports:
    """The ports of instance ``instance`` (0 .. ``MAX_INSTANCE``).

    Raises
    ------
    Px4RunError
        For an instance outside [0, 9].
    """
    if not 0 <= instance <= MAX_INSTANCE:
        raise Px4RunError(f"PX4 instance must be in [0, {MAX_INSTANCE}], got {instance}")
    return Px4Ports(
        instance,
        SIMULATOR_TCP_PORT + instance,
        OFFBOARD_PORT + instance,
        DEVICES_PORT + instance,
    )


# ------------------------------------------------------------------------------ inputs


def resolve_px4_bin(arg: str | Path | None, environ: Mapping[str, str] | None = None) -> Path:
    """The PX4 SITL binary: ``arg``, else the ``QR01_PX4_BIN`` environment variable.

    Raises
    ------
    Px4RunError
        When neither names a file, or the file is not executable, or PX4's ``etc`` folder
        is not beside it.
    """
    env = os.environ if environ is None else environ
    text = str(arg) if arg else env.get(PX4_BIN_ENV, "")
    if not text:
        raise Px4RunError(
            f"no PX4 binary: pass --px4-bin PATH or set {PX4_BIN_ENV} "
            "(build PX4's px4_sitl_default target; the binary is build/px4_sitl_default/bin/px4)"
        )
    path = Path(text).expanduser()
    if not path.exists():
        raise Px4RunError(f"PX4 binary {path} does not exist")
    if not path.is_file():
        raise Px4RunError(f"PX4 binary {path} is not a file")
    if not os.access(path, os.X_OK):
        raise Px4RunError(f"PX4 binary {path} is not executable")
    px4_etc_dir(path)
    return path.resolve()


def px4_etc_dir(px4_bin: Path) -> Path:
    """PX4's ``etc`` folder of a build: ``<bin>/../etc``.

    Raises
    ------
    Px4RunError
        When it has no ``init.d-posix/rcS`` (not a SITL build folder).
    """
    etc = px4_bin.resolve().parent.parent / "etc"
    if not (etc / "init.d-posix" / "rcS").is_file():
        raise Px4RunError(
            f"no PX4 SITL etc folder at {etc} (expected init.d-posix/rcS beside the binary's "
            "folder, as in build/px4_sitl_default/)"
        )
    return etc


def interfaces_up() -> list[tuple[str, bool]]:
    """Network interfaces of this process's network namespace that are up, as (name,
    is_loopback), read with the kernel's interface list and SIOCGIFFLAGS (so it is right
    inside ``ip netns exec`` and ``nsenter`` alike)."""
    out = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _, name in socket.if_nameindex():
            req = struct.pack("16sH14x", name.encode()[:15], 0)
            try:
                flags = struct.unpack("16sH14x", fcntl.ioctl(s.fileno(), SIOCGIFFLAGS, req))[1]
            except OSError:
                continue
            if flags & IFF_UP:
                out.append((name, bool(flags & IFF_LOOPBACK)))
    return out


def check_loopback_only(allow_network: bool, up: Sequence[tuple[str, bool]] | None = None) -> str:
    """Refuse to start PX4 where it could be reached from outside.

    PX4 SITL binds its MAVLink UDP ports (14550, 14580, 18570, ...) on every interface and
    broadcasts heartbeats, so it must run in a network namespace with only loopback up.

    Parameters
    ----------
    allow_network : bool
        Only warn (``--allow-network``).
    up : sequence of (str, bool), optional
        Interfaces up (default :func:`interfaces_up`).

    Returns
    -------
    str
        A warning to print, or "" when only loopback is up.

    Raises
    ------
    Px4RunError
        When another interface is up and ``allow_network`` is False.
    """
    up = interfaces_up() if up is None else up
    others = sorted(name for name, loopback in up if not loopback)
    if not others:
        return ""
    msg = (
        f"network interface(s) {', '.join(others)} are up and PX4 binds every interface: "
        "run inside a loopback-only network namespace (ip netns add px4ns; ip -n px4ns link "
        "set lo up; ip netns exec px4ns qr01 sim px4 ...)"
    )
    if not allow_network:
        raise Px4RunError(msg + ", or pass --allow-network")
    return "warning: " + msg


# ------------------------------------------------------------------------------ instance

#: where PX4 SITL keeps its instance locks (hard-coded in platforms/posix main.cpp)
PX4_LOCK_DIR = Path("/tmp")


def px4_instance_busy(instance: int, lock_dir: Path = PX4_LOCK_DIR) -> bool:
    """Whether a PX4 holds ``/tmp/px4_lock-<instance>`` (its POSIX record lock)."""
    path = lock_dir / f"px4_lock-{instance}"
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError:
        return False  # no lock file: no PX4 of that instance has run since boot
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.lockf(fd, fcntl.LOCK_UN)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


@dataclass
class InstanceClaim:
    """A PX4 instance number this process holds (a ``flock`` on ``/tmp/qr01-px4-N.lock``,
    so that two ``qr01 sim px4`` starting at once never pick the same one)."""

    instance: int
    fd: int | None = None

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing drops the flock
            self.fd = None


def claim_instance(wanted: int | None = None, lock_dir: Path = PX4_LOCK_DIR) -> InstanceClaim:
    """The PX4 instance for this run: ``wanted``, or the lowest one in 0..9 that neither
    another ``qr01 sim px4`` nor a running PX4 holds.

    Raises
    ------
    Px4RunError
        When ``wanted`` is taken, or all ten are.
    """
    candidates = range(MAX_INSTANCE + 1) if wanted is None else [wanted]
    for n in candidates:
        try:
            fd = os.open(lock_dir / f"qr01-px4-{n}.lock", os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as err:
            raise Px4RunError(f"cannot create a PX4 instance lock in {lock_dir}: {err}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        if px4_instance_busy(n, lock_dir):
            os.close(fd)
            continue
        return InstanceClaim(n, fd)
    which = f"PX4 instance {wanted} is" if wanted is not None else "PX4 instances 0-9 are all"
    raise Px4RunError(
        f"{which} in use on this machine (/tmp/px4_lock-N, shared by every network "
        "namespace): wait for a run to end, or pass another --instance"
    )


# ------------------------------------------------------------------------------ launch


@dataclass(frozen=True)
class Px4Launch:
    """How to start PX4 for one run.

    Attributes
    ----------
    argv : list of str
        ``[bin, "-d", "-i", instance, "-w", workdir, etc]``.
    env : dict of str to str
        The whole environment of the process.
    workdir : Path
        PX4's working folder (parameters, dataman, ``log/``).
    etc_dir : Path
        The ``etc`` folder PX4 reads (the overlay for ``airframe="file"``).
    console_log : Path
        Where PX4's stdout and stderr go.
    autostart_id : int
        SYS_AUTOSTART.
    """

    argv: list[str]
    env: dict[str, str]
    workdir: Path
    etc_dir: Path
    console_log: Path
    autostart_id: int


def etc_overlay(etc: Path, dest: Path) -> Path:
    """A copy of PX4's ``etc`` folder made of symbolic links, with a real (empty of QR01
    files) ``init.d-posix/airframes`` folder to put an airframe in. Returns ``dest``."""
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    for item in etc.iterdir():
        if item.name != "init.d-posix":
            (dest / item.name).symlink_to(item.resolve())
    posix = dest / "init.d-posix"
    posix.mkdir()
    for item in (etc / "init.d-posix").iterdir():
        if item.name != "airframes":
            (posix / item.name).symlink_to(item.resolve())
    frames = posix / "airframes"
    frames.mkdir()
    for item in (etc / "init.d-posix" / "airframes").iterdir():
        (frames / item.name).symlink_to(item.resolve())
    return dest


def px4_env(
    base: Mapping[str, str], autostart_id: int, params: Mapping[str, str]
) -> dict[str, str]:
    """PX4's environment: ``base`` without the variables PX4's startup scripts read
    (:data:`PX4_ENV_PREFIXES`), plus ``PX4_SYS_AUTOSTART`` and ``PX4_PARAM_<name>`` for each
    of ``params``. ``PX4_SIM_MODEL`` stays unset: with it set to ``none`` PX4 would run SIH,
    its built-in simulator, instead of connecting to ours."""
    env = {k: v for k, v in base.items() if not k.startswith(PX4_ENV_PREFIXES)}
    env["PX4_SYS_AUTOSTART"] = str(autostart_id)
    env.update({f"PX4_PARAM_{k}": str(v) for k, v in params.items()})
    return env


def provision_px4_signing(workdir: Path, key: bytes) -> Path:
    """Write ``key`` where PX4 SITL reads it at boot: ``<workdir>/mavlink/mavlink-signing-key
    .bin``, PX4's layout (32 key bytes, then the timestamp, little-endian), mode 0600."""
    from qr01.files import write_private
    from qr01.hw.signing import px4_key_file

    folder = workdir / "mavlink"
    folder.mkdir(mode=0o700, exist_ok=True)
    return write_private(folder / "mavlink-signing-key.bin", px4_key_file(key))


def prepare_px4(
    cfg: VehicleConfig,
    px4_bin: Path,
    out: Path,
    *,
    airframe: str = "file",
    instance: int = 0,
    base_env: Mapping[str, str] | None = None,
    localization: str = "gps",
    signing_key: bytes | None = None,
) -> Px4Launch:
    """Write the airframe into ``out`` and build PX4's command line and environment.

    Parameters
    ----------
    cfg : VehicleConfig
    px4_bin : Path
        PX4's ``bin/px4`` (checked by :func:`resolve_px4_bin`).
    out : Path
        The run folder: PX4 works in ``out/px4``; the overlay is ``out/px4-etc``; the
        generated airframe and environment file are also kept in ``out/airframe``.
    airframe : {"file", "env"}
        "file": QR01's airframe 10250 in the ``etc`` overlay; "env": PX4's stock 10016 with
        the QR01 parameters as ``PX4_PARAM_*``.
    instance : int
        PX4 instance (ports 4560, 14540, ... + instance).
    base_env : mapping, optional
        Environment to start from (default ``os.environ``).
    localization : {"gps", "vision-model"}
        The airframe's EKF2 aiding (:func:`~qr01.sim.px4_airframe.airframe_params`).
    signing_key : bytes, optional
        Written as PX4's key file, ``mavlink/mavlink-signing-key.bin`` in the working folder
        (mode 0600): PX4 then signs on every MAVLink instance and refuses unsigned messages.

    Raises
    ------
    Px4RunError
        For an unknown ``airframe`` or a bad instance.
    """
    if airframe not in ("file", "env"):
        raise Px4RunError(f"--airframe must be 'file' or 'env', got {airframe!r}")
    if not 0 <= instance <= 9:
        raise Px4RunError(f"PX4 instance must be in [0, 9], got {instance}")
    etc = px4_etc_dir(px4_bin)
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()  # PX4 starts in its working folder: every path must be absolute
    workdir = out / "px4"
    workdir.mkdir(exist_ok=True)
    if signing_key is not None:
        provision_px4_signing(workdir, signing_key)
    params = airframe_params(cfg, localization=localization)
    write_airframe(cfg, out / "airframe", localization=localization)
    run_params = dict(RUN_PARAMS)
    if airframe == "file":
        etc_dir = etc_overlay(etc, out / "px4-etc")
        write_airframe(cfg, etc_dir / "init.d-posix" / "airframes", localization=localization)
        (etc_dir / "init.d-posix" / "airframes" / f"{DEFAULT_MODEL_NAME}.env").unlink()
        autostart = DEFAULT_AUTOSTART_ID
    else:
        etc_dir = etc
        autostart = STOCK_AIRFRAME_ID
        run_params = {p.name: p.text() for p in params} | run_params
    env = px4_env(os.environ if base_env is None else base_env, autostart, run_params)
    argv = [str(px4_bin), "-d", "-i", str(instance), "-w", str(workdir), str(etc_dir)]
    return Px4Launch(argv, env, workdir, etc_dir, out / "px4.log", autostart)


def start_px4(launch: Px4Launch) -> subprocess.Popen[bytes]:
    """Start PX4 with its console into ``launch.console_log``, in its own session (a Ctrl-C
    in the terminal reaches this process, which then stops PX4 itself)."""
    return start_logged(launch.argv, launch.env, launch.console_log, cwd=launch.workdir)


def start_logged(
    argv: Sequence[str], env: Mapping[str, str], console_log: Path, cwd: Path | None = None
) -> subprocess.Popen[bytes]:
    """A child with its output into ``console_log``, in its own session, so that a Ctrl-C in
    the terminal reaches QR01 only, which then stops the child by its PID."""
    log = console_log.open("wb")
    try:
        return subprocess.Popen(
            list(argv),
            env=dict(env),
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    finally:
        log.close()


def stop_process(proc: subprocess.Popen[Any], timeout_s: float = 10.0) -> int | None:
    """Stop a child by its PID: SIGTERM, then SIGKILL if it is still there after
    ``timeout_s``. Returns its exit status (negative: the signal that ended it)."""
    if proc.poll() is not None:
        return proc.returncode
    try:
        os.kill(proc.pid, signal.SIGTERM)
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        return proc.wait(5.0)
    except ProcessLookupError:
        return proc.wait(1.0)


def find_ulogs(workdir: Path) -> list[Path]:
    """PX4's ULogs under ``workdir/log`` (``<date>/<time>.ulg``), oldest first."""
    root = workdir / "log"
    if not root.is_dir():
        return []
    return sorted(root.rglob("*.ulg"), key=lambda p: (p.stat().st_mtime, str(p)))


def copy_ulogs(workdir: Path, out: Path) -> list[Path]:
    """Copy PX4's ULogs into ``out`` as ``px4.ulg`` (then ``px4-2.ulg``, ...)."""
    copied = []
    for i, src in enumerate(find_ulogs(workdir)):
        dst = out / ("px4.ulg" if i == 0 else f"px4-{i + 1}.ulg")
        shutil.copy2(src, dst)
        copied.append(dst)
    return copied


def console_has(path: Path, text: str) -> bool:
    """Whether PX4's console log at ``path`` contains ``text`` yet."""
    try:
        return text.encode() in path.read_bytes()
    except OSError:
        return False


__all__ = [
    "PX4_BIN_ENV",
    "InstanceClaim",
    "Px4Launch",
    "Px4RunError",
    "check_loopback_only",
    "claim_instance",
    "console_has",
    "copy_ulogs",
    "etc_overlay",
    "find_ulogs",
    "interfaces_up",
    "prepare_px4",
    "px4_env",
    "px4_etc_dir",
    "px4_instance_busy",
    "resolve_px4_bin",
    "start_logged",
    "start_px4",
    "stop_process",
]
