"""clsdf.testing.assert_frame_matches on real renders: update, pass, fail with named metrics and artifacts."""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.image import read_image
from clsdf.render import Renderer
from clsdf.testing import assert_frame_matches
from tests.util import scene

AOVS = ("color", "depth", "normal", "id")


def render(device, x: float = 0.0):
    sc = scene(
        [
            {"shape": {"sphere": {"radius": 1.0}}},
            {"shape": {"box": {"size": [4.0, 0.2, 4.0]}}, "position": [0.0, -1.1, 0.0]},
        ],
        camera={"position": [x, 1.0, 5.0]},
        lights=[{"position": [2.0, 4.0, 3.0]}],
    )
    r = Renderer(sc, device=device)
    return r.render(AOVS), r.camera().footprint


def test_update_then_match_then_fail(device, tmp_path, monkeypatch):
    monkeypatch.delenv("CLSDF_ARTIFACTS", raising=False)
    golden = tmp_path / "g" / "tiny.exr"
    frame, fp = render(device)
    with pytest.raises(AssertionError, match="missing; write it with update=True"):
        assert_frame_matches(frame, golden, flip=0.01)
    assert assert_frame_matches(frame, golden, footprint=fp, update=True) == {}
    assert sorted(p.name for p in golden.parent.iterdir()) == ["tiny.exr"]
    # the same frame: every error zero, PSNR infinite; the footprint comes from the golden's header
    m = assert_frame_matches(frame, golden, flip=0.0, depth_px_p99=0.0, normal_deg_p99=0.0, psnr=1000.0)
    assert m["flip"] == 0.0 and m["depth_px_p99"] == 0.0 and m["psnr"] == float("inf")
    assert not (golden.parent / "tiny_actual.exr").exists()
    # a camera moved 1.5 units: the message names both failed metrics with value and budget
    moved, _ = render(device, x=1.5)
    with pytest.raises(AssertionError) as exc:
        assert_frame_matches(moved, golden, flip=0.02, depth_px_p99=1.0, id_mismatch=0.5, hint="regen: X")
    msg = str(exc.value)
    assert "FAIL: flip = " in msg and "> 0.02" in msg and "depth_px_p99 = " in msg and "> 1" in msg
    assert "id_mismatch" not in msg and msg.endswith("; regen: X")
    # artifacts beside the golden: the render (the golden's format, readable and whole) and the heat map
    img, names = read_image(golden.parent / "tiny_actual.exr")
    assert img.shape == (24, 32, 9) and "depth" in names
    heat, _ = read_image(golden.parent / "tiny_err.png")
    assert heat.shape == (24, 32, 3) and heat.max() > 0


def test_artifacts_elsewhere_and_env_update(device, tmp_path, monkeypatch):
    golden = tmp_path / "tiny.png"
    frame, _ = render(device)
    monkeypatch.setenv("CLSDF_UPDATE_GOLDEN", "1")
    assert_frame_matches(frame, golden, psnr=40.0)  # updates: nothing checked
    monkeypatch.delenv("CLSDF_UPDATE_GOLDEN")
    art = tmp_path / "artifacts"
    monkeypatch.setenv("CLSDF_ARTIFACTS", str(art))
    assert_frame_matches(frame, golden, psnr=1000.0)
    moved, _ = render(device, x=1.5)
    with pytest.raises(AssertionError, match="psnr = .* < 40"):
        assert_frame_matches(moved, golden, psnr=40.0)
    assert sorted(p.name for p in art.iterdir()) == ["tiny_actual.png", "tiny_err.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["artifacts", "tiny.png"]


def test_mistakes_are_value_errors(device, tmp_path):
    frame, _ = render(device)
    golden = tmp_path / "tiny.png"
    assert_frame_matches(frame, golden, update=True)
    with pytest.raises(ValueError, match="unknown metric flap"):
        assert_frame_matches(frame, golden, flap=1.0)
    with pytest.raises(ValueError, match="at least one budget"):
        assert_frame_matches(frame, golden)
    with pytest.raises(ValueError, match="normal_deg_p99: not measured"):  # a PNG holds colour only
        assert_frame_matches(frame, golden, normal_deg_p99=1.0)
    # a frame of another size fails as such, with the render left for inspection
    small = Renderer(
        scene([{"shape": {"sphere": {"radius": 1.0}}}], camera={"resolution": [16, 12]}), device=device
    )
    with pytest.raises(AssertionError, match="is 32x24, the frame 16x12"):
        assert_frame_matches(small.render(("color",)), golden, psnr=30.0, artifacts=tmp_path)
    assert np.asarray(read_image(tmp_path / "tiny_actual.png")[0]).shape == (12, 16, 3)
