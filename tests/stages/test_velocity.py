"""velocity: screen-space motion against analytic motion of a sphere and of the camera, to sub-pixel accuracy.

The references are float64 numpy: exact ray-sphere intersections for the surface points, and the previous
pixel found by solving the previous camera's ray equation (not by the kernel's projection formula).
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from hostsched.camera import camera_frame
from hostsched.features import FeatureSet
from hostsched.profile import Profiler
from hostsched.stages.velocity import VEL_INVALID, MotionState, Velocity, motion_table, world_from_object


def _sphere_t(rays, origin, center, radius):
    oc = origin - center
    b = rays @ oc
    disc = b * b - (oc @ oc - radius * radius)
    return np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.nan)


def _prev_pixel(points, cam):
    """Pixel (x right, y down) where ``cam`` sees points (..., 3): solve lam (f + sx r + sy u) = P - c."""
    basis = np.stack([np.asarray(v[:3], np.float64) for v in (cam.right, cam.up, cam.fwd)], 1)  # columns
    q = points - cam.position
    sol = np.linalg.solve(basis, q.reshape(-1, 3).T).T.reshape(q.shape)  # (lam sx, lam sy, lam)
    sx, sy = sol[..., 0] / sol[..., 2], sol[..., 1] / sol[..., 2]
    return (sx + 1) * 0.5 * cam.width, (1 - sy) * 0.5 * cam.height, sol[..., 2]


def _run_stage(device, cam, prev, depth, ids, table):
    ctx, q = device.context, device.queue
    mf = cl.mem_flags
    st = Velocity(ctx, FeatureSet(pw=device.profile.packet))
    d = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(depth, np.float32))
    i = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(ids, np.uint8))
    out = cl.Buffer(ctx, mf.WRITE_ONLY, depth.size * 8)
    st.enqueue(Profiler(), q, cam, prev, {"depth": d, "id": i}, st.upload(table), len(table), out)
    host = np.empty(depth.shape + (2,), np.float32)
    cl.enqueue_copy(q, host, out)
    return host


@pytest.mark.parametrize("jitter", [(0.0, 0.0), (0.31, -0.27)])
def test_camera_motion(device, jitter):
    # A static sphere; the camera moves sideways and forwards and turns a little: every pixel, hit or sky.
    w, h = 37, 23
    c0 = np.array([0.1, 0.0, 0.0])
    prev = camera_frame([0.0, 0.3, 6.0], [0.0, 0.0, 0.0], [0, 1, 0], 40.0, w, h)
    cam = camera_frame([0.5, 0.1, 5.2], [0.3, 0.05, 0.0], [0, 1, 0], 40.0, w, h, jitter)
    rays = cam.rays()
    t = _sphere_t(rays, cam.position, c0, 1.0)
    hit = np.isfinite(t)
    assert 50 < hit.sum() < w * h - 50
    depth = np.where(hit, t, -1.0)
    ids = np.where(hit, 0, 255)
    m = world_from_object(np.eye(3), c0, 1.0)[None]
    vel = _run_stage(device, cam, prev, depth, ids, motion_table(m, m, cam.position, prev.position))
    # Reference: hits are fixed world points; sky directions are points very far along the ray.
    pts = cam.position + rays * np.where(hit, t, 1e7)[..., None]
    px, py, _ = _prev_pixel(pts, prev)
    xs = np.arange(w)[None, :] + 0.5 + jitter[0]
    ys = np.arange(h)[:, None] + 0.5 + jitter[1]
    ref = np.stack([xs - px, ys - py], -1)
    assert np.abs(ref).max() > 2.0  # the motion is several pixels: the test has something to measure
    err = np.abs(vel - ref)
    assert err[hit].max() < 0.02, err[hit].max()
    assert err[~hit].max() < 0.02, err[~hit].max()


def test_static_is_zero_under_jitter(device):
    w, h = 16, 12
    cam = camera_frame([0.0, 0.0, 5.0], [0, 0, 0], [0, 1, 0], 40.0, w, h, (0.4, -0.3))
    t = _sphere_t(cam.rays(), cam.position, np.zeros(3), 1.5)
    depth = np.where(np.isfinite(t), t, -1.0)
    ids = np.where(np.isfinite(t), 0, 255)
    m = np.eye(4)[None]
    vel = _run_stage(device, cam, cam, depth, ids, motion_table(m, m, cam.position, cam.position))
    assert np.abs(vel).max() < 1e-3


def test_behind_previous_camera_is_invalid(device):
    # The camera stepped back past the previous one and turned around: what it sees now lay behind the
    # previous camera, which looked along -z.
    w, h = 8, 8
    prev = camera_frame([0.0, 0.0, 0.0], [0, 0, -1], [0, 1, 0], 40.0, w, h)
    cam = camera_frame([0.0, 0.0, -3.0], [0, 0, 0], [0, 1, 0], 40.0, w, h)
    depth = np.full((h, w), 5.0)  # points near z = +2
    ids = np.zeros((h, w))
    m = np.eye(4)[None]
    vel = _run_stage(device, cam, prev, depth, ids, motion_table(m, m, cam.position, prev.position))
    assert np.all(vel == np.float32(VEL_INVALID))


def test_motion_state():
    cam = camera_frame([0.0, 0.0, 5.0], [0, 0, 0], [0, 1, 0], 40.0, 8, 8)
    cam2 = camera_frame([1.0, 0.0, 5.0], [0, 0, 0], [0, 1, 0], 40.0, 8, 8)
    st = MotionState()
    a = np.eye(4)[None]
    b = world_from_object(np.eye(3), [1, 2, 3], 2.0)[None]
    pc, pt = st.begin(cam, a)
    assert pc is cam and np.array_equal(pt, a)  # first frame: no motion
    st.end()
    pc, pt = st.begin(cam2, b)
    assert pc is cam and np.array_equal(pt, a)
    st.end()
    st.cut()
    pc, pt = st.begin(cam, a)
    assert pc is cam and np.array_equal(pt, a)


def test_renderer_sphere_and_camera_motion(device):
    # A sphere translates and turns while the camera moves: the renderer keeps the previous camera and the
    # previous world_from_object, and the velocity of every surface point follows its analytic motion.
    from clsdf.render import Renderer
    from clsdf.settings import Settings
    from clsdf.transform import rotation_matrix
    from tests.util import scene

    w, h = 40, 30
    c0, c1 = np.array([0.1, 0.0, 0.0]), np.array([0.4, 0.2, -0.3])
    rot1 = (10.0, 25.0, 0.0)
    sc = scene([{"shape": {"sphere": {"radius": 1.0}}, "position": list(c0)}], camera={"resolution": [w, h]})
    # A tight hit tolerance: the velocity of a turning surface is only as good as its depth (half a pixel
    # footprint, the default, is 0.15 units of depth at this size, 0.6 pixels of motion for this turn).
    r = Renderer(sc, device=device, settings=Settings.build(overrides={"trace.hit_epsilon": 0.005}))
    f0 = r.render(("depth", "velocity"))
    assert np.abs(f0.aovs["velocity"]).max() < 1e-3  # the first frame has no previous one
    prev = r.camera()
    r.set_transform(0, position=c1, rotation=rot1)
    r.set_camera(position=[0.3, 0.4, 5.5], target=[0.2, 0.1, 0.0])
    f1 = r.render(("depth", "velocity"))
    cam = r.camera()
    rays = cam.rays()
    t = _sphere_t(rays, cam.position, c1, 1.0)
    p1 = cam.position + rays * t[..., None]
    local = (p1 - c1) @ rotation_matrix(rot1)  # R^T (p - c) for row vectors
    p0 = local + c0  # the first frame had no rotation
    px, py, _ = _prev_pixel(p0, prev)
    ref = np.stack([np.arange(w)[None, :] + 0.5 - px, np.arange(h)[:, None] + 0.5 - py], -1)
    # Away from the silhouette, where the traced hit and the exact one are the same point.
    ok = np.isfinite(t) & (f1.aovs["depth"] >= 0) & (np.abs(np.sum(rays * (p1 - c1), -1)) > 0.3)
    assert ok.sum() > 100
    assert np.abs(ref[ok]).max() > 2.0
    err = np.abs(f1.aovs["velocity"][ok] - ref[ok])
    assert err.max() < 0.05, err.max()
