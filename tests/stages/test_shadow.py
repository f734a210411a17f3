"""shadow: against a float64 twin and the analytic umbra; no acne, no leaks; dropped without lights."""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.errors import UserError
from clsdf.render import Renderer
from clsdf.settings import Settings
from hostsched.stages.shadow import LEAST_ANGLE
from tests.stages import effects_ref as ref
from tests.util import scene

PLANE = {"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": 0.0}}}
CAM = {"position": [0.0, 3.0, 4.0], "target": [0.0, 0.3, 0.0], "resolution": [32, 24]}
BASE = {"ao.enabled": 0, "shadow.divisor": 1, "shadow.max_steps": 128, "trace.far": 100.0}


def _render(objects, dev, lights, **settings):
    sc = scene(objects, camera=CAM, lights=lights)
    r = Renderer(sc, device=dev, settings=Settings.build(overrides={**BASE, **settings}))
    return r, r.render(("depth", "normal", "id", "shadow"))


def _geometry(r, f):
    cam = r.camera()
    t = f.aovs["depth"].astype(np.float64)
    return cam, cam.rays() * t[..., None], f.aovs["normal"].astype(np.float64), t


def test_sphere_over_plane_twin_and_umbra(dev):
    centre, rad, light = np.array([0.0, 1.0, 0.0]), 0.5, np.array([0.4, 3.0, 0.3])
    objs = [PLANE, {"shape": {"sphere": {"radius": rad}}, "position": centre.tolist()}]
    r, f = _render(objs, dev, [{"position": light.tolist()}])
    cam, p, n, t = _geometry(r, f)
    o = cam.position
    sdf = ref.union(ref.sd_plane_y(-o[1]), ref.sd_sphere(centre - o, rad))
    twin = ref.shadow_twin(p, n, t, light - o, sdf, 0.0, 1.0 * cam.footprint, 128, LEAST_ANGLE)
    got = f.aovs["shadow"]
    assert got.shape == t.shape and got.min() >= 0 and got.max() <= 1
    err = np.abs(got - twin)
    assert err.mean() < 0.01 and np.percentile(err, 99) < 0.06, (err.mean(), err.max())

    # Analytic umbra on the plane: the segment to the light passes through the sphere.
    on_plane = (f.aovs["id"] == 0) & (t > 0)
    q = p + n * (1.0 * cam.footprint * t)[..., None] + o  # where each shadow ray starts, world
    seg = light - q
    s = np.clip(np.sum((centre - q) * seg, -1) / np.sum(seg * seg, -1), 0, 1)
    closest = np.linalg.norm(q + seg * s[..., None] - centre, axis=-1)
    umbra = on_plane & (closest < rad - 0.03)
    lit = on_plane & (closest > rad + 0.03)  # a point light: hard edges
    assert umbra.sum() > 10 and lit.sum() > 50
    assert np.all(got[umbra] == 0.0)
    assert np.all(got[lit] == 1.0)
    assert np.all(got[~(t >= 0)] == 1.0)


def test_no_acne_on_flat_floor(dev):
    """Factor 1 wherever the floor is unoccluded: a point light (angular radius LEAST_ANGLE, 1e-4) seen above
    the plane's horizon, sin(elevation) > 1e-3 (the plane itself is the penumbra model's occluder below
    sin(elevation) = LEAST_ANGLE). A low light is where acne shows."""
    for light, low in (([0.0, 3.0, 0.0], 0), ([0.0, 1.5, -8.0], 20)):
        r, f = _render([PLANE], dev, [{"position": light}])
        cam, p, n, t = _geometry(r, f)
        hit = t >= 0
        q = p + cam.position
        tl = np.asarray(light) - q
        sin_el = tl[..., 1] / np.linalg.norm(tl, axis=-1)
        clear = hit & (sin_el > 1e-3)
        assert clear.sum() > 100 and (clear & (sin_el < 0.3)).sum() >= low
        assert np.all(f.aovs["shadow"][clear] == 1.0), light


def test_thin_wall_does_not_leak(dev):
    wall = {"shape": {"box": {"size": [4.0, 2.0, 0.02]}}, "position": [0.0, 1.0, 0.0]}
    light = np.array([0.0, 1.5, -2.0])
    r, f = _render([PLANE, wall], dev, [{"position": light.tolist()}])
    cam, p, n, t = _geometry(r, f)
    q = p + cam.position
    floor = (f.aovs["id"] == 0) & (t > 0) & (q[..., 2] > 0.05)
    # Where the segment to the light crosses z = 0 well inside the wall, the point is in full shadow.
    s = q[..., 2] / (q[..., 2] - light[2])
    cross = q + (light - q) * s[..., None]
    behind = floor & (np.abs(cross[..., 0]) < 1.8) & (cross[..., 1] < 1.8)
    assert behind.sum() > 20
    assert np.all(f.aovs["shadow"][behind] == 0.0)


@pytest.mark.parametrize("divisor", [2, 4])
def test_low_resolution_twin(device, divisor):
    """At 1/divisor, each low-resolution sample is its representative pixel's full-resolution shadow."""
    centre, light = np.array([0.0, 1.0, 0.0]), np.array([0.4, 3.0, 0.3])
    objs = [PLANE, {"shape": {"sphere": {"radius": 0.5}}, "position": centre.tolist()}]
    r, f = _render(
        objs,
        device,
        [{"position": light.tolist()}],
        **{"shadow.divisor": divisor, "upsample.method": "nearest"},
    )
    cam, p, n, t = _geometry(r, f)
    ys, xs = ref.rep_pixels(32, 24, divisor)
    o = cam.position
    sdf = ref.union(ref.sd_plane_y(-o[1]), ref.sd_sphere(centre - o, 0.5))
    twin = ref.shadow_twin(
        p[ys, xs], n[ys, xs], t[ys, xs], light - o, sdf, 0.0, 1.0 * cam.footprint, 128, LEAST_ANGLE
    )
    # Nearest upsampling puts each sample back on its own representative pixel.
    got = f.aovs["shadow"][ys, xs]
    assert np.abs(got - twin).mean() < 0.01


def test_two_lights_two_planes(device):
    objs = [PLANE, {"shape": {"sphere": {"radius": 0.5}}, "position": [0.0, 1.0, 0.0]}]
    r, f = _render(objs, device, [{"position": [2.0, 3.0, 0.0]}, {"position": [-2.0, 3.0, 0.0]}])
    s = f.aovs["shadow"]
    assert s.shape == (24, 32, 2)
    # The two shadows fall on opposite sides of the sphere.
    dark0, dark1 = s[..., 0] < 0.5, s[..., 1] < 0.5
    xs = np.arange(32)[None, :].repeat(24, 0)
    assert dark0.any() and dark1.any()
    assert xs[dark0].mean() < xs[dark1].mean()


def test_no_lights_no_shadow_stage(device):
    objs = [PLANE, {"shape": {"sphere": {"radius": 0.5}}, "position": [0.0, 1.0, 0.0]}]
    r = Renderer(scene(objs, camera=CAM), device=device, settings=Settings.build(overrides=BASE))
    assert r.effects.shadow is None and "shadow" not in r.effects.stages()
    assert r.features.has_shadow == 0
    stages = r.info()["stages"]
    assert "shadow" not in stages and "upsample_shadow" not in stages and "light_cull" not in stages
    f = r.render(("color", "shadow"))
    assert np.all(f.aovs["shadow"] == 1.0)
    # Switched off with a light: the same.
    r2 = Renderer(
        scene(objs, camera=CAM, lights=[{"position": [0, 3, 0]}]),
        device=device,
        settings=Settings.build(overrides={**BASE, "shadow.enabled": 0}),
    )
    assert r2.effects.shadow is None and "shadow" not in r2.info()["stages"]


def test_divisor_is_checked():
    with pytest.raises(UserError, match=r"shadow.divisor = 3; expected one of: 1, 2, 4"):
        Settings.build(overrides={"shadow.divisor": "3"})
