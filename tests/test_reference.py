"""clsdf.reference against closed-form ray intersections: spheres, boxes, planes, a mesh box; and the renderer
measured against it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from clsdf import metrics, reference
from clsdf.render import Renderer
from clsdf.transform import rotation_matrix
from hostsched.camera import camera_frame
from tests.util import scene


def _rays(w=24, h=18, pos=(0.3, 1.2, 3.5), target=(0.0, 0.0, 0.0)):
    cam = camera_frame(pos, target, (0.0, 1.0, 0.0), 45.0, w, h)
    return cam, cam.rays()


def _sphere(o, rays, c, r):
    oc = o - np.asarray(c)
    b = rays @ oc
    disc = b * b - (oc @ oc - r * r)
    t = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    n = (o + rays * t[..., None] - c) / r
    return t, n


def _box(o, rays, center, half, rot_deg):
    """Slab test in the box's frame; t and the outward face normal (world)."""
    rm = rotation_matrix(rot_deg)
    ol = rm.T @ (o - np.asarray(center))
    dl = rays @ rm
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-np.asarray(half) - ol) / dl, (np.asarray(half) - ol) / dl
    tn = np.minimum(t1, t2)
    t_near, axis = tn.max(-1), tn.argmax(-1)
    t_far = np.maximum(t1, t2).min(-1)
    t = np.where((t_near <= t_far) & (t_near > 0), t_near, np.inf)
    nl = np.zeros(rays.shape)
    np.put_along_axis(nl, axis[..., None], -np.sign(np.take_along_axis(dl, axis[..., None], -1)), -1)
    return t, nl @ rm.T


def _check(refd, t, n, ids=None, want_id=None):
    hit = np.isfinite(t)
    assert np.array_equal(refd.depth >= 0, hit)
    assert hit.sum() > 50
    np.testing.assert_allclose(refd.depth[hit], t[hit], rtol=1e-10, atol=1e-10)
    ang = np.degrees(np.arccos(np.clip(np.sum(refd.normal[hit] * n[hit], -1), -1, 1)))
    assert ang.max() < 1e-4
    if want_id is not None:
        assert np.array_equal(refd.id[hit], want_id[hit])
    assert np.all(refd.id[~hit] == reference.ID_MISS)
    assert not refd.unresolved.any()


def test_sphere_scaled_and_translated():
    # radius 0.6 scaled by 1.5: a sphere of radius 0.9 at (0.2, -0.1, 0)
    sc = scene([{"shape": {"sphere": {"radius": 0.6}}, "position": [0.2, -0.1, 0.0], "scale": 1.5}])
    cam, rays = _rays()
    t, n = _sphere(cam.position, rays, np.array([0.2, -0.1, 0.0]), 0.9)
    _check(reference.reference_gbuffer(sc, cam.position, rays, 100.0), t, n)


def test_rotated_box_and_sphere_ids():
    sc = scene(
        [
            {
                "shape": {"box": {"size": [2.0, 1.0, 1.4]}},
                "rotation": [20.0, 35.0, -10.0],
                "position": [-0.6, 0.0, 0.0],
            },
            {"shape": {"sphere": {"radius": 0.7}}, "position": [1.1, 0.3, 0.5]},
        ]
    )
    cam, rays = _rays(32, 20)
    tb, nb = _box(cam.position, rays, [-0.6, 0.0, 0.0], [1.0, 0.5, 0.7], (20.0, 35.0, -10.0))
    ts, ns = _sphere(cam.position, rays, np.array([1.1, 0.3, 0.5]), 0.7)
    near_s = ts < tb
    t = np.minimum(tb, ts)
    n = np.where(near_s[..., None], ns, nb)
    want = np.where(near_s, 1, 0)
    refd = reference.reference_gbuffer(sc, cam.position, rays, 100.0)
    _check(refd, t, n, want_id=want)


def test_plane_and_far():
    sc = scene([{"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": -1.0}}}])
    cam, rays = _rays(16, 16, pos=(0.0, 1.0, 5.0), target=(0.0, -0.5, 0.0))
    t = np.where(rays[..., 1] < 0, -2.0 / rays[..., 1], np.inf)
    n = np.broadcast_to([0.0, 1.0, 0.0], rays.shape)
    _check(reference.reference_gbuffer(sc, cam.position, rays, 1e6), t, n)
    # Beyond the far plane nothing is hit.
    near = reference.reference_gbuffer(sc, cam.position, rays, 8.0)
    assert np.array_equal(near.depth >= 0, t <= 8.0)


def test_mesh_box_equals_slab_test(tmp_path):
    path = tmp_path / "box.ply"
    trimesh.creation.box(extents=(2.0, 1.0, 1.4)).export(str(path))
    rot = (15.0, -30.0, 5.0)
    sc = scene([{"mesh": str(path), "position": [0.1, 0.2, -0.3], "rotation": list(rot), "scale": 0.8}])
    cam, rays = _rays(24, 18)
    t, n = _box(cam.position, rays, [0.1, 0.2, -0.3], [0.8, 0.4, 0.56], rot)
    refd = reference.reference_gbuffer(sc, cam.position, rays, 100.0)
    hit = np.isfinite(t)
    # Embree intersects in float32: agreement to float32 precision, not float64.
    assert np.array_equal(refd.depth >= 0, hit)
    np.testing.assert_allclose(refd.depth[hit], t[hit], rtol=1e-5)
    assert np.all(np.sum(refd.normal[hit] * n[hit], -1) > 1 - 1e-6)
    assert np.all(refd.id[hit] == 0)


def test_smooth_union_root_is_a_root():
    """For a shape without a closed form the refined root is a sign change of the float64 field."""
    sc = scene(
        [
            {
                "shape": {
                    "op": "smooth_union",
                    "k": 0.5,
                    "a": {"box": {"size": [1.0, 1.0, 1.0]}},
                    "b": {"translate": [0.6, 0.4, 0.0], "shape": {"torus": {"major": 0.6, "minor": 0.2}}},
                }
            }
        ]
    )
    cam, rays = _rays(20, 16)
    refd = reference.reference_gbuffer(sc, cam.position, rays, 100.0)
    hit = refd.depth >= 0
    assert hit.sum() > 50
    p = cam.position + rays[hit] * refd.depth[hit][:, None]
    d = reference.object_distance(sc.objects[0], p)
    assert np.abs(d).max() < 1e-9


@pytest.fixture(scope="module")
def sphere_render(device):
    sc = scene(
        [
            {"shape": {"sphere": {"radius": 1.0}}, "position": [0.1, 0.0, 0.0]},
            {"shape": {"box": {"size": [3.0, 0.2, 3.0]}}, "position": [0.0, -1.2, 0.0]},
        ],
        camera={"resolution": [40, 30], "position": [0.0, 1.0, 5.0]},
    )
    r = Renderer(sc, device=device)
    return r, r.render(("depth", "normal", "id"))


def test_renderer_within_hit_epsilon_of_reference(sphere_render):
    r, f = sphere_render
    cam = r.camera()
    refd = reference.reference_frame(r)
    m = metrics.geometry_metrics(f.aovs, refd.aovs(), cam.footprint)
    # The tracer stops within hit_epsilon (0.5) footprints of the surface, measured along the normal; along
    # the ray that is 1/cos more. Checked per pixel where both see the same object at a fair angle.
    both = (f.aovs["depth"] >= 0) & (refd.depth >= 0) & (f.aovs["id"] == refd.id)
    cos = np.abs(np.sum(cam.rays() * refd.normal, -1))
    ok = both & (cos > 0.2)
    assert ok.sum() > 300
    err_px = np.abs(f.aovs["depth"] - refd.depth) / (cam.footprint * np.maximum(refd.depth, 1e-9))
    assert np.all(err_px[ok] <= 0.5 / cos[ok] + 0.02), (err_px[ok] * cos[ok]).max()
    # Rays passing within half a footprint of a silhouette count as hits: about one pixel ring around each.
    assert m["silhouette"] < 0.06 and m["id_mismatch"] < 0.03
    assert m["normal_deg_median"] < 2.0
