"""Shared fixtures: one OpenCL device per test session (PoCL in CI), programs cached per process."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PYOPENCL_NO_CACHE", "1")

REPO = Path(__file__).resolve().parent.parent
SHARED = REPO.parent / "shared"


def pytest_addoption(parser):
    parser.addoption("--regen-golden", action="store_true", help="rewrite golden images instead of comparing")


@pytest.fixture(scope="session")
def device():
    """The device the renderer would choose here (CLSDF_DEVICE selects another one)."""
    from hostsched.device import shared_device

    return shared_device()


@pytest.fixture(scope="session")
def scalar_device():
    """The same device with one ray per work-item (the GPU form), to test both kernel forms on a CPU."""
    from hostsched.device import shared_device

    return shared_device(packet=1)


@pytest.fixture(scope="session")
def regen_golden(request) -> bool:
    return bool(request.config.getoption("--regen-golden"))
