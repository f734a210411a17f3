"""The benchmarks' rows per implementation (``--device``, issue 14): one interleaved run puts a row per device,
and a form that a device cannot build becomes a row with the compiler's reason instead of an abort."""

from __future__ import annotations

import pytest

from hostsched.device import DeviceError, shared_device
from hostsched.program import BuildError


def _intel():
    try:
        return shared_device("intel")
    except DeviceError:
        pytest.skip("Intel's OpenCL CPU runtime is not installed (pip install 'clsdf[intel]')")


def test_ladder_puts_one_row_per_implementation_in_one_run():
    from perf import ladder

    _intel()
    res = ladder.run((1,), 32, 18, 1, ("naive", "culled"), ["pocl", "intel", "pocl"])
    levels = [r["level"] for r in res["rows"]]
    assert levels == ["pocl/naive", "pocl/culled", "intel/naive", "intel/culled"]
    assert set(res["devices"]) == {"pocl", "intel"} and all(r["ms"] > 0 for r in res["rows"])
    # the same work on both: the steps AOV (so the samples per pixel) agrees between implementations
    spp = {r["level"]: r["samples_per_pixel"] for r in res["rows"]}
    assert spp["pocl/culled"] == pytest.approx(spp["intel/culled"], rel=1e-3)
    # each level is compared with its own implementation's naive row
    lines = {ln.split()[0]: ln for ln in ladder.speedups(res)}
    ms = {r["level"]: r["ms"] for r in res["rows"]}
    for impl in ("pocl", "intel"):
        ratio = ms[f"{impl}/naive"] / ms[f"{impl}/culled"]
        assert f"N=1: {ratio:.1f}x" in lines[f"{impl}/culled"]


def test_device_tags():
    from perf.trace_bench import _device_tags

    assert _device_tags([None]) == [(None, "")]
    assert _device_tags(["pocl", "pocl"]) == [("pocl", "")]


def test_a_form_the_device_cannot_build_is_a_reason():
    """x86 builtins at packet 16 need 16-float registers (AVX-512): where the device has none, the build fails
    and the benchmark's reason is the compiler's one line; where it has them, the form renders."""
    from perf import peerscene
    from perf.trace_bench import _first_line, make_renderer

    dev = shared_device("pocl")
    try:
        r = make_renderer(peerscene, 16, "1", "deferred", "pocl")
    except DeviceError as e:  # its compiler's registers are narrower than the CPU's: refused before building
        why = _first_line(e)
        assert "\n" not in why and why.startswith("DeviceError: trace.packet 16: ") and "compiles for" in why
        assert dev.profile.vector_width < 16
        return
    except BuildError as e:
        why = _first_line(e)
        assert "\n" not in why and why.startswith("build error: ") and "sqrtps512" in why
        assert dev.profile.vector_width < 16  # the profile would never choose this form here
        return
    f = r.render(("depth",))
    assert (f.aovs["depth"] > 0).any()


def test_local_sizes_puts_one_row_per_shape_and_restores_the_profile():
    """perf.local_sizes: one row per shape, the profile's own row the ratios' base; a renderer built after
    override_local launches its stages in that shape, and the profile's shape is in force again afterwards."""
    from clsdf.render import Renderer
    from clsdf.scene import Scene
    from hostsched.stages.common import local_for, override_local
    from perf import local_sizes

    dev = shared_device("pocl")
    pw = dev.profile.packet
    own = list(dev.profile.local(pw))
    res = local_sizes.run(["pocl"], [(2, 2), tuple(own)], (32, 18), 1)
    rows = res["rows"]
    assert [r["shape"] for r in rows] == [[2, 2], own]
    assert all(r["frame_ms"] > 0 and r["trace_ms"] > 0 for r in rows)
    assert rows[1]["frame_ratio"] == 1.0 and rows[0]["frame_ratio"] > 0
    assert list(local_for(dev.context, pw)) == own
    try:
        assert override_local(dev.context, pw, (8, 2)) == (8, 2)
        sc = Scene.load(local_sizes.REPO / "scenes" / "primitives.toml")
        r = Renderer(sc, device=dev, width=32, height=18)
        assert r.trace.local == (8, 2)
    finally:
        override_local(dev.context, pw, None)
    assert list(local_for(dev.context, pw)) == own


@pytest.mark.parametrize("script", ["trace_bench.py", "scene_b.py"])
def test_the_peers_worker_loads_without_the_repository_on_the_path(script, tmp_path):
    """The Dr.Jit and Mitsuba drivers run these files in the peers' venv, where neither clsdf nor perf is
    importable: a module-level import of either made the worker exit at once and the peer rows vanish."""
    import subprocess
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "perf" / script
    # -I: no PYTHONPATH, no script-directory tricks beyond the file's own folder (perf/, not the repository).
    p = subprocess.run(
        [sys.executable, "-I", str(path), "--help"], cwd=tmp_path, capture_output=True, text=True
    )
    assert p.returncode == 0, p.stderr
    assert "usage" in p.stdout


def test_round_order_gives_every_row_other_successors():
    """perf.round_order: the same permutations in every run, and (unlike a rotation) a row's successor changes
    from round to round, so the row after a peer's spinning process is not always the same one."""
    from perf import round_order

    names = ["pocl/p8", "pocl/p1", "intel/p8", "intel/p1", "drjit"]
    orders = [round_order(names, k) for k in range(21)]
    assert orders == [round_order(names, k) for k in range(21)]
    assert all(sorted(o) == sorted(names) for o in orders)
    after = {o[(o.index("drjit") + 1) % len(o)] for o in orders if o.index("drjit") < len(o) - 1}
    assert len(after) >= 3, after


def test_trace_bench_isa_runs_intel_on_that_code(tmp_path):
    """``--isa avx2`` tells Intel's runtime to emit AVX2 code (``CL_CONFIG_CPU_TARGET_ARCH=core-avx2``, set by
    the benchmark in its own process): the JSON says so per device, the profile's width follows, and the trace
    still agrees with the numpy reference everywhere."""
    import json
    import os
    import subprocess
    import sys

    from hostsched.device import INTEL_ARCH_VAR, intel_library

    if intel_library() is None:
        pytest.skip("Intel's OpenCL CPU runtime is not installed (pip install 'clsdf[intel]')")
    out = tmp_path / "tb.json"
    env = {
        k: v for k, v in os.environ.items() if k not in ("CLSDF_PEERS", INTEL_ARCH_VAR, "OCL_ICD_FILENAMES")
    }
    cmd = [sys.executable, "-m", "perf.trace_bench", "--isa", "avx2", "--device", "intel", "--variants", "p8"]
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    args = [*cmd, "--quick", "--rounds", "1", "--json", str(out)]
    r = subprocess.run(args, cwd=repo, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert res["isa"] == "avx2"
    dev = res["devices"]["intel"]
    assert dev["target_isa"] == ["sse2", "avx", "avx2"] and dev["target_cpu"] == "core-avx2"
    assert dev["native_vector_width_float"] == 8
    a = res["variants"]["p8"]["agreement"]
    assert a["hit_agree"] == 1.0 and a["pix_agree"] == 1.0
