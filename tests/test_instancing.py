"""Analytic instancing (clsdf/codegen.py, issue 18 part 4): objects whose shape code is equal share one function
evaluated over their records in the transform table.

The reference for every frame is the same scene with instancing off (``accel.instancing = 0``: each object its
own literal code, the generator's older form that tests/test_codegen.py checks against float64 distances).
An instance record mirrors the literal code step for step, so the G-buffer, and with it the colour, must be
bit-identical, on every level and in both kernel forms.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from clsdf import codegen, transform
from clsdf.errors import UserError
from clsdf.render import Renderer, _warn_long_build
from clsdf.scene import Scene
from clsdf.settings import Settings
from perf.instancing import instanced_scene

W, H = 48, 32
TETRA = Path(__file__).parent / "data" / "scenes" / "assets" / "tetra.obj"
AOVS = ("color", "depth", "normal", "id")


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))


def _mixed(n: int = 24) -> Scene:
    """Instanced groups (rotated, scaled, CSG), unique objects, a plane, two mesh instances and a tie: two
    equal objects at one pose with different materials (the lower ID must win, as without instancing)."""
    sc = instanced_scene(n, shapes=6, width=W, height=H, mixed=True)
    objs = list(sc.objects)
    twin = dataclasses.replace(objs[5], material="b", name="twin")
    unique = dataclasses.replace(
        objs[2],  # a box
        shape=dataclasses.replace(objs[2].shape, params=(("size", (0.3, 1.9, 0.3)),)),
        position=(1.0, 1.0, objs[2].position[2]),
        name="unique",
    )
    meshes = Scene.from_dict(
        {
            "camera": {"position": [0, 0, 5], "target": [0, 0, 0]},
            "materials": {"a": {"color": [0.5, 0.5, 0.5]}},
            "objects": [
                {
                    "mesh": str(TETRA),
                    "material": "a",
                    "position": [x, 0.6, objs[1].position[2] - 1.0],
                    "scale": 0.7,
                    "field": {"resolution": 16},
                }
                for x in (-1.5, 2.5)
            ],
        }
    ).objects
    cam = dataclasses.replace(sc.camera, position=(0.0, 4.0, 5.0), target=(0.0, 0.0, -4.0))
    return dataclasses.replace(sc, camera=cam, objects=(*objs, twin, unique, *meshes))


def _render(sc: Scene, dev, instancing: int, level: str, **over) -> tuple[Renderer, object]:
    st = Settings.build(overrides={"accel.instancing": instancing, "accel.level": level, **over})
    r = Renderer(sc, device=dev, settings=st, width=W, height=H)
    return r, r.render(AOVS)


def _identical(a, b) -> None:
    for k in ("depth", "normal", "id"):
        assert np.array_equal(a.aovs[k], b.aovs[k], equal_nan=True), k
    assert np.array_equal(a.color, b.color)


@pytest.mark.parametrize(
    ("level", "form"),
    [
        ("naive", "packet"),
        ("deferred", "single"),
        ("culled", "packet"),
        ("culled", "single"),
        ("world", "packet"),
        ("perbox", "packet"),
    ],
)
def test_instanced_frame_is_bit_identical_to_instancing_off(device, scalar_device, level, form):
    dev = device if form == "packet" else scalar_device
    sc = _mixed()
    on, a = _render(sc, dev, 1, level, **{"world.resolution": 16})
    off, b = _render(sc, dev, 0, level, **{"world.resolution": 16})
    assert len(on.gen.groups) == 6 and on.gen.functions < off.gen.functions
    ids = set(np.unique(a.aovs["id"]).tolist())
    assert len(ids & set(on.gen.instanced)) >= 6 and len(ids & set(on.gen.unique)) >= 2  # both kinds seen
    _identical(a, b)


def test_sixteen_bit_ids(device):
    """Above 255 objects IDs are 16-bit and the effects' lists are per packet: still identical."""
    sc = instanced_scene(300, shapes=3, width=W, height=H)
    on, a = _render(sc, device, 1, "culled")
    off, b = _render(sc, device, 0, "culled")
    assert on.features.id_bits == 16 and on.gen.functions == 4
    assert int(a.aovs["id"].max()) > 255
    _identical(a, b)


def test_code_follows_the_distinct_shapes_not_the_objects():
    cam = np.zeros(3)  # the benchmark scene's camera moves with its size; the plane's literals would follow
    headers = {n: codegen.generate(instanced_scene(n), cam).header for n in (20, 200, 2000)}
    assert headers[20] == headers[200] == headers[2000]  # the very same program: its build is reused
    off = [len(codegen.generate(instanced_scene(n), instancing=False).header) for n in (20, 200)]
    assert off[1] > 5 * off[0]
    gen = codegen.generate(instanced_scene(2000))
    assert gen.functions == 11 and len(gen.instanced) == 2000  # 10 groups and the plane


def test_transform_table_layout():
    """The records the kernels read: poses rounded as the literal code rounds them, IDs, flags, the map."""
    sc = instanced_scene(30, shapes=3, mixed=True)
    cam = np.asarray(sc.camera.position, np.float64)
    gen = codegen.generate(sc, cam)
    t = codegen.transform_table(sc, cam, gen)
    ti = t.view(np.int32)
    first_inst, first_map = ti[gen.table_dir + len(gen.groups), :2]
    omap = ti[first_map:].ravel()
    for i in range(1, 31):
        o = sc.objects[i]
        g, k = omap[i] >> 16, omap[i] & 0xFFFF
        assert i in gen.groups[g]
        rec = t[first_inst + 4 * k : first_inst + 4 * k + 4]
        assert ti[first_inst + 4 * k + 3, 2] == i
        np.testing.assert_array_equal(rec[:3, :3], np.float32(transform.rotation_matrix(o.rotation).T))
        np.testing.assert_array_equal(rec[:3, 3], np.float32(-(np.asarray(o.position) - cam)))
        assert rec[3, 1] == np.float32(o.scale)
        flags = ti[first_inst + 4 * k + 3, 3]
        assert bool(flags & 2) == any(o.rotation) and bool(flags & 4) == (o.scale != 1.0)
    assert omap[0] == -1  # the plane has code of its own


@pytest.mark.parametrize("level", ["culled", "perbox"])
def test_set_transform_moves_an_instance_by_a_table_write(device, level):
    sc = _mixed()
    r, before = _render(sc, device, 1, level)
    generated, trace = r.generated, r.trace
    i = r.gen.instanced[3]
    pos, rot, s = (0.4, 0.9, -3.0), (10.0, 50.0, 0.0), 1.3
    r.set_transform(i, position=pos, rotation=rot, scale=s)
    moved = r.render(AOVS)
    assert r.generated is generated and r.trace is trace and r.dynamic == ()  # nothing rebuilt
    assert not np.array_equal(moved.aovs["id"], before.aovs["id"])
    objs = list(sc.objects)
    objs[i] = dataclasses.replace(objs[i], position=pos, rotation=rot, scale=s)
    _, fresh = _render(dataclasses.replace(sc, objects=tuple(objs)), device, 1, level)
    _identical(moved, fresh)


def test_beyond_65535_objects_is_one_clear_error(device):
    sc = instanced_scene(4, shapes=1)
    many = dataclasses.replace(sc, objects=sc.objects * 16384)  # 81,920 objects
    with pytest.raises(UserError, match="at most 65535"):
        Renderer(many, device=device)


def test_a_long_build_says_so_once(capsys):
    gen = codegen.generate(instanced_scene(300, shapes=300))
    headers = {"scene.h": gen.header, "scene_cull.h": ""}
    _warn_long_build(gen, headers)
    _warn_long_build(gen, headers)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "301 distinct analytic shapes" in err[0] and "KiB" in err[0]
    small = codegen.generate(instanced_scene(3000))
    _warn_long_build(small, {"scene.h": small.header, "scene_cull.h": ""})
    assert capsys.readouterr().err == ""


def test_objects_bounds_equal_object_bounds_one_by_one():
    """The batched bounds that the renderer's per-frame scene bounds use are the per-object ones, bit for bit."""
    sc = _mixed(200)
    lo, hi = codegen.objects_bounds(sc.objects)
    for i, o in enumerate(sc.objects):
        if o.shape is None:
            assert np.isnan(lo[i]).all() and np.isnan(hi[i]).all()
            continue
        rlo, rhi = codegen.object_bounds(o)
        assert np.array_equal(lo[i], rlo) and np.array_equal(hi[i], rhi), i
