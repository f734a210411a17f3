"""trace: depth, normals and IDs against analytic ray intersections, in both kernel forms."""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.render import Renderer
from clsdf.settings import Settings
from tests.util import scene


def _render(sc, dev, **settings):
    r = Renderer(sc, device=dev, settings=Settings.build(overrides=settings))
    return r, r.render(("depth", "normal", "id", "steps"))


def _sphere_hits(rays, cam_pos, center, radius):
    """Exact ray-sphere intersection (float64): t (nan on miss), normals, and closest approach of the ray."""
    oc = cam_pos - center
    b = rays @ oc
    c = oc @ oc - radius * radius
    disc = b * b - c
    t = -b - np.sqrt(np.maximum(disc, 0))
    t = np.where(disc >= 0, t, np.nan)
    p = cam_pos + rays * t[..., None]
    n = (p - center) / radius
    # Distance from the centre to the ray line, minus the radius: how far a miss passes from the surface.
    approach = np.sqrt(np.maximum(c + radius * radius - b * b, 0)) - radius
    return t, n, approach


@pytest.mark.parametrize("size", [(1, 1), (7, 5), (33, 17), (40, 24)])
def test_sphere_depth_normal(dev, size):
    w, h = size
    sc = scene(
        [{"shape": {"sphere": {"radius": 1.0}}, "position": [0.2, -0.1, 0.0]}],
        camera={"resolution": [w, h], "fov": 35.0},
    )
    r, f = _render(sc, dev)
    cam = r.camera()
    rays = cam.rays()
    t, n, approach = _sphere_hits(rays, cam.position, np.array([0.2, -0.1, 0.0]), 1.0)
    depth = f.aovs["depth"]
    hit = depth >= 0
    truth = np.isfinite(t)
    fp = cam.footprint
    # Hit/miss may differ only where the ray passes within a few pixel footprints of the silhouette.
    near_sil = np.abs(approach) < 4 * fp * np.linalg.norm(cam.position)
    assert not np.any((hit != truth) & ~near_sil)
    both = hit & truth
    cosang = np.abs(np.sum(-rays * n, -1))
    ok = both & (cosang > 0.2)
    if ok.any():
        eps = 0.5 * fp * t[ok]
        err = np.abs(depth[ok] - t[ok])
        assert np.all(err <= eps / cosang[ok] + 2e-5), err.max()
        # The difference step is half a pixel footprint: normals are sharp only where that is small against
        # the radius (a 1x1 image has a footprint of 0.6 rad).
        fine = ok & (0.5 * fp * np.nan_to_num(t) < 0.02)
        dots = np.sum(f.aovs["normal"][fine] * n[fine], -1)
        if fine.any():
            assert np.degrees(np.arccos(np.clip(dots, -1, 1))).max() < 0.5
    assert np.all(f.aovs["id"][hit] == 0)
    assert np.all(f.aovs["id"][~hit] == 255)
    assert np.all(f.aovs["depth"][~hit] == -1.0)


def test_box_and_plane(dev):
    # A box resting on a plane, seen from above at an angle; every pixel sees one of them.
    sc = scene(
        [
            {"shape": {"box": {"size": [2.0, 1.0, 2.0]}}, "position": [0.0, 0.5, 0.0]},
            {"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": 0.0}}},
        ],
        camera={"position": [3.0, 4.0, 5.0], "target": [0.0, 0.3, 0.0], "resolution": [40, 30]},
        settings={"trace.far": 200.0},
    )
    r, f = _render(sc, dev, **{"trace.far": 200.0})
    cam = r.camera()
    rays = cam.rays()
    o = cam.position
    # Ray-box slab test (float64) for the box [-1,1]x[0,1]x[-1,1], ray-plane y=0.
    lo, hi = np.array([-1.0, 0.0, -1.0]), np.array([1.0, 1.0, 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / rays, (hi - o) / rays
    tn = np.max(np.minimum(t1, t2), -1)
    tf = np.min(np.maximum(t1, t2), -1)
    tbox = np.where((tn <= tf) & (tf > 0), tn, np.inf)
    tplane = np.where(rays[..., 1] < 0, -o[1] / rays[..., 1], np.inf)
    t = np.minimum(tbox, tplane)
    depth = f.aovs["depth"]
    assert np.all(depth > 0)
    ids = f.aovs["id"]
    want_id = np.where(tbox <= tplane, 0, 1)
    # IDs agree except on the box silhouette and along its bottom edge (where both are within epsilon).
    p_hit = o + rays * t[..., None]
    edge = (np.abs(p_hit[..., 1]) < 0.05) | (np.abs(tbox - tplane) < 0.05) | ~np.isfinite(tbox)
    mism = (ids != want_id) & ~edge
    assert mism.sum() <= 0.02 * ids.size
    rel = np.abs(depth - t) / t
    interior = ~edge & (ids == want_id)
    # The ray stops within hit_epsilon x footprint x t of the surface: along the ray that is 1/cos more.
    on_plane = interior & (want_id == 1)
    cos_plane = np.abs(rays[..., 1])
    assert np.all(rel[on_plane] <= 0.5 * cam.footprint / cos_plane[on_plane] + 1e-4)
    # Normals: box faces are axis-aligned, the plane points up.
    nrm = f.aovs["normal"]
    up = interior & (want_id == 1)
    assert np.all(nrm[up][:, 1] > 0.999)


def test_packet_equals_scalar(device, scalar_device):
    """The 4x4 float16 packets and the one-ray form trace the same rays to the same result."""
    sc = scene(
        [
            {"shape": {"torus": {"major": 1.0, "minor": 0.3}}, "rotation": [60.0, 0.0, 0.0]},
            {"shape": {"box": {"size": [0.5, 0.5, 0.5]}}, "position": [1.2, 0.5, 0.0]},
        ],
        camera={"resolution": [37, 21]},
    )
    _, a = _render(sc, device)
    _, b = _render(sc, scalar_device)
    assert np.array_equal(a.aovs["depth"] >= 0, b.aovs["depth"] >= 0)
    hit = a.aovs["depth"] >= 0
    np.testing.assert_allclose(a.aovs["depth"][hit], b.aovs["depth"][hit], rtol=1e-5, atol=1e-6)
    assert np.array_equal(a.aovs["id"], b.aovs["id"])
    assert np.array_equal(a.aovs["steps"], b.aovs["steps"])


def test_step_exhaustion_keeps_best_candidate(device):
    """With very few steps, rays that end near a surface keep their best candidate instead of missing."""
    sc = scene([{"shape": {"sphere": {"radius": 1.0}}}], camera={"resolution": [24, 24]})
    _, full = _render(sc, device)
    _, few = _render(sc, device, **{"trace.max_steps": 6, "trace.fallback_epsilon": 1000.0})
    _, none = _render(sc, device, **{"trace.max_steps": 6, "trace.fallback_epsilon": 0.0})
    hit_full = full.aovs["depth"] >= 0
    assert (few.aovs["depth"] >= 0).sum() >= (none.aovs["depth"] >= 0).sum()
    assert np.all(few.aovs["steps"] <= 6)
    # The fallback recovers the hits that ran out of steps.
    assert ((few.aovs["depth"] >= 0) & hit_full).sum() >= 0.98 * hit_full.sum()


@pytest.mark.parametrize(
    "normal, level",
    [
        ("central", "culled"),
        ("tetra", "culled"),
        ("forward", "culled"),
        ("forward", "naive"),
        ("forward", "perbox"),
    ],
)
def test_normal_estimators(device, normal, level):
    """Each estimator, and forward differences in each kernel that takes normals (trace.cl, naive.cl, and
    trace_box.cl's scalar twin), against the sphere's exact normal."""
    sc = scene([{"shape": {"sphere": {"radius": 1.0}}}], camera={"resolution": [24, 24]})
    r, f = _render(sc, device, **{"trace.normal": normal, "accel.level": level})
    cam = r.camera()
    ok = f.aovs["depth"] >= 0
    # Against the exact gradient at the point the tracer stopped (p / |p| for a sphere at the origin): this
    # isolates the estimator from where along the ray the hit test stopped.
    p = cam.position + cam.rays() * f.aovs["depth"][..., None]
    n = p / np.linalg.norm(p, axis=-1, keepdims=True)
    dots = np.sum(f.aovs["normal"][ok] * n[ok], -1)
    assert ok.sum() > 100
    # Central differences are second order; the tetrahedron's and the forward differences' samples do not
    # cancel the curvature term, so their error grows with h x curvature (here h = 0.06 on a unit sphere:
    # measured 1.86 degrees for the tetrahedron, 2.66 for forward differences, 0.04 central).
    limit = {"central": 0.5, "forward": 3.5, "tetra": 2.5}[normal]
    assert np.degrees(np.arccos(np.clip(dots, -1, 1))).max() < limit


def test_relaxation_same_surface(device):
    sc = scene(
        [
            {"shape": {"sphere": {"radius": 1.0}}},
            {"shape": {"box": {"size": [4, 0.2, 4]}}, "position": [0, -1.2, 0]},
        ],
        camera={"resolution": [32, 24], "position": [0, 1, 5]},
    )
    _, plain = _render(sc, device)
    _, relaxed = _render(sc, device, **{"trace.relax": 1.6})
    a, b = plain.aovs["depth"], relaxed.aovs["depth"]
    both = (a >= 0) & (b >= 0)
    assert both.sum() >= 0.98 * (a >= 0).sum()
    assert np.median(np.abs(a[both] - b[both]) / a[both]) < 1e-3


def test_host_oct_decode_matches_a_float64_decode():
    """clsdf.render.oct_decode (float32) against the octahedral decode in float64, every sign pattern."""
    from clsdf.render import oct_decode

    rng = np.random.default_rng(5)
    q = rng.integers(-32767, 32768, (4000, 2))
    q[:8] = [
        [0, 0],
        [32767, 0],
        [-32767, 0],
        [0, 32767],
        [0, -32767],
        [32767, 32767],
        [-32767, -32767],
        [1, -1],
    ]
    packed = ((q[:, 0] & 0xFFFF) | ((q[:, 1] & 0xFFFF) << 16)).astype(np.uint32)
    ex, ey = q[:, 0] / 32767.0, q[:, 1] / 32767.0
    z = 1.0 - np.abs(ex) - np.abs(ey)
    sx, sy = np.where(ex >= 0, 1.0, -1.0), np.where(ey >= 0, 1.0, -1.0)
    x = np.where(z < 0, (1.0 - np.abs(ey)) * sx, ex)
    y = np.where(z < 0, (1.0 - np.abs(ex)) * sy, ey)
    want = np.stack([x, y, z], -1)
    want /= np.linalg.norm(want, axis=-1, keepdims=True)
    got = oct_decode(packed)
    assert got.dtype == np.float32 and got.shape == (4000, 3)
    np.testing.assert_allclose(got, want, atol=3e-7)


def _start_depths(r) -> np.ndarray:
    """(H, W) the start pass's t of each pixel's tile, read back from the renderer's last frame."""
    import pyopencl as cl

    s = r.trace.read_tile
    tw, th = (r.width + s - 1) // s, (r.height + s - 1) // s
    ts = np.empty(tw * th, np.float32)
    cl.enqueue_copy(r.device.queue, ts, r.trace.start_buffer(r.width, r.height, s))
    r.device.queue.finish()
    return np.repeat(np.repeat(ts.reshape(th, tw), s, 0), s, 1)[: r.height, : r.width]


def _start_scenes():
    from clsdf.scene import Scene
    from tests.conftest import REPO
    from tests.stages.test_tile_cull import random_scene

    inside = scene(
        [
            {"shape": {"sphere": {"radius": 2.0}}},
            {"shape": {"box": {"size": [0.5, 0.5, 0.5]}}, "position": [0, 0, -1]},
        ],
        camera={"position": [0.0, 0.0, 0.5], "target": [0.0, 0.0, -1.0], "resolution": [21, 13]},
    )
    return {
        "room": (Scene.load(REPO / "scenes" / "room.toml"), (97, 55)),
        "random": (random_scene(0, 24, 45, 29), (45, 29)),
        "inside": (inside, (21, 13)),
    }


@pytest.mark.parametrize("name", ["room", "random", "inside"])
def test_start_pass_is_conservative_and_keeps_the_hits(dev, name):
    """trace.start_tile: no ray of a tile hits before the tile's cone-marched start (checked against the
    trace from the camera), and the G-buffer keeps tile culling's agreement (tests/stages/test_tile_cull.py):
    the same IDs but at 0.3 % of pixels (mesh fields: a different step sequence may tunnel through a thin
    part), depths within the hit band; rays start later, so they take fewer steps. The same with the fine
    pass (trace.start_fine, the default: 4x4 tiles going on from their tile's depth), whose starts are at
    least the coarse pass's and whose rays take fewer steps still (on the room and the random scene)."""
    sc, (w, h) = _start_scenes()[name]
    out = {}
    for s, fine in ((0, 0), (8, 0), (16, 0), (32, 0), (8, 1), (16, 1), (32, 1)):
        # Refinement off: the start pass's claim is the march's hit band (refined hits agree far closer, but
        # a grazing ray's refinement depends on where in the band it stopped: tests/test_refine.py).
        over = {"trace.start_tile": s, "trace.start_fine": fine, "trace.refine": 0}
        r = Renderer(
            sc,
            device=dev,
            settings=Settings.build(scene_settings=sc.settings, overrides=over),
            width=w,
            height=h,
        )
        out[s, fine] = (r, r.render(("depth", "normal", "id", "steps")))
        assert r.trace.read_tile == (4 if fine and s else s)
    a = out[0, 0][1].aovs
    hit = a["depth"] >= 0
    fp = out[0, 0][0].camera().footprint
    for s in (8, 16, 32):
        if name != "inside":
            fine, coarse = _start_depths(out[s, 1][0]), _start_depths(out[s, 0][0])
            assert np.all(fine >= coarse), s
            assert np.mean(fine[hit] > coarse[hit]) > 0.3, s
            assert out[s, 1][1].aovs["steps"].mean() < out[s, 0][1].aovs["steps"].mean(), s
    for s, fine in ((8, 0), (16, 0), (32, 0), (8, 1), (16, 1), (32, 1)):
        r, f = out[s, fine]
        b = f.aovs
        start = _start_depths(r)
        assert np.all(start >= 0.0) and np.all(a["depth"][hit] >= start[hit]), s
        if name == "inside":  # d < 0 at the camera: every start is 0 and the frame is the same, bit for bit
            assert np.all(start == 0.0) and all(np.array_equal(a[k], b[k]) for k in a)
            continue
        same = a["id"] == b["id"]
        assert np.mean(~same) <= 0.003, (s, np.mean(~same))
        both = same & hit
        assert np.array_equal(a["depth"][same] < 0, b["depth"][same] < 0)
        tol = 0.5 * fp * a["depth"][both] * 1.05 + 1e-5
        assert np.all(np.abs(a["depth"][both] - b["depth"][both]) <= tol), s
        assert b["steps"].mean() < a["steps"].mean(), s
        assert np.mean(start[hit] / a["depth"][hit]) > 0.2  # the pass does something
