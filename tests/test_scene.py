"""The scene loader: the full scene, every kind of bad input with its exact file:line: place, and fuzzing."""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from clsdf.errors import UserError
from clsdf.scene import (
    OPS,
    PRIMITIVES,
    Camera,
    MeshRef,
    Op,
    Prim,
    Repeat,
    Scene,
    SceneError,
    Transform,
)
from clsdf.scene_locate import locate_keys
from clsdf.scene_shapes import MAX_DEPTH, MAX_NODES, walk

DATA = Path(__file__).parent / "data" / "scenes"
BAD = DATA / "bad"
HEAD = """[camera]
position = [0.0, 0.0, 5.0]
target = [0.0, 0.0, 0.0]

[materials.stone]
color = [0.5, 0.5, 0.5]

[materials.marble]
color = [0.9, 0.9, 0.9]
"""


def fails(fn, *args, **kwargs) -> SceneError:
    with pytest.raises(SceneError) as info:
        fn(*args, **kwargs)
    e = info.value
    assert isinstance(e, UserError) and isinstance(e, ValueError)
    assert "\n" not in str(e)
    return e


# -- the good scene --------------------------------------------------------------------------------------
def test_full_scene_loads_every_part():
    s = Scene.load(DATA / "full.toml")
    assert s.camera == Camera((0.0, 10.0, 30.0), (0.0, 5.0, 0.0), (0.0, 1.0, 0.0), 45.0, (320, 180))
    assert len(s.lights) == 2 and s.lights[0].radius == 0.25
    assert s.lights[1].color == (1.0, 1.0, 1.0) and s.lights[1].position == (-5.0, 3.0, 8.0)
    assert [m.name for m in s.materials] == ["marble", "stone", "wet paint"]
    assert s.material_index("wet paint") == 2
    assert s.materials[0].sss.density == 1.9 and s.materials[0].sss.power == 4.0
    assert s.materials[1].sss is None and s.materials[1].specular == 32.0
    with pytest.raises(KeyError):
        s.material_index("nope")
    by_name = {o.name: o for o in s.objects}
    assert by_name["tetra"].mesh == MeshRef((DATA / "assets" / "tetra.obj").resolve(), 16, None, 2, "float")
    assert by_name["tetra by cell"].mesh == MeshRef(
        (DATA / "assets/tetra.obj").resolve(), None, 0.05, 3, "half"
    )
    assert by_name["tetra"].rotation == (0.0, 30.0, 0.0) and by_name["tetra"].scale == 2.0
    assert by_name["object5"].place == "objects[5]"  # unnamed: default name
    hall = by_name["hall"].shape
    assert hall == Op(
        "subtract",
        (Prim("box", (("size", (56.0, 68.0, 88.0)),)), Prim("box", (("size", (50.0, 70.0, 82.0)),))),
    )
    pillars = by_name["pillars"].shape
    assert (
        isinstance(pillars, Repeat) and pillars.period == (8.0, 0.0, 8.0) and pillars.count == (2.0, 0.0, 3.0)
    )
    assert pillars.shape.get("height") == 20.0
    assert by_name["floor"].shape.get("normal") == (0.0, 1.0, 0.0)  # normalized from [0, 2, 0]
    blend = by_name["blend"].shape
    assert blend.op == "smooth_union" and blend.k == 0.5
    assert blend.children[1] == Transform(
        (1.0, 0.0, 0.0), (0.0, 45.0, 0.0), 0.5, Prim("box", (("size", (1.0,) * 3),))
    )
    kinds = {n.kind for o in s.objects if o.shape for n in walk(o.shape) if isinstance(n, Prim)}
    ops = {n.op for o in s.objects if o.shape for n in walk(o.shape) if isinstance(n, Op)}
    assert kinds == set(PRIMITIVES) and ops == set(OPS)
    assert s.sky.zenith == (0.2, 0.4, 0.9) and s.sky.horizon == (0.75, 0.8, 0.9)
    assert s.settings == (
        ("preset", "balanced"),
        ("shadow.k", 6.0),
        ("shadow.steps", (56, 28)),
        ("trace.max_steps", 256),
    )
    assert hash(s) == hash(Scene.load(DATA / "full.toml"))


def test_only_table_strings_survive_in_the_shape_tree():
    # the code generator trusts these strings; they must be our constants, not objects from the file
    s = Scene.load(DATA / "full.toml")
    for o in s.objects:
        for n in walk(o.shape) if o.shape else ():
            if isinstance(n, Prim):
                assert any(n.kind is k for k in PRIMITIVES)
                assert [k for k, _ in n.params] == list(PRIMITIVES[n.kind])
                assert all(any(k is c for c in PRIMITIVES[n.kind]) for k, _ in n.params)
            if isinstance(n, Op):
                assert any(n.op is k for k in OPS)
        if o.mesh:
            assert o.mesh.precision in ("half", "float")


def test_empty_scene_and_defaults():
    s = Scene.loads("[camera]\nposition = [0, 0, 1]\ntarget = [0, 0, 0]\n")
    assert s.objects == () and s.lights == () and s.materials == () and s.path is None
    assert s.camera.up == (0.0, 1.0, 0.0) and s.camera.fov == 45.0 and s.camera.resolution == (1280, 720)


def test_byte_order_mark_is_accepted(tmp_path):
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf" + HEAD.encode())
    assert Scene.load(f).camera.position == (0.0, 0.0, 5.0)


def test_from_dict_takes_tuples_and_numpy_vectors():
    s = Scene.from_dict(
        {
            "camera": {"position": np.array([0.0, 0.0, 5.0]), "target": (0, 0, 0), "fov": np.float32(60)},
            "materials": {"m": {"color": (1, 1, 1)}},
            "objects": ({"material": "m", "shape": {"sphere": {"radius": np.int64(2)}}},),
        }
    )
    assert s.camera.position == (0.0, 0.0, 5.0) and s.camera.fov == 60.0
    assert s.objects[0].shape.get("radius") == 2.0 and type(s.objects[0].shape.get("radius")) is float


def test_with_camera_replaces_and_checks():
    s = Scene.load(DATA / "full.toml")
    t = s.with_camera(resolution=(64, 32))
    assert t.camera.resolution == (64, 32) and t.objects == s.objects and s.camera.resolution == (320, 180)
    e = fails(s.with_camera, resolution=(0, 32))
    assert str(e).startswith(f"{DATA / 'full.toml'}: camera.resolution[0]: 0 is out of range")


# -- bad files, as the issue lists them --------------------------------------------------------------------
BAD_FILES = [
    ("malformed.toml", "4:5", "", ["invalid TOML: Expected '=' after a key"]),
    (
        "unknown_key.toml",
        "4",
        "camera.fvo",
        ["unknown key (did you mean 'fov'?)", "expected one of: fov, position"],
    ),
    ("wrong_type.toml", "7", "lights[0].intensity", ["got a string ('bright')", "expected a number >= 0"]),
    (
        "negative_radius.toml",
        "11",
        "objects[0].shape.sphere.radius",
        ["-1 is out of range", "expected a number > 0"],
    ),
    ("zero_fov.toml", "4", "camera.fov", ["0 is out of range", "expected a number in (0, 180)"]),
    ("nan_position.toml", "15", "objects[1].position[1]", ["nan is not a finite number"]),
    ("camera_along_up.toml", "4", "camera.up", ["parallel to the view direction", "at least 0.5 degrees"]),
    (
        "missing_mesh.toml",
        "10",
        "objects[0].mesh",
        ["mesh file not found: '../assets/nope.obj'", "assets/nope.obj'"],
    ),
    (
        "unknown_shape.toml",
        "14",
        "objects[0].shape.children[1].sphre",
        ["unknown shape 'sphre' (did you mean 'sphere'?)", "expected one of: box, capsule, cone, cylinder"],
    ),
    (
        "missing_material.toml",
        "13",
        "objects[0].material",
        ["unknown material 'marbel' (did you mean 'marble'?)", "expected one of: marble, stone"],
    ),
    ("not_utf8.toml", "2:33", "", ["not valid UTF-8 (byte 0xe9)"]),
]


@pytest.mark.parametrize(("name", "line", "place", "phrases"), BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_bad_file(name, line, place, phrases):
    f = BAD / name
    e = fails(Scene.load, f)
    head = f"{f}:{line}: {place}: " if place else f"{f}:{line}: "
    assert str(e).startswith(head), str(e)
    for ph in phrases:
        assert ph in str(e), str(e)


def test_missing_file_directory_and_special_files(tmp_path):
    e = fails(Scene.load, tmp_path / "nope.toml")
    assert str(e) == f"{tmp_path / 'nope.toml'}: scene file not found"
    e = fails(Scene.load, tmp_path)
    assert str(e).startswith(f"{tmp_path}: is a directory, not a scene file")
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    assert str(fails(Scene.load, fifo)).startswith(f"{fifo}: not a regular file")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_file(tmp_path):
    f = tmp_path / "secret.toml"
    f.write_text(HEAD)
    f.chmod(0)
    assert str(fails(Scene.load, f)) == f"{f}: cannot read the scene file: permission denied"


def test_malformed_at_end_of_document_names_the_last_line():
    e = fails(Scene.loads, "[camera]\nposition = [0, 0,\n  1", "s.toml")
    assert str(e) == "s.toml:3:4: invalid TOML: Unclosed array"


# -- inline cases: the expected line is the one marked "# <-" -------------------------------------------
O = "[[objects]]\nmaterial = 'stone'\n"
CASES = [
    # (snippet appended to HEAD or a whole file when it starts with "!", place, phrases)
    (
        "[camra]  # <-\nfov = 1",
        "camra",
        ["unknown key (did you mean 'camera'?)", "lights, materials, objects"],
    ),
    ("![materials.m]\ncolor = [1, 1, 1]", "camera", ["missing table [camera]"]),
    ("![camera]  # <-\nposition = [0, 0, 5]", "camera", ["missing key 'target'"]),
    (
        "![camera]\nposition = [0, 1]  # <-\ntarget = [0, 0, 0]",
        "camera.position",
        ["got 2 numbers", "[x, y, z]"],
    ),
    (
        "![camera]\nposition = [0, '1', 2]  # <-\ntarget = [0, 0, 0]",
        "camera.position[1]",
        ["got a string ('1')"],
    ),
    (
        "![camera]\nposition = [0, 0, 1]\ntarget = [0, 0, 0]\nfov = true  # <-",
        "camera.fov",
        ["got a boolean"],
    ),
    (
        "![camera]\nposition = [0, 0, 1]\ntarget = [0, 0, 1]  # <-",
        "camera.target",
        ["target equals position"],
    ),
    (
        "![camera]\nposition = [0, 0, 1]\ntarget = [0, 0, 0]\nup = [0, 0, 0]  # <-",
        "camera.up",
        ["zero vector"],
    ),
    (
        "![camera]\nposition = [0, 0, 1]\ntarget = [0, 0, 0]\nresolution = [640.0, 480]  # <-",
        "camera.resolution[0]",
        ["got a float (640)", "an integer in [1, 16384]"],
    ),
    (
        "![camera]\nposition = [0, 0, 1]\ntarget = [0, 0, 0]\nresolution = [9999999999999999999999, 1]  # <-",
        "camera.resolution[0]",
        ["out of range"],
    ),
    (
        "![camera]\nposition = [1e300, 0, 1]  # <-\ntarget = [0, 0, 0]",
        "camera.position[0]",
        ["1e+300 is too large", "magnitude <= 1e+15"],  # positions: scene_check.MAX_POSITION
    ),
    ("[lights]  # <-\nposition = [0, 0, 0]", "lights", ["got a table", "an array of tables [[lights]]"]),
    (
        "[[lights]]\nposition = [0, 0, 0]\nintensity = inf  # <-",
        "lights[0].intensity",
        ["inf is not a finite"],
    ),
    (
        "[[lights]]\nposition = [0, 0, 0]\ncolor = [1, -1, 1]  # <-",
        "lights[0].color[1]",
        ["-1 is out of range"],
    ),
    (
        "[materials.red]\ncolor = [1.2, 0, 0]  # <-",
        "materials.red.color[0]",
        ["1.2 is out of range", "in [0, 1]"],
    ),
    ("[materials.red]  # <-\nspecular = 8.0", "materials.red", ["missing key 'color'"]),
    (
        "[materials.red]\ncolor = [1, 0, 0]\nspecular = 0.5  # <-",
        "materials.red.specular",
        ["expected a number >= 1"],
    ),
    (
        "[materials.red]\ncolor = [1, 0, 0]\nsss = { color = [1, 1, 1] }  # <-",
        "materials.red.sss",
        ["missing key 'density'"],
    ),
    (
        '[materials."a b"]\ncolor = [1, 0, 0]\nsss = { color = [1, 1, 1], density = 0 }  # <-',
        'materials."a b".sss.density',
        ["0 is out of range", "a number > 0"],
    ),
    (
        "[materials.red]\ncolor = [1, 0, 0]\nsss = { color = [1, 1, 1], density = 1, distorsion = 1 }  # <-",
        "materials.red.sss.distorsion",
        ["did you mean 'distortion'?"],
    ),
    ("[[objects]]  # <-\nshape = { sphere = { radius = 1 } }", "objects[0]", ["missing key 'material'"]),
    ("[[objects]]  # <-\nmaterial = 'stone'", "objects[0]", ["exactly one of 'shape' and 'mesh'"]),
    (
        O + "shape = { sphere = { radius = 1 } }\nmesh = 'assets/tetra.obj'  # <-",
        "objects[0].mesh",
        ["exactly one of 'shape' and 'mesh'"],
    ),
    (
        O + "shape = { sphere = { radius = 1 } }\nfield = { cell = 1 }  # <-",
        "objects[0].field",
        ["only to mesh objects"],
    ),
    (
        O + "mesh = 'assets/tetra.obj'\nfield = { cell = 1, resolution = 8 }  # <-",
        "objects[0].field.cell",
        ["either 'resolution' or 'cell'"],
    ),
    (
        O + "mesh = 'assets/tetra.obj'\nfield = { resolution = 4 }  # <-",
        "objects[0].field.resolution",
        ["4 is out of range", "an integer in [8, 1024]"],
    ),
    (
        O + "mesh = 'assets/tetra.obj'\n[objects.field]\nprecision = 'double'  # <-",
        "objects[0].field.precision",
        ["unknown value 'double'", "expected one of: float, half"],
    ),
    (
        O + "mesh = 'assets/tetra.obj'\nfield = { border = 0 }  # <-",
        "objects[0].field.border",
        ["an integer in [1, 16]"],
    ),
    (
        O + "mesh = 'full.toml'  # <-",
        "objects[0].mesh",
        ["unsupported mesh format '.toml'", ".obj, .off, .ply"],
    ),
    (O + "mesh = 'assets'  # <-", "objects[0].mesh", ["is not a regular file"]),
    (
        "[[objects]]\nmaterial = 'nope'  # <-\nshape = { sphere = { radius = 1 } }",
        "objects[0].material",
        ["unknown material 'nope'", "one of: marble, stone"],
    ),
    (
        "[[objects]]\nname = 'a'\nmaterial = 'stone'\nshape = { sphere = { radius = 1 } }\n"
        "[[objects]]\nname = 'a'  # <-\nmaterial = 'stone'\nshape = { sphere = { radius = 1 } }",
        "objects[1].name",
        ["duplicate object name 'a' (also objects[0])"],
    ),
    (
        "[[objects]]\nname = 'object1'\nmaterial = 'stone'\nshape = { sphere = { radius = 1 } }\n"
        "[[objects]]  # <-\nmaterial = 'stone'\nshape = { sphere = { radius = 1 } }",
        "objects[1].name",
        ["duplicate object name 'object1'"],
    ),
    (
        O + "positon = [0, 0, 0]  # <-\nshape = { sphere = { radius = 1 } }",
        "objects[0].positon",
        ["unknown key (did you mean 'position'?)", "field, material, mesh, name"],
    ),
    (
        O + "scale = 0  # <-\nshape = { sphere = { radius = 1 } }",
        "objects[0].scale",
        ["0 is out of range"],
    ),
    # shapes
    (
        O + "shape = { box = {} }  # <-",
        "objects[0].shape.box",
        ["missing parameter 'size'"],
    ),
    (
        O + "shape = { sphere = { radius = 1, center = [0, 0, 0] } }  # <-",
        "objects[0].shape.sphere.center",
        ["unknown parameter of sphere", "expected one of: radius"],
    ),
    (
        O + "shape = { sphere = 1.0 }  # <-",
        "objects[0].shape.sphere",
        ["got a float (1)", "a table of parameters: radius"],
    ),
    (
        O + "shape = { round_box = { size = [2, 1, 4], radius = 0.6 } }  # <-",
        "objects[0].shape.round_box.radius",
        ["more than half the smallest size 1", "a radius in [0, 0.5]"],
    ),
    (
        O + "shape = { plane = { normal = [0, 0, 0], offset = 1 } }  # <-",
        "objects[0].shape.plane.normal",
        ["the normal is zero"],
    ),
    (
        O + "shape = { cone = { angle = 90, height = 1 } }  # <-",
        "objects[0].shape.cone.angle",
        ["90 is out of range", "in (0, 90)"],
    ),
    (
        O + "shape = { tri_prism = { size = [1, 2, 3] } }  # <-",
        "objects[0].shape.tri_prism.size",
        ["got 3 numbers", "[width, depth]"],
    ),
    (
        O + "shape = { box = { size = [1, 1, 1e-9] } }  # <-",
        "objects[0].shape.box.size[2]",
        ["1e-09 is too small", ">= 1e-06"],
    ),
    (
        O + "shape = { sphere = { radius = 1 }, box = { size = [1, 1, 1] } }  # <-",
        "objects[0].shape.box",
        ["unknown key beside the primitive"],
    ),
    (O + "shape = {}  # <-", "objects[0].shape", ["empty shape table"]),
    (
        O + "shape = 'sphere'  # <-",
        "objects[0].shape",
        ["got a string ('sphere')", "a shape table"],
    ),
    (
        O + "[objects.shape]\nop = 'unoin'  # <-\nchildren = [{ sphere = { radius = 1 } }]",
        "objects[0].shape.op",
        ["unknown operator 'unoin' (did you mean 'union'?)", "smooth_union, subtract"],
    ),
    (
        O + "[objects.shape]  # <-\nop = 'smooth_union'\nchildren = [{ sphere = { radius = 1 } }]",
        "objects[0].shape",
        ["missing key 'k'"],
    ),
    (
        O + "[objects.shape]\nop = 'union'\nk = 1  # <-\nchildren = [{ sphere = { radius = 1 } }]",
        "objects[0].shape.k",
        ["'k' applies only to smooth operators"],
    ),
    (
        O + "[objects.shape]\nop = 'smooth_union'\nk = 0  # <-\nchildren = [{ sphere = { radius = 1 } }]",
        "objects[0].shape.k",
        ["0 is out of range"],
    ),
    (
        O + "[objects.shape]\nop = 'subtract'\nchildren = [{ sphere = { radius = 1 } }]  # <-",
        "objects[0].shape.children",
        ["subtract takes 'a' and 'b'"],
    ),
    (
        O + "[objects.shape]\nop = 'union'\nchildren = []  # <-",
        "objects[0].shape.children",
        ["got an empty array", "one or more shapes"],
    ),
    (
        O + "[objects.shape]\nop = 'union'\na = { sphere = { radius = 1 } }  # <-\n"
        "children = [{ sphere = { radius = 1 } }]",
        "objects[0].shape.a",
        ["either 'a' and 'b' or 'children'"],
    ),
    (
        O + "[objects.shape]  # <-\nop = 'subtract'\na = { sphere = { radius = 1 } }",
        "objects[0].shape",
        ["missing key 'b' of subtract"],
    ),
    (
        O + "shape = { op = 'union', a = { sphere = { radius = 1 } }, c = 1 }  # <-",
        "objects[0].shape.c",
        ["unknown key in an operator", "a, b, children, k, op"],
    ),
    (
        O + "shape = { repeat = { period = [1, 1, 1] } }  # <-",
        "objects[0].shape",
        ["missing key 'shape' (what to repeat)"],
    ),
    (
        O + "[objects.shape]\nrepeat = { period = [1, -1, 1] }  # <-\nshape = { sphere = { radius = 0.2 } }",
        "objects[0].shape.repeat.period[1]",
        ["-1 is out of range", ">= 0"],
    ),
    (
        O + "[objects.shape]\nrepeat = { period = [1, 1, 1], count = [1, 1.5, 1] }  # <-\n"
        "shape = { sphere = { radius = 0.2 } }",
        "objects[0].shape.repeat.count[1]",
        ["got a float (1.5)", "an integer in [0, 10000]"],
    ),
    (
        O + "[objects.shape]\nrepeat = { periode = [1, 1, 1] }  # <-\nshape = { sphere = { radius = 0.2 } }",
        "objects[0].shape.repeat.periode",
        ["did you mean 'period'?"],
    ),
    (
        O + "shape = { shape = { sphere = { radius = 1 } } }  # <-",
        "objects[0].shape",
        ["needs at least one of translate, rotate, scale"],
    ),
    (
        O + "shape = { scale = -2, shape = { sphere = { radius = 1 } } }  # <-",
        "objects[0].shape.scale",
        ["-2 is out of range"],
    ),
    (
        O + "shape = { translate = [1, 2, 3], rotation = [0, 0, 0], "
        "shape = { sphere = { radius = 1 } } }  # <-",
        "objects[0].shape.rotation",
        ["unknown key in a transform (did you mean 'rotate'?)"],
    ),
    # deep places: an array-of-tables element's sub-table, three levels down
    (
        O + "shape = { sphere = { radius = 1 } }\n" + O + "[objects.shape]\nop = 'smooth_subtract'\nk = 0.1\n"
        "a = { box = { size = [1, 1, 1] } }\n[objects.shape.b]\nop = 'intersect'\n"
        "a = { sphere = { radius = 1 } }\nb = { scale = 2.0, shape = { sphere = { radius = -0.4 } } }  # <-",
        "objects[1].shape.b.b.shape.sphere.radius",
        ["-0.4 is out of range"],
    ),
    # settings: kept raw, but keys are identifiers and values finite scalars or arrays
    ("[settings]\n'max steps' = 3  # <-", 'settings."max steps"', ["is not an identifier"]),
    ("[settings.trace]\nepsilon = nan  # <-", "settings.trace.epsilon", ["nan is not a finite number"]),
    ("[settings]\nwhen = 1979-05-27  # <-", "settings.when", ["got a date/time"]),
    ("[settings]\nlist = [{ a = 1 }]  # <-", "settings.list[0]", ["got a table"]),
    ("[sky]\nzenit = [1, 1, 1]  # <-", "sky.zenit", ["did you mean 'zenith'?", "ground, horizon, zenith"]),
]


@pytest.mark.parametrize(("snippet", "place", "phrases"), CASES, ids=[c[1] for c in CASES])
def test_bad_content(snippet, place, phrases):
    text = snippet[1:] if snippet.startswith("!") else HEAD + snippet
    label = str(DATA / "case.toml")  # not a file: only names it and anchors relative mesh paths
    e = fails(Scene.loads, text, label)
    lines = [i + 1 for i, s in enumerate(text.split("\n")) if "# <-" in s]
    head = f"{label}:{lines[0]}: {place}: " if lines else f"{label}: {place}: "
    assert str(e).startswith(head), str(e)
    assert e.place == place
    for ph in phrases:
        assert ph in str(e), str(e)


def test_from_dict_errors_have_no_line():
    e = fails(Scene.from_dict, [1, 2])
    assert str(e) == "<scene>: got an array of 2; expected a table of scene tables"
    e = fails(Scene.from_dict, {"camera": {"position": [0, 0, 1], "target": [0, 0, 0], 3: 1}})
    assert str(e) == "<scene>: camera: key 3 is not a string; expected string keys"
    e = fails(Scene.from_dict, {"camera": {"position": [0, 0, 1], "target": [0, 0, 0], "fov": 180}}, "x.toml")
    assert str(e) == "x.toml: camera.fov: 180 is out of range; expected a number in (0, 180)"


def _camera() -> dict:
    return {"position": [0, 0, 5], "target": [0, 0, 0]}


def test_depth_and_node_limits():
    shape: dict = {"sphere": {"radius": 1.0}}
    for _ in range(MAX_DEPTH - 1):
        shape = {"scale": 1.0, "shape": shape}
    scene = {"camera": _camera(), "materials": {"m": {"color": [1, 1, 1]}}, "objects": [{"material": "m"}]}
    scene["objects"][0]["shape"] = shape
    assert isinstance(Scene.from_dict(scene).objects[0].shape, Transform)
    scene["objects"][0]["shape"] = {"translate": [0, 0, 0], "shape": shape}
    e = fails(Scene.from_dict, scene)
    assert f"nested deeper than {MAX_DEPTH} levels" in str(e)
    assert e.place == "objects[0].shape" + ".shape" * MAX_DEPTH
    kids = [{"sphere": {"radius": 1.0}}] * MAX_NODES
    scene["objects"][0]["shape"] = {"op": "union", "children": kids}
    e = fails(Scene.from_dict, scene)
    assert e.place == f"objects[0].shape.children[{MAX_NODES - 1}]" and f"more than {MAX_NODES} nodes" in str(
        e
    )
    scene["objects"][0]["shape"] = {"op": "union", "children": kids[:-1]}
    assert len(Scene.from_dict(scene).objects[0].shape.children) == MAX_NODES - 1


def test_object_and_light_counts():
    e = fails(Scene.from_dict, {"camera": _camera(), "objects": [{}] * 65536})
    assert str(e) == "<scene>: objects: 65536 entries is too many; expected at most 65535"
    e = fails(Scene.from_dict, {"camera": _camera(), "lights": [{}] * 1025})
    assert "at most 1024" in str(e)


# -- the locator -------------------------------------------------------------------------------------------
def test_locator_follows_headers_arrays_and_strings():
    text = (
        "# [[objects]] in a comment\n"  # 1
        'title = "a # not a comment ] [x]"\n'  # 2
        "[[objects]]\n"  # 3
        "name = '''multi\n"  # 4
        "line = 1 [[objects]]'''\n"  # 5
        "[[objects]]\n"  # 6
        "shape.op = 'union'\n"  # 7
        "shape.children = [\n"  # 8
        "  { sphere = { radius = 1 } },  # one\n"  # 9
        '  { "box" = { size = [1, 2, 3] } },\n'  # 10
        "]\n"  # 11
        "[objects.field]\n"  # 12
        "cell = 0.5\n"  # 13
    )
    found = locate_keys(text)
    assert found[("title",)] == 2
    assert found[("objects", 0, "name")] == 4
    assert ("objects", 0, "line") not in found
    assert found[("objects", 1)] == 6
    assert found[("objects", 1, "shape", "op")] == 7
    assert found[("objects", 1, "shape", "children", 0, "sphere", "radius")] == 9
    assert found[("objects", 1, "shape", "children", 1, "box", "size", 2)] == 10
    assert found[("objects", 1, "field", "cell")] == 13


def test_deep_nesting_is_a_scene_error():
    e = fails(Scene.loads, "a = " + "[" * 5000 + "]" * 5000, "deep.toml")
    assert str(e) == "deep.toml: invalid TOML: arrays or tables nested too deeply"
    e = fails(Scene.loads, HEAD + "[settings]\nx = " + "[" * 300 + "]" * 300, "deep.toml")
    assert str(e).startswith("deep.toml:11: settings.x") and "got an array of 1" in str(e)


def test_locator_gives_up_quietly_on_text_it_does_not_follow():
    assert locate_keys("a = 1\n= broken") == {("a",): 1}


# -- fuzzing: whatever comes in, only SceneError comes out ------------------------------------------------
# CLSDF_FUZZ_EXAMPLES=20000 for a deep run; the default keeps the suite fast
FUZZ = int(os.environ.get("CLSDF_FUZZ_EXAMPLES", "200"))
_WORDS = sorted(
    {
        "camera",
        "lights",
        "materials",
        "objects",
        "sky",
        "settings",
        "position",
        "target",
        "up",
        "fov",
        "resolution",
    }
    | {
        "color",
        "intensity",
        "radius",
        "specular",
        "sss",
        "density",
        "name",
        "material",
        "shape",
        "mesh",
        "field",
    }
    | {"op", "k", "a", "b", "children", "repeat", "period", "count", "translate", "rotate", "scale", "cell"}
    | set(PRIMITIVES)
    | set(OPS)
    | {"m", "size", "normal", "offset", "major", "minor", "angle", "height", "radii", "border", "precision"}
)
_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, 2, 0.5, -1, 64, "m", "union", "half", "assets/tetra.obj", "sphere"]),
    st.text(max_size=5),
)
_values = st.recursive(
    _scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(st.sampled_from(_WORDS), st.text(max_size=3)), inner, max_size=4),
    ),
    max_leaves=25,
)


def _valid_enough(d: dict) -> dict:
    # give the fuzzer a valid camera and material often, so it gets past them into objects and shapes
    base = {"camera": _camera(), "materials": {"m": {"color": [0.5, 0.5, 0.5]}}}
    return base | d


@settings(max_examples=FUZZ, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.one_of(
        _values,
        st.dictionaries(st.sampled_from(_WORDS), _values, max_size=4).map(_valid_enough),
        st.lists(st.dictionaries(st.sampled_from(_WORDS), _values, max_size=5), max_size=3).map(
            lambda objs: _valid_enough({"objects": [{"material": "m"} | o for o in objs]})
        ),
    )
)
def test_fuzz_from_dict_raises_only_scene_error(data):
    try:
        s = Scene.from_dict(data, path=DATA / "fuzz.toml")
    except SceneError as e:
        assert "\n" not in str(e) and str(e).startswith(str(DATA / "fuzz.toml"))
    else:
        hash(s)
        for o in s.objects:
            for n in walk(o.shape) if o.shape else ():
                assert not isinstance(n, Prim) or all(
                    math.isfinite(x) for _, v in n.params for x in np.ravel(v)
                )


_FULL = (DATA / "full.toml").read_text()


@settings(max_examples=FUZZ // 2, deadline=None)
@given(
    st.integers(0, len(_FULL) - 1),
    st.integers(0, 8),
    st.sampled_from(["", "[", "]", "=", "'", "-", "x", "\n"]),
)
def test_fuzz_edited_text_raises_only_scene_error(at, cut, insert):
    text = _FULL[:at] + insert + _FULL[at + cut :]
    try:
        Scene.loads(text, DATA / "full.toml")
    except SceneError as e:
        assert "\n" not in str(e)


def test_scene_is_a_frozen_value():
    s = Scene.load(DATA / "full.toml")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.camera = None  # type: ignore[misc]
    assert {s: 1}[Scene.load(DATA / "full.toml")] == 1


@pytest.mark.parametrize("off", [1e7, 1e9, 1e12])
def test_positions_far_from_the_origin(off):
    """Positions (camera, target, lights, objects, animation keys) load at any magnitude up to
    scene_check.MAX_POSITION, exactly as float64; sizes keep the float32 kernels' MAX_ABS. The images are
    checked in tests/test_extremes.py (test_large_coordinates)."""
    text = f"""
[camera]
position = [{off!r}, {off + 1.5!r}, {off + 6.0!r}]
target = [{off!r}, {off + 0.5!r}, {off!r}]
[[lights]]
position = [{off + 2.0!r}, {off + 5.0!r}, {off + 4.0!r}]
[materials.m]
color = [0.8, 0.8, 0.8]
[[objects]]
material = "m"
position = [{off - 0.8!r}, {off + 0.7!r}, {off!r}]
shape = {{ sphere = {{ radius = 0.7 }} }}
animation = [{{ frame = 0, position = [{off!r}, {off!r}, {off!r}] }}, {{ frame = 4, position = [{off + 1.0!r}, {off!r}, {off!r}] }}]
"""
    sc = Scene.loads(text, "far.toml")
    assert sc.camera.position == (off, off + 1.5, off + 6.0)
    assert sc.lights[0].position == (off + 2.0, off + 5.0, off + 4.0)
    assert sc.objects[0].position == (off - 0.8, off + 0.7, off)
    assert sc.objects[0].animation[1].get("position") == (off + 1.0, off, off)
    big = text.replace("radius = 0.7", f"radius = {off!r}")
    with pytest.raises(SceneError, match=r"radius: .* is too large; expected a magnitude <= 1e\+06"):
        Scene.loads(big, "far.toml")
