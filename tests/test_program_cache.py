"""clsdf's binary cache for the implementations that keep no build between processes (Intel's CPU runtime).

The second process loads what the first built, renders the same pixels, and says so in the build log; a cache
entry that no longer loads is built again and replaced, silently; the key follows the CPU that
CL_CONFIG_CPU_TARGET_ARCH tells the runtime to compile for; CLSDF_PROGRAM_CACHE=0 keeps nothing.
"""

from __future__ import annotations

import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pyopencl as cl
import pytest

from clsdf.image import read_image
from hostsched import device as hd
from hostsched import program as hp
from tests.conftest import REPO

ROOM = REPO / "scenes" / "room.toml"


def _intel_or_skip():
    if hd.intel_library() is None:
        pytest.skip("Intel's OpenCL runtime is not installed (pip install 'clsdf[intel]')")


def _render(tmp_path, cache, name, **extra):
    out = tmp_path / f"{name}.exr"
    env = {**os.environ, "CLSDF_CACHE": str(cache), **extra}
    env.pop("OCL_ICD_FILENAMES", None)
    args = ["render", str(ROOM), "--device", "intel", "--width", "40", "--height", "24", "-o", str(out)]
    r = subprocess.run(
        [sys.executable, "-m", "clsdf.cli", *args, "--aov", "depth", "--aov", "normal", "--aov", "id"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0 and r.stderr == "", r.stderr
    return read_image(out)[0]


def _bins(cache):
    folder = cache / "programs"
    return sorted(folder.glob("*.bin")) if folder.is_dir() else []


def test_a_second_process_loads_the_first_ones_builds(tmp_path):
    _intel_or_skip()
    cache = tmp_path / "cache"
    first = _render(tmp_path, cache, "first")
    bins = _bins(cache)
    assert bins and all(b.with_suffix(".json").is_file() for b in bins)
    stamp = {b: b.read_bytes() for b in bins}
    second = _render(tmp_path, cache, "second")
    assert np.array_equal(first, second)  # colour, depth, normal and ID, bit for bit
    assert {b: b.read_bytes() for b in _bins(cache)} == stamp  # loaded, not written again
    # A binary that no longer loads (a truncated or foreign file) is built again and replaced, silently.
    for b in bins:
        b.write_bytes(b"not a binary")
    for f in cache.glob("*.npz"):  # the baked fields too, so that the bake's program is built again as well
        f.unlink()
    third = _render(tmp_path, cache, "third")
    assert np.array_equal(first, third)
    assert all(b.read_bytes() != b"not a binary" for b in _bins(cache))
    # Off: nothing kept.
    off = tmp_path / "off"
    _render(tmp_path, off, "off", CLSDF_PROGRAM_CACHE="0")
    assert _bins(off) == []


def test_the_build_log_says_where_a_program_came_from(tmp_path, monkeypatch):
    """In one process: a second ProgramCache loads the first one's binary, keeps the log it was built with,
    and its kernel computes the same."""
    _intel_or_skip()
    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path))
    monkeypatch.delenv("CLSDF_PROGRAM_CACHE", raising=False)
    dev = hd.shared_device("intel").device
    ctx = cl.Context([dev])
    src = "__kernel void k(__global float *o) { int i = get_global_id(0); o[i] = sqrt((float)i) + 0.5f; }"
    outs = []
    for _ in range(2):
        pc = hp.ProgramCache()
        prg = pc.program(ctx, src, ["-DX=1"], name="k.cl")
        q = cl.CommandQueue(ctx)
        buf = cl.Buffer(ctx, cl.mem_flags.WRITE_ONLY, 64 * 4)
        pc.kernel(prg, "k")(q, (64,), None, buf)
        host = np.empty(64, np.float32)
        cl.enqueue_copy(q, host, buf)
        q.finish()
        outs.append((host, pc.loaded, pc.logs[-1]))
    (a, loaded_a, log_a), (b, loaded_b, log_b) = outs
    assert np.array_equal(a, b) and (loaded_a, loaded_b) == (0, 1)
    assert not log_a.cached and log_b.cached and log_b.log == log_a.log
    assert "from the binary cache" in log_b.format() and "from the binary cache" not in log_a.format()


def test_the_key_follows_what_the_compiler_targets(monkeypatch):
    plat = SimpleNamespace(name="Intel(R) OpenCL", version="OpenCL 3.0 LINUX")
    dev = SimpleNamespace(
        name="CPU", version="OpenCL 3.0", driver_version="2026.2", type=cl.device_type.CPU, platform=plat
    )
    monkeypatch.delenv(hd.INTEL_ARCH_VAR, raising=False)
    monkeypatch.setattr(hd, "intel_library", lambda: None)
    monkeypatch.setitem(hd._icd_state, "intel", None)
    auto = hp.device_identity(dev)
    monkeypatch.setenv(hd.INTEL_ARCH_VAR, "core-avx2")
    avx2 = hp.device_identity(dev)
    assert auto[-1] == "auto" and avx2[-1] == "core-avx2"
    keys = {hp.binary_key(d, o, s) for d in (auto, avx2) for o in (["-DA=1"], ["-DA=2"]) for s in ("x", "y")}
    assert len(keys) == 8  # device, options and source each change the key
    assert hp.binary_key(auto, ["-DA=1"], "x") == hp.binary_key(auto, ("-DA=1",), "x")
    assert hp.keeps_no_builds(dev)
    pocl = SimpleNamespace(name="Portable Computing Language")
    assert not hp.keeps_no_builds(SimpleNamespace(platform=pocl, type=cl.device_type.CPU))
