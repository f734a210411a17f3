"""A successful build prints nothing, from a cold kernel cache, on every installed CPU implementation.

PoCL's clang prints its "N warnings generated." summary straight to stderr and PyOpenCL warns on every
non-empty log; a warm cache compiles nothing and so hides both (issue 14: two CI failures on a fresh AVX2
machine). Each render here runs in a fresh process with an empty PoCL cache and an empty bake cache.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from hostsched import device as hd
from tests.conftest import REPO

ROOM = REPO / "scenes" / "room.toml"


def _installed(name: str) -> bool:
    try:
        hd.select_device(name)
        return True
    except hd.DeviceError:
        return False


def _cold_env(tmp_path) -> dict[str, str]:
    env = dict(os.environ)
    env["POCL_CACHE_DIR"] = str(tmp_path / "pocl")
    env["CLSDF_CACHE"] = str(tmp_path / "fields")
    env.pop("PYOPENCL_COMPILER_OUTPUT", None)  # as a user has it; with it set PyOpenCL prints logs itself
    return env


def _clsdf(args, env, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "clsdf.cli", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.parametrize(
    "device, packet",
    [("pocl", 0), ("pocl", 1), ("pocl", 16), ("intel", 0)],
    ids=["pocl-native", "pocl-p1", "pocl-p16", "intel-native"],
)
def test_cold_render_writes_nothing_to_stderr(tmp_path, device, packet):
    if not _installed(device):
        pytest.skip(f"{device} is not installed here (pip install 'clsdf[{device}]')")
    out = tmp_path / "room.png"
    args = ["render", str(ROOM), "-o", str(out), "--width", "48", "--height", "27", "--device", device]
    r = _clsdf([*args, "--set", f"trace.packet={packet}"], _cold_env(tmp_path))
    refusal = _refusal(device, packet)
    if (
        refusal
    ):  # a packet this device's compiler cannot hold (hostsched.device.decide): one line, nothing written
        assert (r.returncode, r.stderr, r.stdout) == (2, f"clsdf: error: {refusal}\n", "")
        assert not out.exists()
        pytest.skip(f"{device} refuses packet {packet} here: {refusal}")
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stderr == "", f"a successful cold render wrote to stderr:\n{r.stderr[:2000]}"
    assert r.stdout.strip() == f"wrote {out} (48x27)" and out.is_file()


def _refusal(device: str, packet: int) -> str:
    """Why ``device`` refuses ``packet`` (hostsched.device.decide), or ''."""
    if not packet:
        return ""
    try:
        hd.decide(hd.DeviceInfo.from_cl(hd.select_device(device)), packet)
    except hd.DeviceError as exc:
        return str(exc)
    return ""


def test_build_log_keeps_and_explains_the_output(tmp_path):
    """What the compiler said is kept per program; a forced packet wider than the vectors is explained."""
    pocl = hd.select_device("pocl")
    wide = hd.profile_of(pocl).vector_width < 16  # what the compiler targets, not only what the CPU reports
    # 16 wherever PoCL builds it; where its compiler's registers are narrower than the CPU's it refuses any
    # wider packet (test_cold_render_writes_nothing_to_stderr), and the widest it takes is forced instead.
    forced = 16 if not _refusal("pocl", 16) else hd.profile_of(pocl).packet
    env = _cold_env(tmp_path)
    args = ["info", str(ROOM), "--width", "32", "--height", "18", "--device", "pocl", "--build-log"]
    r = _clsdf([*args, "--set", f"trace.packet={forced}"], env)
    assert r.returncode == 0 and r.stderr == "", r.stderr[-2000:]
    lines = r.stdout.splitlines()
    assert re.match(rf"\d+ programs built on .* \(packet {forced}\); compiler output:$", lines[0]), lines[0]
    heads = [ln for ln in lines if ".cl on " in ln]
    assert any(h.startswith("trace.cl on ") and f"-DPW={forced}" in h for h in heads), heads
    wide = wide and forced == 16
    if wide:  # this CPU's vectors hold fewer than 16 floats: clang's -Wpsabi note, and our note on it
        assert "changes the ABI" in r.stdout and "note: -Wpsabi" in r.stdout
    r = _clsdf([*args, "--json"], env)
    recs = json.loads(r.stdout)
    assert recs and all(
        {"name", "device", "options", "log", "printed", "notes", "warnings"} <= set(x) for x in recs
    )
    assert all(x["warnings"] == 0 for x in recs), [x["name"] for x in recs if x["warnings"]]  # native: clean


def test_failed_build_raises_with_the_whole_log(device):
    from hostsched.program import CACHE, BuildError

    with pytest.raises(BuildError) as exc:
        CACHE.program(
            device.context, "__kernel void k(__global float *x) { x[0] = undefined_name; }", [], "bad.cl"
        )
    msg = str(exc.value)
    assert msg.startswith("OpenCL build of bad.cl failed") and "undefined_name" in msg
