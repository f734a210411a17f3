"""Each preset's error stays within its documented bound (``clsdf.settings.PRESET_BOUNDS``) on a scene the
presets were not tuned on, and ``fast`` does less work than ``reference``.

The bounds were measured by ``perf.tradeoff`` on the room and the ten-mesh family (see settings.py); this
scene shares neither their layout, camera nor their hall: a teapot and a mannequin (mesh fields), a
torus, a sphere and a rounded box over a ground slab, lit from the side, at 96x54. Errors are measured as
the study measures them: against the exact G-buffer (ray-mesh intersection and float64 sphere tracing) and
the ``reference`` preset's image (float mesh fields at twice the resolution).
"""

from __future__ import annotations

import numpy as np
import pytest

from clsdf import measure
from clsdf.scenegen import mesh_object
from clsdf.settings import PRESET_BOUNDS, PRESETS, Settings
from perf.tradeoff import id_wrong
from tests.util import scene

W, H = 96, 54


def _scene():
    teapot = mesh_object("teapot", (-1.6, 0.0, 0.4), yaw=140.0, resolution=40, name="teapot")
    mannequin = mesh_object("mannequin", (1.9, 0.0, -1.2), yaw=-25.0, resolution=48, name="mannequin")
    for o, m in ((teapot, "gold"), (mannequin, "red")):
        o["material"] = m
    # Nothing rests flush on anything (the ground's top is y = 0, the analytic shapes float above it), so
    # the exact ID is unambiguous at every hit and id_mismatch needs no tie handling.
    objects = [
        {"name": "ground", "material": "grey", "position": [0.0, -0.3, 0.0],
         "shape": {"box": {"size": [14.0, 0.6, 10.0]}}},
        {"name": "ring", "material": "teal", "position": [0.2, 1.3, -3.0], "rotation": [70.0, 15.0, 0.0],
         "shape": {"torus": {"major": 1.1, "minor": 0.3}}},
        {"name": "ball", "material": "white", "position": [0.3, 0.75, 1.6],
         "shape": {"sphere": {"radius": 0.7}}},
        {"name": "block", "material": "grey", "position": [-3.6, 0.9, -2.2], "rotation": [0.0, 30.0, 0.0],
         "shape": {"round_box": {"size": [1.4, 1.6, 1.4], "radius": 0.15}}},
        teapot,
        mannequin,
    ]  # fmt: skip
    materials = {
        "grey": {"color": [0.55, 0.55, 0.52], "specular": 16.0},
        "white": {"color": [0.9, 0.9, 0.88], "specular": 64.0, "specular_strength": 0.4},
        "gold": {"color": [0.95, 0.72, 0.3], "specular": 96.0, "specular_strength": 0.8},
        "red": {"color": [0.75, 0.12, 0.1], "specular": 24.0},
        "teal": {"color": [0.1, 0.55, 0.55], "specular": 24.0},
    }
    return scene(
        objects,
        camera={"position": [5.5, 3.2, 7.5], "target": [0.0, 0.8, -0.5], "fov": 50.0, "resolution": [W, H]},
        lights=[{"position": [-5.0, 6.0, 4.0], "intensity": 1.2}],
        materials=materials,
    )


@pytest.fixture(scope="module")
def measured(device):
    """Every preset measured against one set of references: {preset: metrics dict}."""
    from clsdf.render import Renderer

    sc = _scene()
    base = Settings.build(scene_settings=sc.settings)
    refs = measure.references(sc, base, W, H, device)
    out = {}
    for p in PRESETS:
        s = Settings.build(preset=p, scene_settings=sc.settings)
        m = measure.measure(sc, s, W, H, refs, device, frames=1)
        r = Renderer(sc, device=device, settings=s, width=W, height=H)
        f = r.render(("depth", "id", "steps"))
        m["id_wrong"] = id_wrong(f.aovs["id"], f.aovs["depth"], refs, sc, r)
        m["steps_total"] = int(np.asarray(f.aovs["steps"], np.int64).sum())
        out[p] = m
    return out


def test_scene_is_not_trivial(measured):
    # The scene must exercise what the bounds are about: most pixels hit, several objects, mesh fields.
    m = measured["reference"]
    assert m["ref_hits"] > 0.4 * W * H
    assert m["hits"] == pytest.approx(m["ref_hits"], rel=0.02)
    assert m["depth_px_p99"] < 1.0  # the reference preset is close to the exact G-buffer


@pytest.mark.parametrize("preset", list(PRESETS))
def test_preset_within_its_bounds(measured, preset):
    m, bounds = measured[preset], PRESET_BOUNDS[preset]
    assert bounds, f"{preset}: no documented bounds"
    over = {k: (m[k], v) for k, v in bounds.items() if not measure.within(m, {k: v})}
    assert not over, f"{preset}: measured (value, bound) outside the documented bounds: {over}"


def test_id_mismatch_has_no_ties_here(measured):
    # Bounds on IDs come from the tie-aware count; on this scene (no coincident surfaces) the plain count
    # must agree with it, or the scene is not the tie-free one this test claims.
    for p, m in measured.items():
        assert m["id_mismatch"] == pytest.approx(m["id_wrong"], abs=0.01), p


def test_fast_does_less_work(measured):
    # Work, not wall time: primary-ray steps summed over the frame (the steps AOV).
    fast, bal, ref = (measured[p]["steps_total"] for p in ("fast", "balanced", "reference"))
    assert fast < ref
    assert fast <= bal <= ref
