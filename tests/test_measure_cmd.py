"""clsdf compare, profile, tune and render --compare-reference end to end on a tiny scene."""

from __future__ import annotations

import json

import numpy as np
import pytest

from clsdf import measure, measure_cmd, metrics
from clsdf.cli import main
from clsdf.image import read_image, write_image
from tests.util import scene

TINY = """
[camera]
position = [0.0, 1.0, 5.0]
target = [0.0, 0.0, 0.0]
fov = 40.0
resolution = [32, 24]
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
shape = { box = { size = [4.0, 0.2, 4.0] } }
"""


@pytest.fixture
def tiny(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


def test_compare_images(tmp_path, capsys):
    rng = np.random.default_rng(3)
    a = rng.random((12, 16, 3)).astype(np.float32)
    b = a.copy()
    b[:4, :4] = 0.0
    write_image(tmp_path / "a.exr", a, {"depth": np.ones((12, 16)), "id": np.zeros((12, 16))})
    write_image(tmp_path / "b.exr", b, {"depth": np.full((12, 16), 1.5), "id": np.zeros((12, 16))})
    assert main(["compare", str(tmp_path / "a.exr"), str(tmp_path / "b.exr"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["ok"] and rep["budgets"] == [] and rep["heatmap"] == str(tmp_path / "b_err.png")
    m = rep["metrics"]
    sa, sb = (measure.srgb(x) for x in (a, b))
    assert m["psnr"] == pytest.approx(metrics.psnr(sb, sa), rel=1e-6)
    assert 0 < m["flip"] < 1
    assert m["depth_rel_median"] == pytest.approx(0.5) and m["id_mismatch"] == 0.0
    heat, _ = read_image(tmp_path / "b_err.png")
    assert heat.shape == (12, 16, 3)
    # The error is where the images differ: the changed corner is brighter than the rest.
    assert heat[:4, :4].mean() > heat[6:, 8:].mean()


def test_compare_size_mismatch_is_a_user_error(tmp_path, capsys):
    write_image(tmp_path / "a.png", np.zeros((4, 4, 3), np.float32))
    write_image(tmp_path / "b.png", np.zeros((4, 5, 3), np.float32))
    assert main(["compare", str(tmp_path / "a.png"), str(tmp_path / "b.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "expected images of one size" in err
    assert not (tmp_path / "b_err.png").exists()


def test_render_compare_reference(tiny, tmp_path, capsys):
    out = tmp_path / "o.png"
    assert main(["render", str(tiny), "-o", str(out), "--compare-reference"]) == 0
    text = capsys.readouterr().out
    assert out.exists() and "depth_px_p99" in text and "flip" in text


def test_profile_and_trace(tiny, tmp_path, capsys):
    trace = tmp_path / "t.json"
    assert main(["profile", str(tiny), "--frames", "2", "--trace", str(trace), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert "trace" in res["stages"] and res["stages"]["trace"]["median_ms"] > 0
    assert res["field_samples_per_pixel_estimate"] == pytest.approx(2 * res["steps_per_pixel"])
    assert res["buffers"]["depth"] == 32 * 24 * 4
    ev = json.loads(trace.read_text())["traceEvents"]
    # timed frames only: one trace kernel each (the stage also holds the start pass, trace_start)
    assert sum(1 for e in ev if e.get("ph") == "X" and e["cat"] == "trace" and e["name"] == "trace") == 2
    assert main(["profile", str(tiny), "--trace", str(tmp_path / "no" / "t.json")]) == 2


def test_tune_stays_within_budget(device):
    sc = scene(
        [
            {"shape": {"sphere": {"radius": 1.0}}},
            {"shape": {"box": {"size": [4.0, 0.2, 4.0]}}, "position": [0.0, -1.1, 0.0]},
        ],
        camera={"resolution": [24, 16], "position": [0.0, 1.0, 5.0]},
    )
    budget = {"depth_px_p99": 4.0, "silhouette": 0.05}
    cur, best, hist = measure_cmd.tune(sc, budget, None, None, device, evals=6, frames=1, log=lambda s: None)
    assert measure.within(best, budget)
    assert best["ms"] <= min(h["ms"] for h in hist if h["settings"] == {} or h["settings"] == cur)
    assert len(hist) <= 6
    # What tune reports is reproducible: measuring its settings again meets the budget.
    from clsdf.settings import Settings

    refs = measure.references(sc, Settings(), None, None, device)
    again = measure.measure(sc, Settings(cur), None, None, refs, device, frames=1)
    assert measure.within(again, budget)


def test_tune_bad_budget(tiny, capsys):
    assert main(["tune", str(tiny), "--max-error", "depth=1"]) == 2
    assert "expected one of" in capsys.readouterr().err
