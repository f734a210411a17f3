"""Shared fixtures: one OpenCL device per test session (PoCL in CI), programs cached per process."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PYOPENCL_NO_CACHE", "1")
# The suite runs on PoCL, which every install has (also where a GPU would be the automatic choice);
# tests/test_cross_impl.py runs the other implementations; CLSDF_DEVICE picks another for the whole suite.
os.environ.setdefault("CLSDF_DEVICE", "pocl")
# Oclgrind reads its checks from the environment when its platform loads (they cost nothing on other
# devices). Invalid accesses are always checked; data races on request. The uninitialized-value plugin of
# Oclgrind 21.10 segfaults on shade.cl (it runs trace.cl fine), killing the whole process, so
# tests/test_oclgrind.py runs it in a subprocess on the kernels it survives.
os.environ.setdefault("OCLGRIND_DATA_RACES", "1")

REPO = Path(__file__).resolve().parent.parent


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


@pytest.fixture(params=["packet", "scalar"])
def dev(request, device, scalar_device):
    """Each kernel form in turn: the device's packets, then one ray per work-item."""
    return device if request.param == "packet" else scalar_device


@pytest.fixture(scope="session")
def regen_golden(request) -> bool:
    return bool(request.config.getoption("--regen-golden"))


def oclgrind_device(packet: int = 1):
    """The Oclgrind simulator as a device, or skip the test where it is not installed."""
    from hostsched.device import DeviceError, shared_device

    try:
        return shared_device("oclgrind", packet=packet)
    except DeviceError:
        pytest.skip("Oclgrind is not installed (pip install 'clsdf[oclgrind]')")


def assert_oclgrind_clean(err: str) -> None:
    """Fail on any diagnostic that Oclgrind printed (invalid access, uninitialized value, data race)."""
    bad = [
        ln for ln in err.splitlines() if any(w in ln for w in ("Invalid", "Uninitialized", "race", "error"))
    ]
    assert not bad, "\n".join(bad[:20])
