"""The scene gallery (scenes/*.toml): each scene loads and renders small, shows what it is for, and
scenes/gallery.py regenerates its generated files exactly."""

from __future__ import annotations

import sys
import tomllib

import numpy as np
import pytest

from clsdf.animation import scene_at
from clsdf.render import Renderer
from clsdf.scene import Scene
from tests.conftest import REPO

SCENES = REPO / "scenes"


def _gallery():
    sys.path.insert(0, str(SCENES))
    try:
        import gallery
    finally:
        sys.path.remove(str(SCENES))
    return gallery


def _visible(sc: Scene, w: int, h: int) -> tuple[set[str], np.ndarray]:
    f = Renderer(sc, width=w, height=h).render(("color", "depth", "id"))
    assert np.isfinite(f.color).all()
    hit = f.aovs["depth"] >= 0
    return {sc.objects[i].name for i in np.unique(f.aovs["id"][hit])}, f


@pytest.mark.parametrize("name", ["primitives", "open_meshes", "animated", "far"])
def test_every_object_visible(name):
    sc = Scene.load(SCENES / f"{name}.toml")
    if sc.timeline is not None:
        sc = scene_at(sc, 24.0)
    names, _ = _visible(sc, 192, 108)
    assert names == {o.name for o in sc.objects}


def test_primitives_cover_every_shape_and_operator():
    text = (SCENES / "primitives.toml").read_text()
    for shape in ("sphere", "box", "round_box", "torus", "cylinder", "capsule", "cone", "plane", "ellipsoid"):
        assert f"{shape} = {{" in text
    assert "tri_prism = {" in text and "repeat = {" in text and "translate = " in text and "rotate = " in text
    for op in ("union", "intersect", "subtract", "smooth_union", "smooth_intersect", "smooth_subtract"):
        assert f'op = "{op}"' in text


def test_field_has_1000_instances_of_two_fields():
    sc = Scene.load(SCENES / "field.toml")
    meshes = [o for o in sc.objects if o.mesh is not None]
    assert len(meshes) == 1000 and len({o.mesh.path for o in meshes}) == 2
    r = Renderer(sc, width=96, height=54)
    f = r.render(("id", "depth"))
    ids = f.aovs["id"][f.aovs["depth"] >= 0]
    assert len({sc.objects[i].name for i in np.unique(ids)}) > 100  # many distinct instances on screen
    info = r.info()
    assert len(info["fields"]) == 1000
    assert info["atlas_bytes"] < 3 * max(fd["bytes"] for fd in info["fields"])  # each field stored once


def test_animated_moves():
    sc = Scene.load(SCENES / "animated.toml")
    assert sc.timeline.last - sc.timeline.first + 1 == 48 and sc.camera.animation
    a, b = (Renderer(scene_at(sc, t), width=96, height=54).render(("id", "depth")) for t in (0.0, 30.0))
    assert (a.aovs["id"] != b.aovs["id"]).mean() > 0.02


def test_far_matches_the_same_scene_at_the_origin():
    data = tomllib.loads((SCENES / "far.toml").read_text())
    off = np.array([500000.0, 0.0, -800000.0])

    def shift(v):
        return [float(x) for x in np.asarray(v) - off]

    data["camera"]["position"] = shift(data["camera"]["position"])
    data["camera"]["target"] = shift(data["camera"]["target"])
    for lt in data["lights"]:
        lt["position"] = shift(lt["position"])
    for o in data["objects"]:
        o["position"] = shift(o["position"])
    near = Scene.from_dict(data, path=SCENES / "near.toml")
    far = Scene.load(SCENES / "far.toml")
    fa, fb = (Renderer(s, width=160, height=90).render(("color", "id", "depth")) for s in (far, near))
    assert (fa.aovs["id"] == fb.aovs["id"]).mean() > 0.995
    both = (fa.aovs["depth"] >= 0) & (fb.aovs["depth"] >= 0)
    assert np.median(np.abs(fa.aovs["depth"] - fb.aovs["depth"])[both]) < 1e-3
    assert np.abs(fa.rgb8().astype(int) - fb.rgb8().astype(int)).mean() < 1.0


def test_gallery_script_regenerates_field_exactly():
    assert _gallery().field_toml() == (SCENES / "field.toml").read_text()
