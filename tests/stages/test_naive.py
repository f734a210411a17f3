"""naive: the single-kernel frame against the deferred stages, which run the same math.

Measured on the room at 96x54 (PoCL, packet 16 and 1 alike): with the effects at full resolution
(shadow.divisor = ao.divisor = 1) the G-buffers are bitwise identical and colours differ by at most 1.0e-3
(mean 6e-5, PSNR 76.6 dB): the deferred factors are stored in 8 bits, naive's stay float. With the default
divisors (shadow 1/2, AO 1/4, bilateral upsampling) the difference is undersampling: PSNR 27.3 dB, max 0.62
at silhouettes. Tests assert PSNR >= 60 dB and max <= 4e-3 at divisor 1, and >= 20 dB at the defaults.
"""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import SPEC, Settings
from tests.conftest import REPO
from tests.stages.test_tile_cull import random_scene

GBUF = ("depth", "normal", "id", "steps")
HAS_EFFECTS = "shadow.divisor" in SPEC


def _known(settings: dict) -> dict:
    """Only the settings this tree has (the effects' keys come with the deferred effects)."""
    return {k: v for k, v in settings.items() if k in SPEC}


def _pair(sc, dev, width=None, height=None, **settings):
    out = {}
    for lvl in ("naive", "deferred"):
        s = Settings.build(overrides={**_known(settings), "accel.level": lvl})
        r = Renderer(sc, device=dev, settings=s, width=width, height=height)
        out[lvl] = r.render(("color", *GBUF))
    return out["naive"], out["deferred"]


def _psnr(a, b) -> float:
    mse = float(np.mean((np.clip(a[..., :3], 0, 1) - np.clip(b[..., :3], 0, 1)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def test_naive_equals_trace_and_shade_without_effects(dev):
    """Same march, same shading: bitwise G-buffers, colours within float reassociation."""
    sc = random_scene(4, 10, 29, 19, lights=[{"position": [2.0, 5.0, 4.0]}])
    a, b = _pair(sc, dev, **{"shadow.enabled": 0, "ao.enabled": 0})
    for k in GBUF:
        assert np.array_equal(a.raw[k], b.raw[k]), k
    assert np.max(np.abs(a.color - b.color)) <= 1e-5
    assert np.any(a.aovs["depth"] > 0) and np.any(a.aovs["depth"] < 0)  # hits and sky


@pytest.mark.skipif(not HAS_EFFECTS, reason="the deferred effects (issue 4) are not in this tree")
def test_naive_matches_deferred_at_divisor_1(dev):
    sc = Scene.load(REPO / "scenes" / "room.toml")
    a, b = _pair(sc, dev, 48, 27, **{"shadow.divisor": 1, "ao.divisor": 1})
    for k in GBUF:
        assert np.array_equal(a.raw[k], b.raw[k]), k
    d = np.abs(a.color - b.color)
    assert d.max() <= 4e-3 and _psnr(a.color, b.color) >= 60.0, (d.max(), _psnr(a.color, b.color))
    assert np.ptp(a.color[..., :3]) > 0.1  # a lit, shaded frame


@pytest.mark.skipif(not HAS_EFFECTS, reason="the deferred effects (issue 4) are not in this tree")
def test_naive_vs_deferred_default_divisors(device):
    """The difference is undersampling only (shadow 1/2, AO 1/4, upsampled): measured, not zero."""
    sc = Scene.load(REPO / "scenes" / "room.toml")
    a, b = _pair(sc, device, 48, 27)
    for k in GBUF:
        assert np.array_equal(a.raw[k], b.raw[k]), k
    p = _psnr(a.color, b.color)
    assert 20.0 <= p < 60.0, p


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet", [1, 16])
def test_oclgrind_clean(capfd, packet):
    """The naive kernel on a tiny frame of the room (every effect it has): invalid accesses and races."""
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    dev = oclgrind_device(packet)
    sc = Scene.load(REPO / "scenes" / "room.toml")
    r = Renderer(
        sc, device=dev, settings=Settings.build(overrides={"accel.level": "naive"}), width=5, height=3
    )
    f = r.render(("color", *GBUF))
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.all(np.isfinite(f.color)) and np.all(f.aovs["depth"] > 0)


@pytest.mark.parametrize("level", ["naive", "perbox", "culled"])
def test_each_level_builds_only_its_kernels(device, level):
    """naive.cl does everything itself: no trace.cl, no effect programs; perbox traces with trace_box.cl:
    no trace.cl; the deferred levels build trace.cl and their effects."""
    sc = Scene.load(REPO / "scenes" / "room.toml")
    r = Renderer(
        sc, device=device, settings=Settings.build(overrides={"accel.level": level}), width=16, height=9
    )
    assert (r.trace is None) == (level in ("naive", "perbox"))
    assert (r.effects.stages() == []) == (level == "naive")
    assert (r.effects.shadow is None) == (level == "naive")
    f = r.render(("color", "depth"))
    assert np.isfinite(f.color).all() and (f.aovs["depth"] > 0).any()
