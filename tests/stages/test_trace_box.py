"""trace_box: per-box dispatch gives the fullscreen trace's G-buffer; keys, rectangles and the depth test.

Per-box against fullscreen, stated (measured on the room at 160x90 and 64x36): each object is traced alone
from its box entry, so a ray takes other steps and may land elsewhere in the same hit band. Hence:
- IDs equal but at ties: rays that graze a silhouette or a contact within the hit band, and thin parts of mesh
  fields that one step sequence tunnels through (measured 0.15-0.17% of the room's pixels; bound 0.5%);
- where the ID is the same, depth within hit_epsilon footprints x t over the cosine of the incidence angle on
  analytic objects (both stop within the band's distance of the surface, which along a grazing ray is
  longer: measured up to 0.471 after the cosine, 0.611 without it at a grazing floor pixel, where the
  fullscreen hit is the nearer to the exact depth), and at 99% of all hits (mesh fields are bounds, not
  exact: one dragon pixel measured 3.9);
- where the depth is the same, the normal is the same (the winner's own distance equals the union's away from
  contacts: p99 0.02 degrees); elsewhere the normal moves with the hit point along the ray (p50 0 degrees).
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings
from hostsched.camera import camera_frame
from hostsched.features import FeatureSet
from hostsched.program import CACHE, expand_includes
from hostsched.stages.tile_cull import bounds_table
from hostsched.stages.trace_box import environment, screen_rects, widen, work_list
from tests.conftest import REPO
from tests.util import scene

GBUF = ("depth", "normal", "id", "steps")


def _pair(sc: Scene, dev, w: int, h: int, env: bool = True, box_level: str = "perbox"):
    """Fullscreen and per-box frames of one scene; ``env=False`` sends every object through the boxes."""
    out = []
    for lvl in ("deferred", box_level):
        # Refinement off: the agreement stated above is the march's hit band; refined per-box and hybrid
        # G-buffers are checked against the exact one in tests/test_refine.py.
        st = Settings.build(scene_settings=sc.settings, overrides={"accel.level": lvl, "trace.refine": 0})
        r = Renderer(sc, device=dev, settings=st, width=w, height=h)
        if lvl == box_level and not env:
            r.perbox.analytic[:] = False
        out.append((r, r.render(GBUF)))
    return out


def _compare(full, box, eps_depth=0.5, id_rate=0.0, depth_q=100.0):
    """Assert the module docstring's agreement; returns (id mismatch rate, same-depth fraction)."""
    (rf, ff), (_, fb) = full, box
    a, b = ff.aovs, fb.aovs
    fp = rf._cam.footprint
    tp = rf.trace_params()
    hit_a, hit_b = a["depth"] >= 0, b["depth"] >= 0
    diff = a["id"] != b["id"]
    rate = float(diff.mean())
    assert rate <= id_rate, f"IDs differ at {rate:.4%} of pixels"
    same = ~diff & hit_a & hit_b
    assert np.array_equal(hit_a & ~diff, hit_b & ~diff)
    band = np.abs(a["depth"] - b["depth"])[same] / (fp * np.maximum(a["depth"][same], 1e-30))
    if band.size:
        assert np.percentile(band, depth_q) <= tp.hit_epsilon * eps_depth / 0.5 + 1e-3, band.max()
    eq = same & (a["depth"] == b["depth"])
    if eq.any():
        cos = np.sum(a["normal"][eq] * b["normal"][eq], -1)
        assert np.percentile(np.degrees(np.arccos(np.clip(cos, -1, 1))), 99) < 0.1
    assert np.all(np.isfinite(b["depth"]))
    return rate, float(eq.sum() / max(same.sum(), 1))


@pytest.fixture(scope="module")
def room_pair(device):
    return _pair(Scene.load(REPO / "scenes" / "room.toml"), device, 64, 36)


def test_room_matches_fullscreen(room_pair):
    full, box = room_pair
    # Analytic objects keep the hit band everywhere; mesh objects at 99% (module docstring).
    rate, _ = _compare(full, box, id_rate=0.005, depth_q=99.0)
    assert box[1].timings.get("trace_box", 0.0) > 0.0
    a, b = full[1].aovs, box[1].aovs
    ok = (a["id"] == b["id"]) & (a["depth"] >= 0)
    analytic = np.isin(a["id"], [i for i, o in enumerate(box[0].scene.objects) if o.shape is not None])
    band = np.abs(a["depth"] - b["depth"]) / (full[0]._cam.footprint * np.maximum(a["depth"], 1e-30))
    dirs = full[0].camera().rays().reshape(a["depth"].shape + (3,))
    cos = np.abs(np.sum(a["normal"] * dirs, -1)) / np.linalg.norm(dirs, axis=-1)
    assert (band * cos)[ok & analytic].max() <= full[0].trace_params().hit_epsilon + 1e-3


def test_hybrid_matches_fullscreen(device):
    """accel hybrid (per box + world-field steps in empty space) keeps perbox's agreement on the room and on
    overlapping boxes, and steps on the world field (fewer object evaluations: fewer or equal steps is not
    promised, world steps are shorter)."""
    full, hyb = _pair(Scene.load(REPO / "scenes" / "room.toml"), device, 64, 36, box_level="hybrid")
    _compare(full, hyb, id_rate=0.005, depth_q=99.0)
    assert hyb[0].world is not None and hyb[1].timings.get("world_update", 0.0) > 0.0
    full, hyb = _pair(scene(_OVERLAP), device, 40, 30, env=False, box_level="hybrid")
    _compare(full, hyb, id_rate=0.01)


def test_room_environment_is_the_walls(room_pair):
    _, (r, _) = room_pair
    from hostsched.stages.trace_box import environment

    env = environment(r._cam, r.perbox.bounds, r.perbox.analytic)
    names = {o.name for o, e in zip(r.scene.objects, env, strict=True) if e}
    assert names == {"hall", "floor", "pillars"}  # the camera is inside the hall; the other two fill the view


_OVERLAP = [
    {"name": "ball", "position": [0.0, 0.0, 0.0], "shape": {"sphere": {"radius": 1.0}}},
    {"name": "cube", "position": [0.9, 0.2, 0.3], "shape": {"box": {"size": [1.2, 1.2, 1.2]}}},
    {
        "name": "ring",
        "position": [-0.5, -0.2, 0.4],
        "rotation": [60.0, 0.0, 0.0],
        "shape": {"torus": {"major": 0.9, "minor": 0.25}},
    },
    {"name": "ground", "shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": -1.0}}},
]


@pytest.mark.parametrize("env", [True, False])
def test_overlapping_boxes(device, env):
    full, box = _pair(scene(_OVERLAP), device, 40, 30, env=env)
    rate, _ = _compare(full, box, id_rate=0.01)
    assert set(np.unique(box[1].aovs["id"])) >= {0, 1, 2, 3}


def test_box_behind_wall_is_rejected_by_the_depth_test(device):
    wall = {"name": "wall", "position": [0.0, 0.0, 0.0], "shape": {"box": {"size": [40.0, 40.0, 0.2]}}}
    ball = {"name": "ball", "position": [0.0, 0.0, -3.0], "shape": {"sphere": {"radius": 1.0}}}
    full, box = _pair(scene([wall, ball]), device, 32, 24)
    _compare(full, box)
    r, f = box
    assert np.all(f.aovs["id"] == 0)
    wl = work_list(r._cam, widen(r.perbox.bounds, 0.01), np.array([True, False]))
    assert len(wl.items) > 0 and set(wl.items[:, 0]) == {1}  # the ball's tiles are listed ...
    (_, alone) = _pair(scene([wall]), device, 32, 24)[1]
    assert np.array_equal(f.aovs["steps"], alone.aovs["steps"])  # ... and none of them took a step


_CAMERAS = {
    # inside the ring's box, not its solid: every ray starts at the camera
    "inside": (
        [_OVERLAP[2] | {"position": [0.0, 0.0, 0.0], "rotation": [0.0, 0.0, 0.0]}],
        {"position": [0.0, 0.0, 0.0], "target": [0.0, -0.3, -1.0]},
    ),
    # on the face x = 1 and on the edge x = z = 1 of the ball's tight box (outside the ball)
    "face": ([_OVERLAP[0]], {"position": [1.0, 0.0, 0.5], "target": [0.0, 0.0, 0.0]}),
    "edge": ([_OVERLAP[0]], {"position": [1.0, 0.0, 1.0], "target": [0.0, 0.0, 0.0]}),
}


@pytest.mark.parametrize("case", sorted(_CAMERAS))
def test_camera_inside_on_face_on_edge(device, scalar_device, case):
    objs, cam = _CAMERAS[case]
    for dev in (device, scalar_device):
        full, box = _pair(scene(objs, camera=cam), dev, 24, 16, env=False)
        _compare(full, box, id_rate=0.01)
        assert (box[1].aovs["depth"] >= 0).mean() > 0.2


def test_dispatch_per_object_equals_one_launch(device):
    """One launch and one launch per object write the same depth, normal and ID everywhere; steps agree
    wherever one box covers the tile. Where boxes overlap, the steps are the scheduling's: each box's march
    stops at the key stored when it starts (the depth test), and which boxes wrote first in one launch is the
    device's choice (the fresh-machine CI's many-core PoCL differed from this 2-core host's order). There,
    the two counts differ by at most the box objects' steps each traced alone (nothing in front of it)."""
    sc = scene(_OVERLAP)
    frames, rs = [], []
    for d in ("list", "object"):
        st = Settings.build(overrides={"accel.level": "perbox", "trace_box.dispatch": d})
        r = Renderer(sc, device=device, settings=st, width=40, height=30)
        frames.append(r.render(GBUF))
        rs.append(r)
    for k in ("depth", "normal", "id"):
        assert np.array_equal(frames[0].aovs[k], frames[1].aovs[k]), k
    r = rs[0]
    n = len(r.scene.objects)
    bounds = r.perbox.bounds[:n]
    env = environment(r._cam, bounds, r.perbox.analytic[:n], r.perbox.env_fraction)
    wl = work_list(r._cam, widen(bounds, r._tp.hit_epsilon * r._cam.footprint), env)
    tw = (40 + 7) // 8
    cover = np.bincount(wl.items[:, 1], minlength=tw * 4).reshape(4, tw)
    per_px = np.kron(cover, np.ones((8, 8), int))[:30, :40]
    one = per_px <= 1
    many = ~one
    assert many.mean() > 0.1, "the scene must overlap boxes for this test to mean anything"
    sa, sb = (f.aovs["steps"].astype(np.int64) for f in frames)
    assert np.array_equal(sa[one], sb[one])
    # a frame's steps are the environment pass's (the same in both) plus each box's march, which the depth
    # test only shortens: the box objects traced alone (nothing stored in front) bound the difference
    st = Settings.build(overrides={"accel.level": "perbox"})
    solo = sum(
        Renderer(scene([o]), device=device, settings=st, width=40, height=30)
        .render(GBUF)
        .aovs["steps"]
        .astype(np.int64)
        for o, e in zip(_OVERLAP, env, strict=True)
        if not e
    ).astype(np.int64)
    assert sa.max() < 65535 and sb.max() < 65535
    assert np.all(np.abs(sa - sb) <= solo), "the orders differ by more than the boxes' untested marches"


def test_screen_rects_hold_every_ray_that_meets_the_box():
    rng = np.random.default_rng(3)
    cam = camera_frame([0.0, 0.0, 0.0], [0.2, 0.1, -1.0], [0.0, 1.0, 0.0], 50.0, 37, 23)
    n = 40
    c = rng.uniform(-6, 6, (n, 3))
    c[:, 2] -= 4.0  # most in front, some straddling the camera plane or behind it
    axes = np.array([np.linalg.qr(rng.normal(size=(3, 3)))[0].T for _ in range(n)])
    halves = rng.uniform(0.05, 2.0, (n, 3))
    rects = screen_rects(cam, bounds_table(c, axes, halves))
    d = cam.rays()  # (H, W, 3) float64
    for i in range(n):
        oc = np.einsum("kj,j->k", axes[i], -c[i])
        dk = np.einsum("kj,hwj->hwk", axes[i], d)
        with np.errstate(divide="ignore", invalid="ignore"):
            ta, tb = (-halves[i] - oc) / dk, (halves[i] - oc) / dk
        t0 = np.maximum(np.nanmax(np.minimum(ta, tb), -1), 0.0)
        t1 = np.nanmin(np.maximum(ta, tb), -1)
        meets = t1 >= t0
        x0, y0, x1, y1 = rects[i]
        inside = np.zeros_like(meets)
        if x1 >= x0 and y1 >= y0:
            inside[y0 : y1 + 1, x0 : x1 + 1] = True
        assert not np.any(meets & ~inside), i


_KEYS = """
#include "box_key.h"
__kernel void kw(__global const float *t, __global const uint *id, __global const int *slot,
                 __global key_t *keys) {
    const int i = (int)get_global_id(0);
    key_write(keys + slot[i], t[i], id[i]);
}
__kernel void kd(__global const key_t *keys, __global float *t, __global uint *id) {
    const int i = (int)get_global_id(0);
    const key_t k = keys[i];
    t[i] = k == KEY_FAR ? -1.0f : key_depth(k);
    id[i] = k == KEY_FAR ? 0xFFFFFFFFu : key_id(k);
}
"""


def _run_keys(dev, key64: bool, id_bits: int, t, ids, slots, n_slots):
    opts = FeatureSet(pw=1, id_bits=id_bits, box_key64=int(key64)).options()
    prg = CACHE.program(dev.context, expand_includes(_KEYS), opts)
    kt = np.uint64 if key64 else np.uint32
    mf = cl.mem_flags
    ctx, q = dev.context, dev.queue
    keys = np.full(n_slots, np.iinfo(kt).max, kt)
    kbuf = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=keys)
    bufs = [
        cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, dt))
        for a, dt in ((t, np.float32), (ids, np.uint32), (slots, np.int32))
    ]
    CACHE.kernel(prg, "kw")(q, (len(t),), None, *bufs, kbuf)
    dt, di = np.empty(n_slots, np.float32), np.empty(n_slots, np.uint32)
    tb, ib = cl.Buffer(ctx, mf.WRITE_ONLY, dt.nbytes), cl.Buffer(ctx, mf.WRITE_ONLY, di.nbytes)
    CACHE.kernel(prg, "kd")(q, (n_slots,), None, kbuf, tb, ib)
    cl.enqueue_copy(q, dt, tb)
    cl.enqueue_copy(q, di, ib)
    q.finish()
    return dt, di


def _quantize(t, key64: bool, id_bits: int):
    """Numpy twin of box_key.h's depth truncation."""
    if key64:
        return np.float32(t)
    b = np.asarray(t, np.float32).view(np.uint32)
    return ((b >> np.uint32(id_bits - 1)) << np.uint32(id_bits - 1)).view(np.float32)


@pytest.mark.parametrize("key64,id_bits", [(True, 8), (True, 16), (False, 8), (False, 16)])
def test_key_packing(device, key64, id_bits):
    if key64 and not device.profile.int64_atomics:
        pytest.skip("no cl_khr_int64_extended_atomics on this device")
    nan, inf, big = np.float32(np.nan), np.float32(np.inf), np.float32(np.finfo(np.float32).max)
    cases = [
        [(2.0, 7), (2.0, 3), (2.0, 5)],  # 0: a tie goes to the lowest ID
        [(1.0, 1), (0.0, 9)],  # 1: depth 0 packs and wins
        [(nan, 1), (inf, 2), (-1.0, 3), (-0.0, 4)],  # 2: nothing valid but -0.0 (== 0): depth 0, ID 4
        [(nan, 1), (5.0, 4), (nan, 0)],  # 3: NaN never written
        [(big, 2), (1000.0, 6)],  # 4: the far end of float
        [(big, 2)],  # 5: MAXFLOAT alone is a hit
        [(nan, 1), (inf, 2), (-3.0, 0)],  # 6: no hit: stays KEY_FAR
    ]
    rng = np.random.default_rng(5)
    hi = (1 << id_bits) - 1
    many = [
        (float(v), int(i))
        for v, i in zip(rng.uniform(0.5, 50.0, 3000), rng.integers(0, hi, 3000), strict=True)
    ]
    cases.append(many)  # 7: 3000 racing writes to one key
    t = [v for c in cases for v, _ in c]
    ids = [i for c in cases for _, i in c]
    slots = [k for k, c in enumerate(cases) for _ in c]
    dt, di = _run_keys(device, key64, id_bits, t, ids, slots, len(cases))
    for k, c in enumerate(cases):
        valid = [(float(_quantize(v, key64, id_bits)), i) for v, i in c if v >= 0 and np.isfinite(v)]
        if not valid:
            assert dt[k] == -1.0 and di[k] == 0xFFFFFFFF, k
            continue
        want = min(valid)
        assert (dt[k], di[k]) == (np.float32(want[0]), want[1]), (k, dt[k], di[k], want)
    if not key64:  # the documented quantization: truncated, relative step 2^-(24 - ID_BITS)
        v = rng.uniform(1e-3, 1e4, 1000).astype(np.float32)
        q = _quantize(v, False, id_bits)
        assert np.all(q <= v) and np.all(q >= v * (1.0 - 2.0 ** -(24 - id_bits)))


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet,level", [(1, "perbox"), (16, "perbox"), (1, "hybrid"), (16, "hybrid")])
def test_oclgrind_clean(capfd, packet, level):
    """Every per-box kernel on a 5x3 room frame with invalid-access and data-race checks (the default ones:
    the uninitialized-value plugin crashes on several kernels, conftest.py)."""
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    dev = oclgrind_device(packet)
    st = Settings.build(overrides={"accel.level": level})
    r = Renderer(Scene.load(REPO / "scenes" / "room.toml"), device=dev, settings=st, width=5, height=3)
    f = r.render(GBUF)
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.all(f.aovs["depth"] > 0)  # a closed hall: every ray hits something
    assert f.timings.get("trace_box", 0.0) > 0.0


def test_full_frame_colour_matches(device):
    """The later stages read the per-box G-buffer as they read trace's. Measured on the room at 48x27: IDs
    differ at 0.54% of pixels (contacts: at equal depth the key keeps the lower ID, the union the smaller
    distance; grazing rays), and where IDs agree 1.6% of pixels differ by more than 0.1 (culled: 0.23%):
    shadow and SSS rays start from a hit point that moved within the hit band. Median difference 0. Both
    without the start pass (trace.start_tile, on by level for perbox only), which moves the walls' hits
    within the band as well (median difference 0.002 with it)."""
    sc = Scene.load(REPO / "scenes" / "room.toml")
    frames = []
    for lvl in ("deferred", "perbox"):
        over = {"accel.level": lvl, "trace.start_tile": 0, "trace.refine": 0}  # refinement: as _pair
        st = Settings.build(scene_settings=sc.settings, overrides=over)
        frames.append(Renderer(sc, device=device, settings=st, width=48, height=27).render(("color", "id")))
    a, b = (np.clip(f.color[..., :3], 0, 1) for f in frames)
    same = frames[0].aovs["id"] == frames[1].aovs["id"]
    assert same.mean() >= 0.99
    d = np.abs(a - b).max(-1)
    assert np.median(d) < 1e-3
    assert (d[same] > 0.1).mean() <= 0.03


def _crowd(n: int, unique: bool) -> list[dict]:
    """A floor and n - 1 knots on a grid: one field instanced, or with ``unique`` a distinct field each
    (a node spacing of its own, about 12 nodes along the knot)."""
    from tests.test_mesh_render import ASSETS

    knot, cols = str(ASSETS / "knot.ply"), 20
    objs = [{"name": "floor", "shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": -0.1}}}]
    for i in range(n - 1):
        field = {"cell": 0.17 + 2e-4 * i} if unique else {"resolution": 12}
        pos = [0.5 * (i % cols) - 4.75, 0.2 + 0.1 * (i % 3), 0.45 * (i // cols) - 5.0]
        objs.append({"mesh": knot, "field": field, "position": pos, "scale": 0.22})
    return objs


@pytest.mark.parametrize("unique", [False, True], ids=["instanced", "unique"])
def test_hundreds_of_objects_with_16bit_ids(device, unique):
    """Instancing at scale: 300 objects (16-bit IDs), one field instanced 299 times or 260 distinct fields;
    per box and hybrid against the fullscreen G-buffer, every visible object found."""
    n = 260 if unique else 300
    sc = scene(_crowd(n, unique), camera={"position": [0.0, 4.0, 5.0], "target": [0.0, 0.0, -1.5]})
    for lvl in ("perbox", "hybrid"):
        full, box = _pair(sc, device, 64, 40, box_level=lvl)
        assert box[0].features.id_bits == 16 and len(box[0].atlas) == (n - 1 if unique else 1)
        _compare(full, box, id_rate=0.02, depth_q=99.0)
        seen = set(np.unique(box[1].aovs["id"])) - {0xFFFF}
        assert len(seen) > 100 and max(seen) > 255
