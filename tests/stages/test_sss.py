"""SSS thickness: the chord through a sphere along the view ray; only for sss materials; dropped without."""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.render import Renderer
from clsdf.settings import Settings
from tests.util import scene

MATS = {
    "jade": {"color": [0.3, 0.8, 0.4], "sss": {"color": [0.5, 1.0, 0.6], "density": 1.0}},
    "stone": {"color": [0.5, 0.5, 0.5]},
}
CAM = {"position": [0.0, 0.0, 5.0], "target": [0.0, 0.0, 0.0], "resolution": [32, 24]}


def test_thickness_is_the_chord(device, scalar_device):
    for dev in (device, scalar_device):
        objs = [
            {"shape": {"sphere": {"radius": 1.0}}, "material": "jade"},
            {"shape": {"box": {"size": [0.6, 0.6, 0.6]}}, "position": [1.6, 0.0, 0.0], "material": "stone"},
        ]
        sc = scene(objs, camera=CAM, materials=MATS, lights=[{"position": [0.0, 0.0, -5.0]}])
        r = Renderer(sc, device=dev, settings=Settings.build(overrides={"sss.max_thickness": 2.5}))
        f = r.render(("color", "depth", "id", "thickness"))
        cam = r.camera()
        rays = cam.rays()
        o = cam.position
        b = rays @ o
        disc = b * b - (o @ o - 1.0)
        chord = 2.0 * np.sqrt(np.maximum(disc, 0.0))
        th = f.aovs["thickness"]
        sphere = (f.aovs["id"] == 0) & (disc > 0.15)  # away from the silhouette, where the chord is steep
        assert sphere.sum() > 50
        expect = np.minimum(chord, 2.5)
        # Quantization (2.5 / 255), the start offset and the exit tolerance (a few pixel footprints).
        assert np.abs(th[sphere] - expect[sphere]).max() < 2.5 / 255 + 4 * cam.footprint * 5.0
        # The stone box asks for no thickness: it never marches and reads 0.
        assert np.all(th[f.aovs["id"] == 1] == 0.0)
        assert np.all(th[f.aovs["depth"] < 0] == 0.0)


def test_translucency_brightens_backlit_sss():
    """With the light behind the sphere, translucency adds light where the chord is thin."""
    from hostsched.device import shared_device

    dev = shared_device()
    light = [{"position": [0.0, 0.0, -5.0]}]
    objs = [{"shape": {"sphere": {"radius": 1.0}}, "material": "jade"}]
    a = Renderer(scene(objs, camera=CAM, materials=MATS, lights=light), device=dev).render(("color", "id"))
    mats = dict(MATS, jade={"color": [0.3, 0.8, 0.4]})
    b = Renderer(scene(objs, camera=CAM, materials=mats, lights=light), device=dev).render(("color",))
    on = a.aovs["id"] == 0
    assert (a.color[on, :3] > b.color[on, :3] + 1e-4).all(-1).mean() > 0.5


def test_no_sss_material_no_thickness(device):
    objs = [{"shape": {"sphere": {"radius": 1.0}}, "material": "stone"}]
    # A material with sss that no object uses does not count.
    r = Renderer(scene(objs, camera=CAM, materials=MATS), device=device)
    assert r.features.has_sss == 0 and r.effects.thickness is None
    assert "thickness" not in r.info()["stages"]
    assert np.all(r.render(("thickness",)).aovs["thickness"] == 0.0)


def _crowd(n: int, mesh: bool):
    """sss spheres on a floor, overlapping one another and the floor in places, with knot instances among
    them: the march crosses from object to object, so every object its segment meets must be listed."""
    from tests.test_mesh_render import ASSETS

    rng = np.random.default_rng(11)
    objs = [{"shape": {"box": {"size": [8.0, 0.4, 8.0]}}, "position": [0.0, -1.2, 0.0], "material": "jade"}]
    for i in range(n):
        p = [float(rng.uniform(-1.6, 1.6)), float(rng.uniform(-1.1, 0.6)), float(rng.uniform(-1.5, 1.0))]
        if mesh and i % 5 == 0:
            objs.append(
                {
                    "mesh": str(ASSETS / "knot.ply"),
                    "field": {"resolution": 24},
                    "position": p,
                    "scale": 0.5,
                    "material": "jade",
                }
            )
        else:
            objs.append(
                {
                    "shape": {"sphere": {"radius": float(rng.uniform(0.15, 0.45))}},
                    "position": p,
                    "material": "jade" if i % 7 else "stone",
                }
            )
    return objs


@pytest.mark.parametrize(
    "n, mesh", [(12, False), (20, True), (80, False)], ids=["spheres", "with-meshes", "overflow"]
)
@pytest.mark.parametrize("form", ["packet", "scalar"])
def test_thickness_lists_are_lossless(n, mesh, form, device, scalar_device):
    """Per-packet object lists (sss.cull) leave every thickness bit as the march over all objects; at 80
    objects, with lists of 16 IDs (light_cull.packet_max), packets overflow and walk everything."""
    dev = device if form == "packet" else scalar_device
    out = {}
    for cull in (1, 0):
        sc = scene(_crowd(n, mesh), camera=CAM, materials=MATS, lights=[{"position": [0.0, 3.0, 4.0]}])
        cap = 16 if n == 80 else 0
        s = Settings.build(
            overrides={"sss.cull": cull, "sss.max_thickness": 3.0, "light_cull.packet_max": cap}
        )
        out[cull] = Renderer(sc, device=dev, settings=s).render(("thickness", "depth")).aovs["thickness"]
    assert np.array_equal(out[1], out[0]), np.abs(out[1] - out[0]).max()
    assert (out[1] > 0).mean() > 0.4 and out[1].max() > 0.7  # marches through the crowd: something to lose
