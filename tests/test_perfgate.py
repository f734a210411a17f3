"""The performance gate: the bootstrap statistic of clsdf/perfgate.py, ``clsdf profile --json/--baseline`` and
``--ab`` on the real device.

The scene looks along a wide floor at a grazing angle, where sphere tracing takes many steps: with
``trace.max_steps=4000 trace.hit_epsilon=0.002`` the trace stage costs 1.7-2.3x the defaults' (measured
interleaved, 10 frames, PoCL on the 2-core host, at two states of kernels/trace.cl), beyond the gate's
1.10, while the other stages do not change.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from clsdf import perfgate
from clsdf.cli import main
from clsdf.render import Renderer
from clsdf.scene import Scene
from tests.conftest import REPO

GRAZING = """
[camera]
position = [0.0, -0.7, 6.0]
target = [0.0, -0.5, 0.0]
fov = 40.0
resolution = [128, 96]
[[lights]]
position = [2.0, 4.0, 3.0]
[materials.m]
color = [0.8, 0.7, 0.6]
[[objects]]
material = "m"
shape = { sphere = { radius = 1.0 } }
[[objects]]
material = "m"
position = [0.0, -1.1, 0.0]
shape = { box = { size = [40.0, 0.2, 40.0] } }
"""
SLOW = ["--set", "trace.max_steps=4000", "--set", "trace.hit_epsilon=0.002"]


@pytest.fixture
def grazing(tmp_path):
    p = tmp_path / "grazing.toml"
    p.write_text(GRAZING)
    return p


def test_ratio_interval_exact_cases():
    b = np.array([1.0, 2.0, 3.0, 4.0, 100.0])
    r, lo, hi = perfgate.ratio_interval(b, 2 * b, paired=True)
    assert (r, lo, hi) == (2.0, 2.0, 2.0)  # every pair's ratio is 2
    r, lo, hi = perfgate.ratio_interval(b, 2 * b)
    assert r == pytest.approx(np.median(2 * b) / np.median(b)) == pytest.approx(2.0)
    assert lo < 2.0 < hi  # resampled medians of each run vary on their own
    r, lo, hi = perfgate.ratio_interval(np.full(7, 3.0), np.full(9, 3.3))
    assert (r, lo, hi) == pytest.approx((1.1, 1.1, 1.1))


def test_a_slower_stage_must_cost_the_frame_its_share():
    """perfgate.MIN_SHARE: a stage twice as slow, every frame, is flagged only when it grew by at least 1 % of
    the base frame's median; the frame row and a large stage are judged as before."""
    frames = 20
    base = [{"trace": 10.0, "readback": 0.02} for _ in range(frames)]
    tiny = [{"trace": 10.0, "readback": 0.04} for _ in range(frames)]  # +0.02 ms: 0.2 % of the frame
    rows = {r.stage: r for r in perfgate.compare(base, tiny, 1.10, paired=True)}
    assert rows["readback"].lo == pytest.approx(2.0) and not rows["readback"].slower
    assert not rows["frame"].slower and not rows["trace"].slower
    big = [{"trace": 10.0, "readback": 0.2} for _ in range(frames)]  # +0.18 ms: 1.8 %
    rows = {r.stage: r for r in perfgate.compare(base, big, 1.10, paired=True)}
    assert rows["readback"].slower and not rows["frame"].slower
    slow = [{"trace": 12.0, "readback": 0.02} for _ in range(frames)]
    rows = {r.stage: r for r in perfgate.compare(base, slow, 1.10)}
    assert rows["trace"].slower and rows["frame"].slower and not rows["readback"].slower
    assert perfgate.is_slower(1.2, 1.0, 1.25, 20.0, 1.10)  # +0.25 ms of a 20 ms frame
    assert not perfgate.is_slower(1.2, 1.0, 1.15, 20.0, 1.10)


def test_interval_false_alarm_rate_on_synthetic_runs():
    """Two runs drawn from one skewed distribution: the interval lies wholly above 1 in about 2.5 % of trials
    (the upper tail of a 95 % interval), and a true 1.3x slowdown is seen beyond 1.10 in most."""
    rng = np.random.default_rng(7)
    trials = 400
    above = sum(
        perfgate.ratio_interval(rng.lognormal(0, 0.3, 20), rng.lognormal(0, 0.3, 20), resamples=1000)[1] > 1.0
        for _ in range(trials)
    )
    assert above / trials < 0.05
    seen = sum(
        perfgate.ratio_interval(rng.lognormal(0, 0.1, 20), 1.3 * rng.lognormal(0, 0.1, 20), resamples=1000)[1]
        > 1.10
        for _ in range(100)
    )
    assert seen >= 90


def test_profile_records_frames(grazing, tmp_path, capsys):
    base = tmp_path / "base.json"
    assert main(["profile", str(grazing), "--frames", "5", "--json", str(base)]) == 0
    assert f"wrote {base}" in capsys.readouterr().out
    rec = json.loads(base.read_text())
    assert rec["format"] == perfgate.FORMAT and len(rec["frame_ms"]) == 5
    assert all(f["trace"] > 0 for f in rec["frame_ms"])
    # the stage medians are the medians of the recorded frames
    med = perfgate.medians(rec["frame_ms"])
    assert rec["stages"]["trace"]["median_ms"] == pytest.approx(med["trace"])


def test_same_build_interleaved_rarely_alarms(grazing, device):
    """Two renderers of one build timed as ``--ab`` times them: at most one false alarm in ten trials (the
    rate measured by perf/gate_noise.py on this shared machine: 1 in 80; inside the suite, 4 in 60 before the
    gate's 1 %-of-the-frame floor, nearly all on the tiny readback, AO and shade stages, and 1 in 120 with it:
    perf/README.md, gate_noise)."""
    a, b = (Renderer(Scene.load(grazing), device=device) for _ in range(2))
    for r in (a, b):
        r.render(("color",))
    alarms = []
    for _ in range(10):
        fa, fb = perfgate.interleave(
            lambda: a.render(("color",)).timings, lambda: b.render(("color",)).timings, 20
        )
        rows = perfgate.compare(fa, fb, 1.10, paired=True)
        assert {r.stage for r in rows} >= {"trace", "shade", "frame"}
        alarms += [[r.stage for r in rows if r.slower]] if any(r.slower for r in rows) else []
    assert len(alarms) <= 1, alarms


def test_baseline_gate(grazing, tmp_path, capsys):
    base = tmp_path / "base.json"
    assert main(["profile", str(grazing), "--frames", "20", "--json", str(base)]) == 0
    capsys.readouterr()
    rec = json.loads(base.read_text())
    # a record against itself: every ratio exactly 1, nothing slower
    rows = perfgate.compare(rec["frame_ms"], rec["frame_ms"], 1.10)
    assert all(r.ratio == 1.0 and not r.slower for r in rows) and rows[-1].stage == "frame"
    # a later run of the same build: the verdict and the exit status agree (whether the load between the two
    # runs moved it is this machine's business: 11 of 60 such pairs alarmed at load 7-9, hence --ab)
    rc = main(["profile", str(grazing), "--frames", "20", "--baseline", str(base), "--json"])
    gate = json.loads(capsys.readouterr().out)["gate"]
    assert rc == (1 if gate["slower"] else 0) and gate["statistic"].startswith("ratio of medians")
    # slowed on purpose, the trace stage is named; a run can miss it when the load fell between the two runs
    # (15 of 20 caught at a 1.4x trace slowdown; this one is 1.7-2.3x), so up to three tries, each with a
    # fresh baseline
    for _ in range(3):
        assert main(["profile", str(grazing), "--frames", "20", "--json", str(base)]) == 0
        rc = main(["profile", str(grazing), "--frames", "20", "--baseline", str(base), *SLOW])
        verdict = capsys.readouterr().out.strip().splitlines()[-1]
        if rc == 1 and re.search(r"\btrace \d+\.\d+x \[", verdict):
            break
    else:
        pytest.fail(f"three slowed runs passed the gate; the last said: {verdict}")


def test_baseline_mistakes(grazing, tmp_path, capsys):
    base = tmp_path / "base.json"
    assert main(["profile", str(grazing), "--frames", "2", "--json", str(base)]) == 0
    bad = tmp_path / "bad.json"
    bad.write_text('{"frames": 3}')
    notjson = tmp_path / "x.json"
    notjson.write_text("{")
    capsys.readouterr()
    cases = [
        (["--baseline", str(tmp_path / "none.json")], "no such file"),
        (["--baseline", str(bad)], "not a clsdf profile record"),
        (["--baseline", str(notjson)], "not JSON"),
        (["--baseline", str(base), "--width", "64"], "recorded with width 128, this run has 64"),
        (["--baseline", str(base), "--max-slowdown", "0.9"], "at least 1"),
        (["--max-slowdown", "1.2"], "only with --baseline"),
        (["--json", str(tmp_path / "p.txt")], "expected a .json file name"),
        (["--ab", str(tmp_path)], "not a clsdf checkout"),
    ]
    for extra, text in cases:
        assert main(["profile", str(grazing), "--frames", "2", *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and text in err, (extra, err)


def _checkout(dest, slow: bool = False):
    """A copy of this working tree's code (what --ab runs), optionally with slow trace defaults."""
    for d in ("clsdf", "hostsched", "kernels"):
        shutil.copytree(REPO / d, dest / d, ignore=shutil.ignore_patterns("__pycache__"))
    if slow:
        s = dest / "clsdf" / "settings.py"
        text, n1 = re.subn(r'("trace\.max_steps": Knob\(int, )250,', r"\g<1>4000,", s.read_text())
        text, n2 = re.subn(r'("trace\.hit_epsilon": Knob\(float, )0\.5,', r"\g<1>0.002,", text)
        assert n1 == n2 == 1, "the trace defaults moved in clsdf/settings.py; update this test's pattern"
        s.write_text(text)
    return dest


def test_ab_interleaves_two_checkouts(grazing, tmp_path):
    a = _checkout(tmp_path / "a")
    b = _checkout(tmp_path / "b", slow=True)
    out = tmp_path / "ab.json"

    def ab(runner, other, *extra):
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        cmd = [
            sys.executable,
            "-m",
            "clsdf.cli",
            "profile",
            str(grazing),
            "--frames",
            "12",
            "--ab",
            str(other),
        ]
        return subprocess.run(
            [*cmd, *extra], cwd=runner, env=env, capture_output=True, text=True, timeout=600
        )

    # B (the checkout run from) with 16x the steps and 1/250 of the hit epsilon: the trace stage fails
    p = ab(b, a, "--json", str(out))
    assert p.returncode == 1, p.stdout + p.stderr
    assert re.search(r"^FAIL: .*\btrace \d", p.stdout, re.M), p.stdout
    rep = json.loads(out.read_text())
    assert rep["a"]["clsdf"].startswith(str(a)) and rep["b"]["clsdf"].startswith(str(b))
    assert len(rep["a"]["frame_ms"]) == len(rep["b"]["frame_ms"]) == 12
    assert "trace" in rep["gate"]["slower"]
    # the other way round B is faster: its trace passes (a ratio below 1 is never a failure). The small
    # stages are not asserted: in one cold CI run the fast build's readback read 11.3x and light_cull 1.6x
    # the slow build's (a copy of 48 KiB timed after a 16x shorter trace), which the gate then flagged.
    p = ab(a, b, "--json", str(out))
    assert p.returncode in (0, 1), p.stdout + p.stderr
    rep = json.loads(out.read_text())
    assert "trace" not in rep["gate"]["slower"], p.stdout
    trace = next(ln for ln in p.stdout.splitlines() if ln.startswith("trace "))
    assert float(trace.split()[3]) < 1.0 and not math.isnan(float(trace.split()[3]))
