"""Shared fixtures."""

from __future__ import annotations

import socket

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
