"""Shared fixtures: a private port, a loopback bus, the real Kinect recordings."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from services.runtime import BusConfig, GatedEventLoop  # noqa: E402
from tests.helpers import free_port, shared_data  # noqa: E402


def pytest_asyncio_loop_factories(config, item):  # noqa: ANN001, ANN201 (pytest-asyncio's hook)
    """Async tests run on the loop ``lfd`` runs nodes on, so inline delivery is exercised."""
    return {"gated": GatedEventLoop}


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def bus(port: int) -> BusConfig:
    """The embedded default on a private port: first node listens, the rest connect."""
    return BusConfig(port=port)


@pytest.fixture
def kinect_dir() -> Path:
    data = shared_data()
    if data is None or not (data / "kinect-gestures").is_dir():
        why = "real Kinect recordings not found: set LFD_SHARED_DIR or place ../shared/data"
        print(f"skip reason: {why}")
        pytest.skip(why)
    return data / "kinect-gestures"
