"""Image gates end to end: ``clsdf compare --max-error``, ``clsdf render --check/--update-golden`` and
``clsdf.testing.assert_frame_matches``, on real renders of a tiny scene on the test device.

Each metric's value is worked out here from numpy (not from clsdf.metrics) and the budgets are set at it, just
under it and just over it; the expected exit status follows from which side of the value the budget is.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from clsdf import gate, metrics
from clsdf.cli import main
from clsdf.image import read_image, write_image
from tests.conftest import REPO

TINY = """
[camera]
position = [{x}, 1.0, 5.0]
target = [0.0, 0.0, 0.0]
fov = 40.0
resolution = [{w}, {h}]
[[lights]]
position = [2.0, 4.0, 3.0]
[materials.m]
color = [0.8, 0.7, 0.6]
[[objects]]
material = "m"
shape = {{ sphere = {{ radius = 1.0 }} }}
[[objects]]
material = "m"
position = [0.0, -1.1, 0.0]
shape = {{ box = {{ size = [4.0, 0.2, 4.0] }} }}
"""


def tiny(path, x: float = 0.0, w: int = 32, h: int = 24):
    path.write_text(TINY.format(x=x, w=w, h=h))
    return path


def srgb(c: np.ndarray) -> np.ndarray:
    """The IEC 61966-2-1 encoding to 8 bits and back to [0, 1], as compare sees EXR colour."""
    c = np.clip(c[..., :3].astype(np.float64), 0, 1)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.round(s * 255) / 255


def by_hand(ref: dict, test: dict) -> dict[str, float]:
    """PSNR, relative depth p99, normal angle p99 (same object), ID mismatch and silhouette, from numpy."""
    a, b = srgb(ref["color"]), srgb(test["color"])
    out = {"psnr": 10 * math.log10(1 / np.mean((a - b) ** 2))}
    hr, ht = ref["depth"] >= 0, test["depth"] >= 0
    both = hr & ht
    rel = np.abs(test["depth"][both] - ref["depth"][both]) / ref["depth"][both]
    out["depth_rel_p99"] = float(np.quantile(rel, 0.99))
    out["id_mismatch"] = float(np.mean(ref["id"][both] != test["id"][both]))
    out["silhouette"] = float(np.mean(hr != ht))
    same = both & (ref["id"] == test["id"])
    na, nb = ref["normal"][same], test["normal"][same]
    cosang = np.clip(np.sum(na * nb, -1) / np.linalg.norm(na, axis=-1) / np.linalg.norm(nb, axis=-1), -1, 1)
    out["normal_deg_p99"] = float(np.quantile(np.degrees(np.arccos(cosang)), 0.99))
    return out


def channels(path) -> dict[str, np.ndarray]:
    img, names = read_image(path)
    at = {n: i for i, n in enumerate(names)}
    return {
        "color": img[..., [at["R"], at["G"], at["B"]]],
        "depth": img[..., at["depth"]].astype(np.float64),
        "normal": img[..., [at["normal.X"], at["normal.Y"], at["normal.Z"]]].astype(np.float64),
        "id": np.rint(img[..., at["id"]]).astype(np.int64),
    }


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A golden of the tiny scene and a render from a camera moved 1.5 to the side, both EXR with AOVs."""
    d = tmp_path_factory.mktemp("gates")
    golden, moved = d / "golden.exr", d / "moved.exr"
    assert main(["render", str(tiny(d / "a.toml")), "--check", str(golden), "--update-golden"]) == 0
    assert main(["render", str(tiny(d / "b.toml", x=1.5)), "--check", str(moved), "--update-golden"]) == 0
    return golden, moved


def test_golden_exr_holds_aovs_and_footprint(pair):
    golden, _ = pair
    img, names = read_image(golden)
    assert sorted(names) == sorted(["R", "G", "B", "A", "depth", "normal.X", "normal.Y", "normal.Z", "id"])
    # footprint of a 40-degree vertical field of view over 24 rows, as the camera defines it
    fp = gate.read_images(golden).footprint
    assert fp == pytest.approx(2 * math.tan(math.radians(20)) / 24, rel=1e-3)


@pytest.mark.parametrize("metric", ["psnr", "depth_rel_p99", "normal_deg_p99", "id_mismatch", "silhouette"])
def test_budget_at_under_and_over_the_value(pair, metric, tmp_path, capsys):
    golden, moved = pair
    heat = str(tmp_path / "h.png")
    assert main(["compare", str(golden), str(moved), "--heatmap", heat, "--json"]) == 0
    value = json.loads(capsys.readouterr().out)["metrics"][metric]
    # what compare reports is the metric as numpy gives it here (float32 pixels: agreement to 1e-5)...
    assert value == pytest.approx(by_hand(channels(golden), channels(moved))[metric], rel=1e-5)
    assert value > 0 and math.isfinite(value)
    lower_is_better = metric != "psnr"
    # ...and the budget's side of it decides the exit status
    for budget, ok in (
        (value, True),
        (value * (1 - 1e-6), not lower_is_better),
        (value * (1 + 1e-6), lower_is_better),
    ):
        # repr round-trips the float exactly: the budget at the value is the value
        rc = main(
            ["compare", str(golden), str(moved), "--heatmap", heat, "--max-error", f"{metric}={budget!r}"]
        )
        out = capsys.readouterr().out
        assert rc == (0 if ok else 1), (budget, out)
        verdict = out.strip().splitlines()[-1]
        assert verdict.startswith("ok: 1 budget holds" if ok else "FAIL: ") and metric in verdict
        if not ok:
            assert f"{budget:g}" in verdict  # the line names the metric, its value and its budget


def test_flip_budget_at_under_and_over(pair, tmp_path, capsys):
    golden, moved = pair
    heat = tmp_path / "h.png"
    assert main(["compare", str(golden), str(moved), "--json", "--heatmap", str(heat)]) == 0
    flip = json.loads(capsys.readouterr().out)["metrics"]["flip"]
    assert 0 < flip < 1
    # the heat map is FLIP's per-pixel error; its mean over pixels is the metric (within 8-bit encoding)
    hm, _ = read_image(heat)
    assert hm.shape[:2] == (24, 32)
    for budget, rc in ((flip, 0), (flip * (1 - 1e-6), 1), (flip * (1 + 1e-6), 0)):
        assert (
            main(["compare", str(golden), str(moved), "--heatmap", str(heat), f"--max-error=flip={budget!r}"])
            == rc
        )
    capsys.readouterr()


def test_identical_images_pass_every_budget(pair, tmp_path, capsys):
    golden, _ = pair
    args = ["compare", str(golden), str(golden), "--heatmap", str(tmp_path / "h.png"), "--json"]
    for k in metrics.METRICS:
        if k != "depth_cell_p99":  # no mesh field, no cell
            args += ["--max-error", f"{k}={1000.0 if k == 'psnr' else 0.0}"]
    assert main(args) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and len(rep["budgets"]) == len(metrics.METRICS) - 1
    assert rep["metrics"]["psnr"] == "inf"  # strict JSON: non-finite values as strings


def test_shifted_camera_fails_flip_and_depth(tmp_path, capsys):
    golden = tmp_path / "g.exr"
    assert main(["render", str(tiny(tmp_path / "a.toml")), "--check", str(golden), "--update-golden"]) == 0
    capsys.readouterr()
    budgets = ["--max-error", "flip=0.02", "--max-error", "depth_px_p99=1", "--max-error", "id_mismatch=0.5"]
    # the same scene passes (the same kernels on the same device reproduce the golden)...
    assert main(["render", str(tiny(tmp_path / "a.toml")), "--check", str(golden), *budgets]) == 0
    assert "ok: 3 budgets hold" in capsys.readouterr().out
    assert not (tmp_path / "g_actual.exr").exists()
    # ...a camera moved 1.5 units to the side does not: flip and depth fail, the ID budget holds (0.5 units
    # gave depth p99 0.80 px and no ID change once hits were refined: too close to the budgets to test them)
    assert (
        main(["render", str(tiny(tmp_path / "b.toml", x=1.5)), "--check", str(golden), *budgets, "--json"])
        == 1
    )
    rep = json.loads(capsys.readouterr().out)
    assert rep["failed"] == ["flip", "depth_px_p99"]
    # artifacts for CI, beside the golden: the render (a complete golden-format file) and the heat map
    assert channels(rep["actual"])["depth"].shape == (24, 32)
    assert read_image(rep["heatmap"])[0].shape == (24, 32, 3)
    # or in --artifacts DIR, made when there is something to leave there
    ci = tmp_path / "ci" / "out"
    argv = ["render", str(tmp_path / "b.toml"), "--check", str(golden), *budgets, "--artifacts", str(ci)]
    assert main(argv) == 1
    assert "FAIL: flip = " in capsys.readouterr().out
    assert sorted(p.name for p in ci.iterdir()) == ["g_actual.exr", "g_err.png"]


def test_check_user_mistakes(tmp_path, capsys):
    sc = str(tiny(tmp_path / "a.toml"))
    g = str(tmp_path / "g.exr")
    cases = [
        (["render", sc, "--check", g, "--max-error", "flip=1"], "no such golden image"),
        (["render", sc, "--max-error", "flip=1"], "only with --check"),
        (["render", sc, "--check", str(tmp_path / "g.bmp"), "--update-golden"], "expected one of"),
    ]
    for argv, text in cases:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and text in err, err
    assert main(["render", sc, "--check", g, "--update-golden"]) == 0
    capsys.readouterr()
    assert main(["render", sc, "--check", g]) == 2
    assert "at least one budget" in capsys.readouterr().err
    assert main(["render", sc, "--check", g, "--max-error", "flap=1"]) == 2
    assert "unknown metric" in capsys.readouterr().err
    png = tmp_path / "g.png"
    write_image(png, np.zeros((24, 32, 3), np.float32))
    assert main(["render", sc, "--check", str(png), "--max-error", "normal_deg_p99=1"]) == 2
    assert "not measured for these images" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.toml", "g.exr", "g.png"]  # nothing written


def _hidden_tmp(d) -> list[str]:
    return [n for n in os.listdir(d) if n.startswith(".g.") and ".tmp" in n]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_update_golden_killed_mid_write_leaves_the_old_golden(tmp_path, sig):
    """Killed while the new golden is being written, the golden is the old file, whole; SIGTERM also removes
    the temporary file (SIGKILL cannot be caught: a hidden ``.g.*.tmp.exr`` may stay, never the golden)."""
    sc = tiny(tmp_path / "a.toml", w=1280, h=960)  # a large EXR: tens of ms of writing to land the signal in
    golden = tmp_path / "g.exr"
    write_image(golden, np.full((8, 8, 3), 0.5, np.float32))
    old = golden.read_bytes()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "clsdf.cli", "render", str(sc), "--check", str(golden), "--update-golden"]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seen = False
    t0 = time.monotonic()
    while p.poll() is None and time.monotonic() - t0 < 120:
        if _hidden_tmp(tmp_path):  # the writer has started: the temporary file exists
            seen = True
            p.send_signal(sig)
            break
        time.sleep(0.001)  # the write takes tens of ms; no need to spin a core through the render
    p.wait(timeout=60)
    assert seen, "the update finished before the temporary file was seen; the test could not land its signal"
    assert p.returncode != 0
    # The golden is never partial: the old file (the signal landed before the rename, the usual case) or,
    # had it come between the rename and the exit, the complete new one.
    if golden.read_bytes() != old:
        assert read_image(golden)[0].shape == (960, 1280, 9)
    if sig == signal.SIGTERM:
        assert _hidden_tmp(tmp_path) == []
