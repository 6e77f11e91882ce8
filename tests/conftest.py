"""Shared fixtures."""

from __future__ import annotations

import socket
import subprocess
import sys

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


# A foreign process: sends to a UDP port as the given system, signed with a key or not.
INTRUDER = r"""
import os, sys, time
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
port, sysid, compid, what = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
key = bytes.fromhex(sys.argv[5]) if len(sys.argv) > 5 else None
c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                               source_component=compid)
if key:
    c.setup_signing(key, sign_outgoing=True)
m = mavutil.mavlink
for _ in range(10):
    if what == "land":  # DO_SET_MODE AUTO.LAND, NAV_LAND, disarm
        c.mav.command_long_send(1, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 4, 6, 0, 0, 0, 0)
        c.mav.command_long_send(1, 1, m.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        c.mav.command_long_send(1, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)
    elif what == "autopilot":  # PX4's heartbeat and a position 50 m away
        c.mav.heartbeat_send(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 129, 0, 4)
        c.mav.local_position_ned_send(1000, 50.0, 50.0, -20.0, 0, 0, 0)
    time.sleep(0.05)
"""


def intrude(port: int, what: str, sysid: int = 99, compid: int = 1, key: bytes | None = None):
    args = [sys.executable, "-c", INTRUDER, str(port), str(sysid), str(compid), what]
    if key is not None:
        args.append(key.hex())
    subprocess.run(args, check=True, timeout=60)
