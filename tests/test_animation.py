"""Animation: keyframes in scene files (checked like the rest of the file), interpolation against scipy's
rotations, and the API that moves objects and the camera between frames (equal to a fresh renderer)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from clsdf.animation import euler_matrix, matrix_euler, sample, scene_at
from clsdf.errors import UserError
from clsdf.render import Renderer
from clsdf.scene import Scene, SceneError
from clsdf.transform import rotation_matrix
from tests.conftest import REPO

BASE = """
[camera]
position = [0, 0, 5]
target = [0, 0, 0]
resolution = [24, 16]
[materials.m]
color = [0.8, 0.8, 0.8]

[[objects]]
name = "ball"
material = "m"
shape = {{ sphere = {{ radius = 1 }} }}
position = [0, 0, 0]
{obj}

[timeline]
{cam}
{extra}
"""


def _load(cam="", obj="", extra=""):
    return Scene.loads(BASE.format(cam=cam, obj=obj, extra=extra), "anim.toml")


def test_keys_timeline_and_holds():
    sc = _load(
        cam="camera = [{ frame = 0, position = [0, 0, 5] }, { frame = 10, position = [2, 0, 5], fov = 30 }]",
        obj='animation = [{ frame = 2, position = [0, 0, 0], interpolation = "smooth" },'
        " { frame = 6, position = [4, 0, 0], rotation = [0, 90, 0] }]",
        extra="fps = 30\nframes = [1, 12]",
    )
    assert sc.timeline.fps == 30.0 and list(sc.timeline.frames) == list(range(1, 13))
    assert [k.frame for k in sc.objects[0].animation] == [2.0, 6.0]
    at = scene_at(sc, 4.0)  # halfway, smoothstep(1/2) = 1/2
    assert np.allclose(at.objects[0].position, [2.0, 0.0, 0.0])
    at = scene_at(sc, 3.0)  # smoothstep(1/4) = 0.15625
    assert np.allclose(at.objects[0].position, [4 * 0.15625, 0.0, 0.0])
    # A track with one key holds it everywhere; before the first and after the last key, the ends hold.
    assert np.allclose(scene_at(sc, 0.0).objects[0].rotation, [0.0, 90.0, 0.0])
    assert np.allclose(scene_at(sc, -5.0).objects[0].position, [0, 0, 0])
    assert np.allclose(scene_at(sc, 99.0).objects[0].position, [4, 0, 0])
    cam = scene_at(sc, 5.0).camera
    assert np.allclose(cam.position, [1.0, 0.0, 5.0]) and cam.fov == 30.0  # fov has one key: it holds
    assert scene_at(sc, 5.0).camera.target == sc.camera.target  # no target keys: the static value
    # Scale interpolates geometrically: halfway from 1 to 4 is 2.
    sc2 = _load(obj="animation = [{ frame = 0, scale = 1 }, { frame = 2, scale = 4 }]")
    assert scene_at(sc2, 1.0).objects[0].scale == pytest.approx(2.0)
    assert _load().timeline.frames == range(0, 1) and _load().objects[0].animation == ()
    assert _load().camera.animation == ()
    assert Scene.loads(BASE.split("[timeline]")[0].format(obj=""), "still.toml").timeline is None


def test_slerp_matches_scipy():
    rng = np.random.default_rng(3)
    for _ in range(20):
        a, b = rng.uniform(-170, 170, 3), rng.uniform(-170, 170, 3)
        ta, tb = ([float(x) for x in v] for v in (a, b))
        keys = _load(obj=f"animation = [{{ frame = 0, rotation = {ta} }}, {{ frame = 1, rotation = {tb} }}]")
        k = keys.objects[0].animation
        ref = Slerp([0, 1], Rotation.from_euler("xyz", [a, b], degrees=True))
        for u in (0.0, 0.3, 0.5, 0.9):
            got = euler_matrix(sample(k, "rotation", u, None))
            assert np.allclose(got, ref([u]).as_matrix()[0], atol=1e-9)


def test_euler_round_trip_and_convention():
    rng = np.random.default_rng(1)
    for e in [*rng.uniform(-179, 179, (50, 3)), (10, 90, 20), (0, -90, 45)]:
        r = euler_matrix(e)
        assert np.allclose(r, rotation_matrix(e))  # the code generator's convention
        assert np.allclose(r, Rotation.from_euler("xyz", e, degrees=True).as_matrix())
        assert np.allclose(euler_matrix(matrix_euler(r)), r, atol=1e-9)


@pytest.mark.parametrize(
    ("cam", "obj", "extra", "place", "expect"),
    [
        (
            "",
            "animation = [{ frame = 0, positon = [1, 0, 0] }]",
            "",
            "objects[0].animation[0].positon",
            "did you mean 'position'",
        ),
        (
            "",
            "animation = [{ frame = 3, scale = 2 }, { frame = 1, scale = 1 }]",
            "",
            "objects[0].animation[1].frame",
            "increasing frame order",
        ),
        (
            "",
            'animation = [{ frame = 0, scale = 2, interpolation = "cubic" }]',
            "",
            "objects[0].animation[0].interpolation",
            "linear, smooth",
        ),
        ("", "animation = [{ frame = 0 }]", "", "objects[0].animation[0]", "sets nothing"),
        ("", "animation = [{ frame = 0, scale = 0 }]", "", "objects[0].animation[0].scale", "out of range"),
        ("", "animation = 3", "", "objects[0].animation", "not an array"),
        (
            "camera = [{ frame = 0, rotation = [1, 2, 3] }]",
            "",
            "",
            "timeline.camera[0].rotation",
            "unknown key",
        ),
        ("", "", "frames = [5, 2]", "timeline.frames", "before the first"),
        ("", "", "fps = 0", "timeline.fps", "out of range"),
    ],
)
def test_bad_animation(cam, obj, extra, place, expect):
    with pytest.raises(SceneError) as e:
        _load(cam, obj, extra)
    msg = str(e.value)
    assert isinstance(e.value, ValueError) and "\n" not in msg
    assert msg.startswith("anim.toml:") and place in msg and expect in msg, msg


def test_set_transform_and_camera_equal_a_fresh_renderer(device):
    sc = _load()
    r = Renderer(sc, device=device)
    r.render(("color",))
    r.set_transform(0, position=[0.4, -0.2, 0.3], rotation=[10, 20, 30], scale=0.7)
    r.set_camera(position=[0.5, 0.5, 4.5], fov=50.0)
    moved = r.render(("color", "depth", "id")).aovs
    fresh_scene = sc.with_camera(position=(0.5, 0.5, 4.5), fov=50.0)
    o = fresh_scene.objects[0]
    import dataclasses

    fresh_scene = dataclasses.replace(
        fresh_scene,
        objects=(dataclasses.replace(o, position=(0.4, -0.2, 0.3), rotation=(10.0, 20.0, 30.0), scale=0.7),),
    )
    fresh = Renderer(fresh_scene, device=device).render(("color", "depth", "id")).aovs
    # The moved renderer keeps its scene code's anchor (the first camera position) and adds the camera's
    # offset in float32; the fresh one is anchored at the camera: depths agree to float rounding.
    assert not np.array_equal(r.anchor, r.cam_origin)
    assert np.array_equal(moved["id"], fresh["id"])
    assert np.array_equal(np.isfinite(moved["depth"]), np.isfinite(fresh["depth"]))
    hit = np.isfinite(fresh["depth"])
    np.testing.assert_allclose(moved["depth"][hit], fresh["depth"][hit], rtol=2e-6)


def test_mesh_instances_move_without_rebuilding(device, tmp_path, monkeypatch):
    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path))
    from tests.util import scene

    mesh = str(REPO / "tests" / "data" / "scenes" / "assets" / "tetra.obj")
    sc = scene(
        [{"mesh": mesh, "field": {"resolution": 16}, "position": [0.0, 0.0, 0.0], "scale": 0.8}],
        camera={"resolution": [24, 16]},
    )
    r = Renderer(sc, device=device)
    d0 = r.render(("depth",)).aovs["depth"]
    trace_prog = r.trace.program
    r.set_transform(0, position=[0.3, 0.1, 0.0])
    d1 = r.render(("depth",)).aovs["depth"]
    assert r.trace.program is trace_prog  # no analytic code: same program, new instance table
    assert not np.array_equal(d0, d1)
    import dataclasses

    moved = dataclasses.replace(sc, objects=(dataclasses.replace(sc.objects[0], position=(0.3, 0.1, 0.0)),))
    assert np.array_equal(Renderer(moved, device=device).render(("depth",)).aovs["depth"], d1)


def test_bad_moves(device):
    r = Renderer(_load(), device=device)
    with pytest.raises(UserError, match="expected 0 to 0"):
        r.set_transform(3, position=[0, 0, 0])
    with pytest.raises(UserError, match="above 0"):
        r.set_transform(0, scale=0.0)
    with pytest.raises(UserError, match="three finite numbers"):
        r.set_transform(0, position=[0, float("nan"), 0])
    with pytest.raises(UserError, match="up vector"):
        r.set_camera(position=[0, 5, 0], target=[0, 0, 0])
