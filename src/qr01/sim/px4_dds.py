"""``qr01 sim px4 --link dds``: PX4 SITL's uXRCE-DDS client and the Micro XRCE-DDS Agent.

PX4 SITL's ``rcS`` starts ``uxrce_dds_client start -t udp -p $PX4_UXRCE_DDS_PORT`` (8888
by default) towards 127.0.0.1 with ``UXRCE_DDS_DOM_ID`` set from ``ROS_DOMAIN_ID``; the agent
(``MicroXRCEAgent udp4 -p PORT``, eProsima's, a Fast DDS participant) puts PX4's topics on that
DDS domain, where :class:`~qr01.hw.dds.link.DdsVehicle` flies the mission. The agent is
started before PX4 and stopped by its PID after it, like PX4. Both bind every interface: this
runs only in the loopback-only namespace :func:`qr01.sim.px4_sitl.check_loopback_only` asks
for, with a multicast route on ``lo`` for the agent's discovery.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from qr01.sim.px4_sitl import start_logged

#: environment variable naming the agent when ``--xrce-agent-bin`` is not given
XRCE_AGENT_ENV = "QR01_XRCE_AGENT_BIN"
#: PX4 SITL's default agent port (rcS)
XRCE_PORT = 8888


class DdsSetupError(ValueError):
    """A missing agent or a bad DDS setting; the message is one line."""


@dataclass(frozen=True)
class DdsSetup:
    """How the mission reaches PX4 over DDS.

    Attributes
    ----------
    agent_bin : Path
        ``MicroXRCEAgent``.
    domain_id : int
        DDS domain (PX4's UXRCE_DDS_DOM_ID, ROS_DOMAIN_ID), 0..232.
    port : int
        UDP port the agent listens on and PX4's client sends to.
    namespace : str, optional
        The topics' namespace (PX4's client ``-n``); None: what PX4 SITL's rcS gives the
        instance (:func:`~qr01.hw.dds.link.sitl_namespace`: none for 0, ``px4_N`` else).
    """

    agent_bin: Path
    domain_id: int = 0
    port: int = XRCE_PORT
    namespace: str | None = None

    def namespace_of(self, instance: int) -> str:
        """The namespace PX4's client on ``instance`` uses in this session."""
        from qr01.hw.dds.link import check_namespace, sitl_namespace

        if self.namespace is None:
            return sitl_namespace(instance)
        return check_namespace(self.namespace)

    def px4_env(self, instance: int) -> dict[str, str]:
        """What PX4's rcS reads to start its client on this domain, port and namespace
        (``PX4_UXRCE_DDS_NS`` always set, so that the namespace is the one QR01 reads
        whatever the caller's environment holds)."""
        return {
            "ROS_DOMAIN_ID": str(self.domain_id),
            "PX4_UXRCE_DDS_PORT": str(self.port),
            "PX4_UXRCE_DDS_NS": self.namespace_of(instance),
        }


def resolve_agent_bin(arg: str | Path | None, environ: Mapping[str, str] | None = None) -> Path:
    """The agent binary: ``arg``, else ``$QR01_XRCE_AGENT_BIN``.

    Raises
    ------
    DdsSetupError
        When neither names an executable file.
    """
    env = os.environ if environ is None else environ
    text = str(arg) if arg else env.get(XRCE_AGENT_ENV, "")
    if not text:
        raise DdsSetupError(
            f"--link dds needs the Micro XRCE-DDS Agent: pass --xrce-agent-bin PATH or set "
            f"{XRCE_AGENT_ENV} (MicroXRCEAgent, v2.3.0 tested; docs/ros2.md)"
        )
    path = Path(text).expanduser()
    if not path.is_file() or not os.access(path, os.X_OK):
        raise DdsSetupError(f"agent {path} is not an executable file")
    return path.resolve()


def agent_env(agent_bin: Path, base: Mapping[str, str]) -> dict[str, str]:
    """The agent's environment: ``base``, with the install prefix's ``lib`` folder first on
    ``LD_LIBRARY_PATH`` when there is one beside ``bin`` (a CMake install without RPATH,
    as the agent's own ``cmake --install`` makes, does not find libmicroxrcedds_agent)."""
    env = dict(base)
    lib = agent_bin.parent.parent / "lib"
    if lib.is_dir():
        env["LD_LIBRARY_PATH"] = os.pathsep.join(
            p for p in (str(lib), base.get("LD_LIBRARY_PATH", "")) if p
        )
    return env


def start_agent(setup: DdsSetup, console_log: Path) -> subprocess.Popen[bytes]:
    """``MicroXRCEAgent udp4 -p PORT`` with its output into ``console_log``, in its own
    session (stopped by the caller, by PID)."""
    argv = [str(setup.agent_bin), "udp4", "-p", str(setup.port)]
    return start_logged(argv, agent_env(setup.agent_bin, os.environ), console_log)
