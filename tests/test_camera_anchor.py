"""Moves are kernel arguments, not new code: the camera (kernels/include/scene_eval.h, Renderer.reanchor_limit)
and analytic objects after their first move (their pose in the table of codegen.dynamic_table).

The generated literals and the mesh instances are relative to an anchor; the kernels add the camera's offset
from it (``scene_eye``) in float32. A renderer whose camera has moved must give the frame a renderer built at
the new camera gives (anchored there), to float rounding: IDs equal, hit masks equal, depth within
``RTOL`` (measured: at most 1.2e-7 relative), colour within ``COLOR_ATOL`` (8-bit factors can round one
step apart). And it must do so without building anything.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from clsdf.render import Renderer
from clsdf.settings import Settings
from perf.extremes import translated
from tests.util import MARCH_ONLY, scene

RTOL = 2e-6
COLOR_ATOL = 2.0 / 255.0
W, H = 40, 24


TETRA = Path(__file__).parent / "data" / "scenes" / "assets" / "tetra.obj"


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))


def _scene(offset: float = 0.0, **settings):
    """Analytic objects, a floor plane and a mesh instance (its field baked once per test)."""
    sc = scene(
        [
            {"shape": {"sphere": {"radius": 0.6}}, "position": [-0.7, 0.0, 0.0]},
            {
                "shape": {"box": {"size": [0.7, 0.7, 0.7]}},
                "position": [0.8, 0.1, -0.3],
                "rotation": [0, 30, 0],
            },
            {"shape": {"torus": {"major": 0.5, "minor": 0.15}}, "position": [0.0, -0.5, 0.6]},
            {"shape": {"plane": {"normal": [0, 1, 0], "offset": 0.0}}, "position": [0.0, -0.9, 0.0]},
            {"mesh": str(TETRA), "position": [0.2, 0.7, -0.6], "scale": 0.8, "field": {"resolution": 16}},
        ],
        camera={"position": [0.2, 0.6, 5.0], "target": [0.0, 0.0, 0.0], "resolution": [W, H]},
        lights=[{"position": [3.0, 4.0, 4.0], "intensity": 1.0}],
        settings=settings or None,
    )
    return translated(sc, offset) if offset else sc


def _fresh(sc, device, settings):
    return Renderer(sc, device=device, settings=settings)


def _equal(moved, fresh, color: bool = True) -> None:
    a, b = moved.aovs, fresh.aovs
    assert np.array_equal(a["id"], b["id"])
    hit = np.isfinite(b["depth"]) & (b["depth"] >= 0)
    assert np.array_equal(np.isfinite(a["depth"]) & (a["depth"] >= 0), hit)
    assert hit.any()
    np.testing.assert_allclose(a["depth"][hit], b["depth"][hit], rtol=RTOL)
    if color:
        np.testing.assert_allclose(moved.color, fresh.color, atol=COLOR_ATOL)


@pytest.mark.parametrize("level", ["deferred", "culled", "world", "perbox", "naive"])
def test_camera_moves_rebuild_nothing_and_match_a_fresh_renderer(device, level):
    settings = Settings.build(overrides={"accel.level": level, "world.resolution": 16, **MARCH_ONLY})
    sc = _scene()
    r = Renderer(sc, device=device, settings=settings)
    r.render(("color",))
    generated, trace, anchor = r.generated, r.trace, r.anchor.copy()
    for pos, target in (([0.6, 0.9, 4.4], [0.1, 0.0, 0.0]), ([-1.0, 0.3, 3.8], [0.0, -0.2, 0.1])):
        r.set_camera(position=pos, target=target)
        moved = r.render(("color", "depth", "id"))
        assert r.generated is generated and r.trace is trace  # no new source, no new program
        assert np.array_equal(r.anchor, anchor)
        here = dataclasses.replace(
            sc, camera=dataclasses.replace(sc.camera, position=tuple(pos), target=tuple(target))
        )
        _equal(moved, _fresh(here, device, settings).render(("color", "depth", "id")))


def test_far_from_the_origin(device):
    """At 1e7 the anchor is what keeps float32 meaningful: a 2-unit camera move still matches a fresh renderer
    anchored at the new camera, and the offset the kernels add stays small."""
    sc = _scene(1e7)
    r = Renderer(sc, device=device, settings=Settings.build(scene_settings=sc.settings, overrides=MARCH_ONLY))
    r.render(("depth",))
    pos = np.asarray(sc.camera.position) + [2.0, -0.5, -1.0]
    r.set_camera(position=pos)
    moved = r.render(("color", "depth", "id"))
    assert np.linalg.norm(r.scene_args[-1][:3]) < 3.0
    here = dataclasses.replace(sc, camera=dataclasses.replace(sc.camera, position=tuple(pos)))
    _equal(moved, _fresh(here, device, r.settings).render(("color", "depth", "id")))


def test_reanchor_beyond_the_limit(device):
    sc = _scene(**{"trace.reanchor": 0.5})
    r = Renderer(sc, device=device, settings=Settings.build(scene_settings=sc.settings, overrides=MARCH_ONLY))
    r.render(("depth",))
    start = r.anchor.copy()
    r.set_camera(position=start + [0.3, 0.0, 0.0])  # within 0.5: kept
    r.render(("depth",))
    assert np.array_equal(r.anchor, start)
    r.set_camera(position=start + [0.9, 0.0, 0.0])  # beyond: the code is regenerated around the camera
    moved = r.render(("color", "depth", "id"))
    assert np.array_equal(r.anchor, r.cam_origin) and not np.any(r.scene_args[-1])
    here = dataclasses.replace(sc, camera=dataclasses.replace(sc.camera, position=tuple(start + [0.9, 0, 0])))
    _equal(moved, _fresh(here, device, r.settings).render(("color", "depth", "id")))


def test_automatic_limit_covers_the_scene(device):
    """trace.reanchor = 0: the scene's extent or the camera's distance to it, whichever is larger."""
    r = Renderer(_scene(), device=device)
    lim = r.reanchor_limit()
    assert 2.0 < lim < 10.0  # the objects span about 2.5 units, the camera is about 5 from them


# -- analytic objects: the first move puts the pose in a table, later moves rewrite the table --------------
@pytest.mark.parametrize("level", ["culled", "world", "perbox"])
def test_analytic_moves_rebuild_once_and_match_a_fresh_renderer(device, level):
    settings = Settings.build(overrides={"accel.level": level, "world.resolution": 16, **MARCH_ONLY})
    sc = _scene()
    r = Renderer(sc, device=device, settings=settings)
    r.render(("color",))
    assert r.dynamic == ()
    r.set_transform(1, position=[0.7, 0.2, -0.2], rotation=[0, 40, 10])
    r.render(("color",))
    assert r.dynamic == (1,)  # one rebuild, with object 1's pose read from the table
    generated, trace = r.generated, r.trace
    for pos, rot, s in (([0.5, 0.3, -0.1], [5, 60, 0], 0.9), ([0.9, 0.0, -0.4], [0, 10, 20], 1.1)):
        r.set_transform(1, position=pos, rotation=rot, scale=s)
        moved = r.render(("color", "depth", "id"))
        assert r.generated is generated and r.trace is trace
        objs = list(sc.objects)
        objs[1] = dataclasses.replace(objs[1], position=tuple(pos), rotation=tuple(map(float, rot)), scale=s)
        fresh = _fresh(dataclasses.replace(sc, objects=tuple(objs)), device, settings)  # literals
        _equal(moved, fresh.render(("color", "depth", "id")))


def test_animated_objects_read_their_pose_from_the_table(device):
    sc = _scene()
    o = sc.objects[0]
    from clsdf.animation import Key

    keys = (
        Key(0.0, (("position", o.position),)),
        Key(10.0, (("position", (o.position[0] + 1.0, 0.0, 0.0)),)),
    )
    sc = dataclasses.replace(sc, objects=(dataclasses.replace(o, animation=keys), *sc.objects[1:]))
    r = Renderer(sc, device=device, settings=Settings.build(scene_settings=sc.settings, overrides=MARCH_ONLY))
    assert r.dynamic == (0,) and "xf[0]" in r.generated["scene.h"]
    r.render(("depth",))
    trace = r.trace
    for x in (0.2, 0.4):
        r.set_transform(0, position=[o.position[0] + x, 0.0, 0.0])
        r.render(("depth",))
        assert r.trace is trace
