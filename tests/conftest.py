"""Shared fixtures."""

from __future__ import annotations

import json
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

import pytest

from qr01.config import VehicleConfig, load_config


@pytest.fixture(scope="session")
def cfg() -> VehicleConfig:
    """The packaged QAV250 configuration."""
    return load_config()


def free_udp_port() -> int:
    """A loopback UDP port nobody is using right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_udp() -> socket.socket:
    """A UDP socket bound to 127.0.0.1: unbound, its first ``sendto`` would bind it to every
    interface (network programs here bind loopback only)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def mavlink_udpout(port: int, **kwargs: Any) -> Any:
    """pymavlink's ``udpout:127.0.0.1:PORT`` connection with its socket bound to loopback
    (pymavlink leaves it unbound, so its first send binds every interface)."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", **kwargs)
    conn.port.bind(("127.0.0.1", 0))
    return conn


class LineReader:
    """Drains a child's text pipe on a thread, so a test waits for what the child says (it is
    ready, it found PX4) instead of sleeping for a time a loaded machine may not honour."""

    def __init__(self, pipe: IO[str]):
        self.lines: list[str] = []
        self._new: queue.Queue[str] = queue.Queue()
        self._thread = threading.Thread(target=self._drain, args=(pipe,), daemon=True)
        self._thread.start()

    def _drain(self, pipe: IO[str]) -> None:
        for line in pipe:
            self.lines.append(line)
            self._new.put(line)

    def wait_for(self, text: str, timeout_s: float = 120.0) -> None:
        """Return once ``text`` has arrived (whitespace-insensitive: rich wraps long lines when
        the pipe is no terminal); fail after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        wanted = " ".join(text.split())
        while wanted not in " ".join("".join(self.lines).split()):
            try:
                self._new.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"no {text!r} within {timeout_s} s: {self.text()}") from None

    def text(self, join_s: float = 10.0) -> str:
        """Everything read so far (after waiting up to ``join_s`` for the pipe to close)."""
        self._thread.join(join_s)
        return "".join(self.lines)


#: A foreign process (tests/attacker.py): sends MAVLink to a loopback port, reports replies.
ATTACKER = Path(__file__).with_name("attacker.py")


def attacker_args(
    port: int,
    what: str,
    sysid: int = 99,
    compid: int = 1,
    key: bytes | None = None,
    **options: object,
) -> list[str]:
    """The command line of :data:`ATTACKER`; ``options`` are its flags (``timestamp=N``,
    ``count=N``, ``every_s=S``, ``capture=PATH``, ``listen_s=S``)."""
    args = [sys.executable, str(ATTACKER), str(port), what, "--sysid", str(sysid)]
    args += ["--compid", str(compid)]
    if key is not None:
        args += ["--key", key.hex()]
    for name, value in options.items():
        args += [f"--{name.replace('_', '-')}", str(value)]
    return args


def intrude(
    port: int,
    what: str,
    sysid: int = 99,
    compid: int = 1,
    key: bytes | None = None,
    **options: object,
) -> dict[str, Any]:
    """Run :data:`ATTACKER` to the end: ``{"sent", "received", "armed"}``."""
    res = subprocess.run(
        attacker_args(port, what, sysid, compid, key, **options),
        check=True,
        timeout=120,
        capture_output=True,
        text=True,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


def udp_ports_of(pid: int) -> set[int]:
    """The loopback UDP ports a process of this user has bound: what any local process can
    learn from /proc (an attacker's first step)."""
    inodes = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        cols = line.split()
        if cols[9] in inodes:
            ports.add(int(cols[1].split(":")[1], 16))
    return ports


def loopback_netns_prefix(request: pytest.FixtureRequest, required: bool = True) -> list[str]:
    """[] inside a loopback-only namespace, else ``ip netns exec NAME`` of a fresh one (made
    with ``ip netns add``, deleted at the end of the test), else skip: PX4 binds every
    interface. ``required`` False: where no namespace can be made (not root), [] instead of
    the skip (Ray's local cluster, which also listens on every interface, but is fine on a
    user's machine)."""
    import shutil

    from qr01.sim.px4_sitl import interfaces_up

    if all(lo for _, lo in interfaces_up()):
        return []
    ip = shutil.which("ip")
    if ip is None or os.geteuid() != 0:
        if not required:
            return []
        pytest.skip(
            "not in a loopback-only network namespace and cannot make one (needs root and "
            "iproute2): run `ip netns exec px4ns pytest -m px4`"
        )
    name = f"qr01test{os.getpid()}_{abs(hash(request.node.nodeid)) % 10**6}"
    made = subprocess.run([ip, "netns", "add", name], capture_output=True, text=True)
    if made.returncode != 0:
        if not required:
            return []
        pytest.skip(f"cannot make a network namespace: {made.stderr.strip()}")
    request.addfinalizer(lambda: subprocess.run([ip, "netns", "delete", name], check=False))
    subprocess.run([ip, "-n", name, "link", "set", "lo", "up"], check=True)
    return [ip, "netns", "exec", name]
