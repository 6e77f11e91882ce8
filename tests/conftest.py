"""Shared fixtures."""

from __future__ import annotations

import pytest

from qr01.config import VehicleConfig, load_config


@pytest.fixture(scope="session")
def cfg() -> VehicleConfig:
    """The packaged QAV250 configuration."""
    return load_config()
