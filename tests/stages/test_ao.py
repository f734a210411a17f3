"""ao: an open plane gives 1, a corner less, values in [0, 1]; against a float64 twin; dropped when off."""

from __future__ import annotations

import numpy as np

from clsdf.render import Renderer
from clsdf.settings import Settings
from tests.stages import effects_ref as ref
from tests.util import scene

PLANE = {"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": 0.0}}}
CAM = {"position": [0.0, 3.0, 4.0], "target": [0.0, 0.3, 0.0], "resolution": [32, 24]}
BASE = {"ao.divisor": 1, "ao.radius": 0.6, "trace.far": 100.0}


def _render(objects, dev, **settings):
    r = Renderer(
        scene(objects, camera=CAM), device=dev, settings=Settings.build(overrides={**BASE, **settings})
    )
    return r, r.render(("depth", "normal", "id", "ao"))


def test_open_plane_is_one(dev):
    _, f = _render([PLANE], dev)
    hit = f.aovs["depth"] >= 0
    assert hit.sum() > 100
    assert np.all(f.aovs["ao"][hit] == 1.0)


def test_corner_is_darker_and_twin(dev):
    # A floor and a wall meeting at z = -0.5, plus a sphere resting near the corner.
    wall = {"shape": {"box": {"size": [6.0, 4.0, 1.0]}}, "position": [0.0, 2.0, -1.0]}
    ball = {"shape": {"sphere": {"radius": 0.4}}, "position": [0.8, 0.4, 0.5]}
    r, f = _render([PLANE, wall, ball], dev)
    cam = r.camera()
    t = f.aovs["depth"].astype(np.float64)
    p, n = cam.rays() * t[..., None], f.aovs["normal"].astype(np.float64)
    o = cam.position
    sdf = ref.union(
        ref.sd_plane_y(-o[1]),
        ref.sd_box(np.array([0.0, 2.0, -1.0]) - o, [3.0, 2.0, 0.5]),
        ref.sd_sphere(np.array([0.8, 0.4, 0.5]) - o, 0.4),
    )
    twin = ref.ao_twin(p, n, t, sdf, 0.6, 4, 5, 1.0, 1.0 * cam.footprint)
    got = f.aovs["ao"]
    assert got.min() >= 0.0 and got.max() <= 1.0
    err = np.abs(got - twin)
    assert err.mean() < 0.005 and np.percentile(err, 99) < 0.03, (err.mean(), err.max())
    q = p + o
    floor = (f.aovs["id"] == 0) & (t > 0)
    near_wall = floor & (q[..., 2] < -0.1) & (np.abs(q[..., 0]) < 1.5)
    # A tap at h, tilted 50 degrees toward the wall, sees it nearer than off + h cos 50 until
    # z > h (sin + cos) - 0.5 + off, with off the start offset (one footprint at the hit's distance).
    far = (
        floor
        & (q[..., 2] > -0.5 + 0.6 * 1.42 + cam.footprint * t + 0.02)
        & (np.linalg.norm(q - [0.8, 0.0, 0.5], axis=-1) > 1.5)
    )
    assert near_wall.sum() > 3 and far.sum() > 10
    assert got[near_wall].max() < 1.0 and got[near_wall].mean() < 0.9, got[near_wall]
    assert np.all(got[far] == 1.0)


def test_radius_in_scene_units(device):
    """Scaling the scene and the radius together gives the same AO: the taps are not unit-scene constants."""
    wall = {"shape": {"box": {"size": [6.0, 4.0, 1.0]}}, "position": [0.0, 2.0, -1.0]}
    _, a = _render([PLANE, wall], device)
    big_cam = {k: ([10 * v for v in CAM[k]] if k in ("position", "target") else CAM[k]) for k in CAM}
    wall10 = {"shape": {"box": {"size": [60.0, 40.0, 10.0]}}, "position": [0.0, 20.0, -10.0]}
    r = Renderer(
        scene([PLANE, wall10], camera=big_cam),
        device=device,
        settings=Settings.build(overrides={**BASE, "ao.radius": 6.0, "trace.far": 1000.0}),
    )
    b = r.render(("ao",))
    assert np.abs(a.aovs["ao"] - b.aovs["ao"]).max() <= 2.0 / 255.0


def test_ao_off_drops_stage(device):
    r = Renderer(
        scene([PLANE], camera=CAM), device=device, settings=Settings.build(overrides={"ao.enabled": 0})
    )
    assert r.effects.ao is None and r.features.has_ao == 0
    stages = r.info()["stages"]
    assert "ao" not in stages and "upsample_ao" not in stages and "light_cull" not in stages
    assert np.all(r.render(("ao",)).aovs["ao"] == 1.0)
