"""tile_cull: tile lists against a float64 numpy twin of the frustum tests; culled tracing is lossless.

Lossless, stated: the lists leave out only objects that cannot change a G-buffer value (the frustum is widened
by the hit and normal tolerances), but sphere tracing over fewer objects takes longer steps, so a ray may land
elsewhere inside the same hit band. Hence, culled against unculled:
- the same IDs (hit or miss, and which object) everywhere on the random analytic scenes; on the room, up to
  0.3% of pixels may change ID: rays grazing a silhouette within the hit band, and thin parts of mesh fields
  (not exact distances) that one step sequence tunnels through (measured 0.05-0.08%);
- depth within hit_epsilon footprints x t (the hit band; measured up to 0.496 footprints);
- where the depth is the same (78-91% of hits on the room), the packed normal is bitwise the same; elsewhere
  normals agree within 0.5 degree at 90% of hits (the rest sit on creases, where half a footprint moves the
  central differences across an edge: 99th percentile 2-6 degrees on the room).
A tile that walks all objects (overflow) gives a bitwise identical G-buffer on analytic scenes.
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
from hostsched.profile import Profiler
from hostsched.stages.tile_cull import TILE_OVERFLOW, TileCull, bounds_table, tiles_of
from tests.conftest import REPO
from tests.util import MARCH_ONLY, scene

GBUF = ("depth", "normal", "id", "steps")


# -- float64 twin of kernels/tile_cull.cl ----------------------------------------------------------------
def _tile_frustums(cam, margin):
    """(th, tw, 4, 3) corner directions and (th, tw, 4, 3) inward unit plane normals."""
    r, u, f = (np.asarray(v[:3], np.float64) for v in (cam.right, cam.up, cam.fwd))
    tw, th = tiles_of(cam.width, cam.height)
    x0 = np.arange(tw) * 8.0
    y0 = np.arange(th) * 8.0
    x1 = np.minimum(x0 + 8, cam.width)
    y1 = np.minimum(y0 + 8, cam.height)
    xa, xb = x0 + cam.jitter[0] - margin, x1 + cam.jitter[0] + margin
    ya, yb = y0 + cam.jitter[1] - margin, y1 + cam.jitter[1] + margin

    def corner(x, y):
        sx = x * (2.0 / cam.width) - 1.0
        sy = 1.0 - y * (2.0 / cam.height)
        return f + sx[..., None] * r + sy[..., None] * u

    X = np.broadcast_to
    shape = (th, tw)
    c = np.stack(
        [
            corner(X(xa[None], shape), X(ya[:, None], shape)),
            corner(X(xb[None], shape), X(ya[:, None], shape)),
            corner(X(xb[None], shape), X(yb[:, None], shape)),
            corner(X(xa[None], shape), X(yb[:, None], shape)),
        ],
        2,
    )
    n = np.cross(c, np.roll(c, -1, axis=2))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    mid = c.sum(2, keepdims=True)
    n = np.where(np.sum(n * mid, -1, keepdims=True) < 0, -n, n)
    return c, n


def reference_lists(cam, margin, centers, axes, halves, grow=0.0):
    """(th, tw, n) bool: object i meets tile (ty, tx); ``grow`` inflates every box (scene units)."""
    c, pn = _tile_frustums(cam, margin)
    n_obj = len(centers)
    out = np.ones(c.shape[:2] + (n_obj,), bool)
    for i in range(n_obj):
        h = halves[i] + grow
        if not np.all(np.isfinite(h)):
            continue
        ctr = centers[i]
        rad = np.linalg.norm(h)
        inside = np.all(pn @ ctr >= -rad, -1)
        ext = np.abs(pn @ axes[i].T) @ h  # (th, tw, 4)
        inside &= np.all(pn @ ctr + ext >= 0, -1)
        for k in range(3):
            pr = c @ axes[i][k]
            any_pos, any_neg = np.any(pr > 0, -1), np.any(pr < 0, -1)
            pc = ctr @ axes[i][k]
            inside &= ~(~any_neg & (pc + h[k] < 0)) & ~(~any_pos & (pc - h[k] > 0))
        out[..., i] = inside
    return out


def run_tile_cull(dev, cam, margin, centers, axes, halves, tile_max, id_bits=8):
    feats = FeatureSet(pw=dev.profile.packet, id_bits=id_bits, n_objects=len(centers))
    stage = TileCull(dev.context, feats, tile_max)
    tw, th = tiles_of(cam.width, cam.height)
    count = np.zeros(tw * th, np.uint16)
    ids = np.zeros((tw * th, tile_max), stage.id_dtype)
    mf = cl.mem_flags
    table = bounds_table(centers, axes, halves)
    bbuf = cl.Buffer(dev.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=table)
    cbuf = cl.Buffer(dev.context, mf.READ_WRITE, count.nbytes)
    ibuf = cl.Buffer(dev.context, mf.READ_WRITE, ids.nbytes)
    stage.enqueue(
        Profiler(enabled=False),
        dev.queue,
        cam,
        margin,
        bbuf,
        len(centers),
        {"tile_count": cbuf, "tile_ids": ibuf},
    )
    cl.enqueue_copy(dev.queue, count, cbuf)
    cl.enqueue_copy(dev.queue, ids, ibuf)
    dev.queue.finish()
    return count.reshape(th, tw), ids.reshape(th, tw, tile_max)


def _random_boxes(rng, n, unbounded=()):
    centers = rng.uniform([-6, -3, -14], [6, 3, 2], (n, 3))
    axes = np.array([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(n)])
    halves = rng.uniform(0.05, 1.5, (n, 3))
    for i in unbounded:
        halves[i] = np.inf
    return centers, axes, halves


@pytest.mark.parametrize("size", [(13, 11), (40, 24), (64, 8)])
@pytest.mark.parametrize("seed", [0, 1])
def test_lists_match_reference(device, size, seed):
    """Border tiles of sizes that are not multiples of 8 included; jittered camera; one unbounded object."""
    rng = np.random.default_rng(seed)
    w, h = size
    cam = camera_frame([0.3, 0.5, 8.0], [0.0, 0.0, -4.0], [0, 1, 0], 50.0, w, h, jitter=(0.25, -0.3))
    centers, axes, halves = _random_boxes(rng, 40, unbounded=(7,))
    centers -= cam.position  # camera-relative, as the renderer gives them
    margin = 1.5
    count, ids = run_tile_cull(device, cam, margin, centers, axes, halves, tile_max=40)
    lo = reference_lists(cam, margin - 0.01, centers, axes, halves, grow=-1e-4)
    hi = reference_lists(cam, margin + 0.01, centers, axes, halves, grow=1e-4)
    th, tw = count.shape
    assert (th, tw) == ((h + 7) // 8, (w + 7) // 8)
    assert lo.sum() > 0 and (~hi).sum() > 0  # the scene exercises both answers
    for ty in range(th):
        for tx in range(tw):
            n = int(count[ty, tx])
            got = ids[ty, tx, :n].astype(int)
            assert np.all(np.diff(got) > 0)  # ascending object order
            listed = np.zeros(len(centers), bool)
            listed[got] = True
            assert listed[7]  # unbounded: always listed
            assert np.all(listed[lo[ty, tx]]), (ty, tx)
            assert not np.any(listed & ~hi[ty, tx]), (ty, tx)


def test_overflow_flag(device):
    cam = camera_frame([0, 0, 5.0], [0, 0, 0], [0, 1, 0], 40.0, 16, 8)
    n = 5
    centers = np.array([[0.0, 0.0, -5.0 - i] for i in range(n)])
    axes = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    halves = np.full((n, 3), 3.0)  # every one covers the whole view
    count, ids = run_tile_cull(device, cam, 1.0, centers, axes, halves, tile_max=4)
    assert np.all(count == TILE_OVERFLOW)
    count, ids = run_tile_cull(device, cam, 1.0, centers, axes, halves, tile_max=5)
    assert np.all(count == 5) and np.all(ids == np.arange(5))


def _tiny_spheres(n, spread=0.02):
    """n objects packed in front of the camera, all inside the first tile's frustum."""
    rng = np.random.default_rng(3)
    centers = np.zeros((n, 3))
    centers[:, :2] = rng.uniform(-spread, spread, (n, 2))
    centers[:, 2] = -10.0 - rng.uniform(0, 1, n)
    axes = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    return centers, axes, np.full((n, 3), 0.001)


def test_255_objects_one_tile_8bit(device):
    cam = camera_frame([0, 0, 0.0], [0, 0, -1], [0, 1, 0], 40.0, 8, 8)
    count, ids = run_tile_cull(device, cam, 0.5, *_tiny_spheres(255), tile_max=255, id_bits=8)
    assert ids.dtype == np.uint8
    assert count[0, 0] == 255
    assert np.array_equal(ids[0, 0], np.arange(255))


def test_256_objects_switch_to_16bit(device):
    sc = scene(
        [
            {"shape": {"sphere": {"radius": 0.01}}, "position": [0.0, 0.0, -float(i) * 0.01]}
            for i in range(256)
        ]
    )
    from clsdf.render import scene_features

    feats = scene_features(sc, Settings(), device)
    assert feats.id_bits == 16
    cam = camera_frame([0, 0, 0.0], [0, 0, -1], [0, 1, 0], 40.0, 8, 8)
    count, ids = run_tile_cull(device, cam, 0.5, *_tiny_spheres(300), tile_max=300, id_bits=16)
    assert ids.dtype == np.uint16
    assert count[0, 0] == 300
    assert np.array_equal(ids[0, 0], np.arange(300))


# -- lossless tracing -------------------------------------------------------------------------------------
def random_scene(seed: int, n: int, w: int, h: int, lights: list[dict] | None = None):
    rng = np.random.default_rng(seed)
    objs = [{"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": -2.0}}}]  # the floor y = -2
    kinds = [
        {"sphere": {"radius": 0.6}},
        {"box": {"size": [1.0, 0.6, 0.8]}},
        {"torus": {"major": 0.6, "minor": 0.2}},
        {"round_box": {"size": [0.8, 0.8, 0.5], "radius": 0.1}},
    ]
    for i in range(n):
        objs.append(
            {
                "shape": kinds[i % len(kinds)],
                "position": rng.uniform([-5, -1.5, -8], [5, 2.5, 1]).tolist(),
                "rotation": rng.uniform(0, 90, 3).tolist(),
                "scale": float(rng.uniform(0.5, 1.5)),
            }
        )
    return scene(
        objs,
        camera={"position": [0.0, 1.0, 7.0], "target": [0.0, 0.0, -2.0], "resolution": [w, h], "fov": 60.0},
        lights=lights,
    )


def render_levels(sc, dev, **settings):
    out = {}
    for lvl in ("deferred", "culled"):
        # Without the start pass (on by level from culled up): what is compared is the lists alone.
        over = {"trace.start_tile": 0, **MARCH_ONLY, **settings, "accel.level": lvl}
        r = Renderer(sc, device=dev, settings=Settings.build(overrides=over))
        out[lvl] = (r, r.render(GBUF))
    return out


def assert_lossless(out, id_fraction=0.0):
    """The tolerances of the module docstring; ``id_fraction`` of pixels may change ID (grazing rays)."""
    (r, fa), (_, fb) = out["deferred"], out["culled"]
    a, b = fa.aovs, fb.aovs
    same = a["id"] == b["id"]
    assert np.mean(~same) <= id_fraction, np.argwhere(~same)[:10]
    hit = (a["depth"] >= 0) & same
    assert np.array_equal(a["depth"][same] < 0, b["depth"][same] < 0)
    fp = r.camera().footprint
    tol = float(r.settings["trace.hit_epsilon"]) * fp * a["depth"][hit] * 1.05 + 1e-5
    assert np.all(np.abs(a["depth"][hit] - b["depth"][hit]) <= tol)
    # The same hit point gives the same normal, bit for bit: the samples see the same nearest objects.
    eq = hit & (a["depth"] == b["depth"])
    assert eq.sum() >= 0.5 * hit.sum()
    assert np.array_equal(fa.raw["normal"][eq], fb.raw["normal"][eq])
    cosang = np.clip(np.sum(a["normal"][hit] * b["normal"][hit], -1), -1, 1)
    ang = np.degrees(np.arccos(cosang))
    assert np.quantile(ang, 0.9) < 0.5, np.quantile(ang, [0.5, 0.9])


@pytest.mark.parametrize("seed", [0, 1])
def test_lossless_random_scene(dev, seed):
    out = render_levels(random_scene(seed, 24, 45, 29), dev)
    hits = np.mean(out["deferred"][1].aovs["depth"] > 0)
    assert 0.2 < hits < 0.95, hits  # objects, floor and sky
    assert_lossless(out)
    # Culling really culls here: the average tile lists under half of the objects.
    r = out["culled"][0]
    cam = r.camera()
    from clsdf.accel import object_boxes

    count, _ = run_tile_cull(dev, cam, 2.0, *object_boxes(r.scene, None, r.cam_origin), tile_max=25)
    assert np.all(count != TILE_OVERFLOW) and count.mean() < 0.5 * 25


@pytest.mark.parametrize("size", [(96, 54), (61, 35)])
def test_lossless_room(device, size):
    """The talk's scene (analytic hall and props, mesh fields). Trilinear fields are not exact distances, so a
    different step sequence may tunnel through a thin part or graze a silhouette differently: measured 3 of
    14400 pixels at 160x90, hence 0.3% of pixels may change ID."""
    sc = Scene.load(REPO / "scenes" / "room.toml")
    out = {}
    for lvl in ("deferred", "culled"):
        r = Renderer(
            sc,
            device=device,
            settings=Settings.build(overrides={"accel.level": lvl, "trace.start_tile": 0, **MARCH_ONLY}),
            width=size[0],
            height=size[1],
        )
        out[lvl] = (r, r.render(GBUF))
    assert_lossless(out, id_fraction=0.003)


def test_overflowing_tiles_render_right(dev):
    """tile_cull.max = 2: most tiles overflow and walk all objects, bitwise as the unculled frame there."""
    from clsdf.accel import object_boxes
    from hostsched.stages.tile_cull import cull_margin

    out = render_levels(random_scene(2, 12, 37, 21), dev, **{"tile_cull.max": 2})
    (r, a), (_, b) = out["deferred"], out["culled"]
    cam = r.camera()
    tp = r.trace_params()
    margin = cull_margin(cam, tp.hit_epsilon, tp.normal_epsilon)
    count, _ = run_tile_cull(dev, cam, margin, *object_boxes(r.scene, None, r.cam_origin), tile_max=2)
    over = np.repeat(np.repeat(count == TILE_OVERFLOW, 8, 0), 8, 1)[: cam.height, : cam.width]
    assert 0.3 < over.mean() < 1.0, over.mean()
    for k in GBUF:
        assert np.array_equal(a.raw[k][over], b.raw[k][over]), k
    assert_lossless(out)


def union_scene(seed: int, w: int, h: int):
    """Objects whose shapes are plain unions of 2 or 3 parts spread across the view, between objects that are
    not (so that entries and objects interleave: entry_object's every branch), over a floor; one union has a
    scale and one a rotation (each part is posed as the whole)."""
    rng = np.random.default_rng(seed)
    prims = [
        {"sphere": {"radius": 0.5}},
        {"box": {"size": [0.8, 0.5, 0.6]}},
        {"torus": {"major": 0.45, "minor": 0.15}},
    ]
    objs = [{"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": -2.0}}}]
    for i in range(9):
        pos = rng.uniform([-4, -1.0, -6], [4, 1.5, 0]).tolist()
        if i % 3 == 0:
            n = 2 + i % 2  # parts 2.5 apart or more, from left to right
            parts = [
                {
                    "translate": (
                        rng.uniform([-0.3, -0.8, -1], [0.3, 0.8, 1]) + [5 * k / (n - 1) - 2.5, 0, 0]
                    ).tolist(),
                    "shape": prims[k % 3],
                }
                for k in range(n)
            ]
            o = {"shape": {"op": "union", "children": parts}, "position": [0.0, pos[1], pos[2]]}
            if i == 3:
                o["scale"] = 0.8
            if i == 6:
                o["rotation"] = [0.0, 35.0, 10.0]
        else:
            o = {"shape": prims[i % 3], "position": pos, "rotation": rng.uniform(0, 90, 3).tolist()}
        objs.append(o)
    return scene(
        objs,
        camera={"position": [0.0, 1.0, 7.0], "target": [0.0, 0.0, -2.0], "resolution": [w, h], "fov": 60.0},
    )


@pytest.mark.parametrize("seed", [0, 1])
def test_split_unions_are_listed_apart_and_lossless(dev, seed):
    """``tile_cull.split`` (the default): an object whose shape is a plain union is listed part by part. Its
    parts are entries of their own (consecutive, in object order), tiles list the parts their frustums meet
    (some list one part of an object without the other), and the frame is lossless against the unculled one
    (the module's tolerances) and has every ID of the culled frame without the split."""
    from clsdf.accel import object_boxes
    from hostsched.stages.tile_cull import cull_margin

    sc = union_scene(seed, 45, 29)
    out = render_levels(sc, dev)
    assert_lossless(out)
    r, f = out["culled"]
    assert r.gen.split == ((1, 2), (4, 3), (7, 2))
    assert [o for o, _ in r.gen.entries] == [0, 1, 1, 2, 3, 4, 4, 4, 5, 6, 7, 7, 8, 9]
    assert r.culling.entries == r.gen.entries and r.features.n_objects == 10
    whole = Renderer(
        sc,
        device=dev,
        settings=Settings.build(
            overrides={"trace.start_tile": 0, **MARCH_ONLY, "accel.level": "culled", "tile_cull.split": 0}
        ),
    )
    assert whole.gen.split == () and len(whole.culling.entries) == 10
    assert np.array_equal(whole.render(GBUF).aovs["id"], f.aovs["id"])
    cam = r.camera()
    tp = r.trace_params()
    margin = cull_margin(cam, tp.hit_epsilon, tp.normal_epsilon)
    n = len(r.gen.entries)
    count, ids = run_tile_cull(dev, cam, margin, *object_boxes(r.scene, None, r.cam_origin, r.gen.entries), n)
    listed = np.zeros(count.shape + (n,), bool)
    for ty, tx in np.ndindex(count.shape):
        listed[ty, tx, ids[ty, tx, : count[ty, tx]]] = True
    for a, b in ((1, 2), (5, 6), (10, 11)):  # the first two parts of each split object
        assert np.any(listed[..., a] & ~listed[..., b]) or np.any(listed[..., b] & ~listed[..., a]), (a, b)


def test_split_unions_overflowing_tiles_bitwise(dev):
    """A tile that overflows walks every entry: a split object's parts one by one give the union's distance
    bit for bit (min is exact), so the G-buffer there is the unculled frame's."""
    from clsdf.accel import object_boxes
    from hostsched.stages.tile_cull import cull_margin

    out = render_levels(union_scene(2, 37, 21), dev, **{"tile_cull.max": 2})
    (r, a), (rc, b) = out["deferred"], out["culled"]
    assert rc.gen.split
    cam = r.camera()
    tp = r.trace_params()
    margin = cull_margin(cam, tp.hit_epsilon, tp.normal_epsilon)
    boxes = object_boxes(rc.scene, None, rc.cam_origin, rc.gen.entries)
    count, _ = run_tile_cull(dev, cam, margin, *boxes, tile_max=2)
    over = np.repeat(np.repeat(count == TILE_OVERFLOW, 8, 0), 8, 1)[: cam.height, : cam.width]
    assert 0.3 < over.mean() < 1.0, over.mean()
    for k in GBUF:
        assert np.array_equal(a.raw[k][over], b.raw[k][over]), k


def test_split_unions_follow_a_move(device):
    """A split object that moves (set_transform: its pose then comes from the transform table, one rebuild)
    keeps its parts, each posed as the whole: the frame is lossless against the unculled renderer moved the
    same way."""
    sc = union_scene(3, 40, 24)
    out = {}
    for lvl in ("deferred", "culled"):
        r = Renderer(
            sc,
            device=device,
            settings=Settings.build(overrides={"trace.start_tile": 0, **MARCH_ONLY, "accel.level": lvl}),
        )
        r.render(GBUF)
        r.set_transform(4, position=[0.4, 0.2, -2.5], rotation=[0.0, 60.0, 0.0])
        out[lvl] = (r, r.render(GBUF))
    assert 4 in out["culled"][0].dynamic and (4, 3) in out["culled"][0].gen.split
    assert_lossless(out)


def test_split_stays_within_the_list_ids():
    """Parts are split while the entries fit the lists' IDs (255 with 8-bit IDs): a union of 3 beside 252
    spheres makes 255 entries and is split; beside 253, it would make 256 and is not."""
    from clsdf import codegen

    union = {"op": "union", "children": [{"sphere": {"radius": 0.2}}] * 3}
    for others, want in ((252, ((0, 3),)), (253, ())):
        sc = scene([{"shape": union}] + [{"shape": {"sphere": {"radius": 0.1}}}] * others)
        gen = codegen.generate(sc, instancing=False, split_limit=255)
        assert gen.split == want, others
        assert len(gen.entries) == others + (3 if want else 1)


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet", [1, 16])
@pytest.mark.parametrize("tile_max", [3, 64])
def test_oclgrind_clean(capfd, packet, tile_max):
    """tile_cull and the culled trace on a tiny frame (two tiles across, the second a border tile)."""
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    dev = oclgrind_device(packet)
    sc = Scene.load(REPO / "scenes" / "room.toml")
    settings = Settings.build(overrides={"accel.level": "culled", "tile_cull.max": tile_max})
    r = Renderer(sc, device=dev, settings=settings, width=9, height=3)
    f = r.render(GBUF)
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.all(f.aovs["depth"] > 0)  # a closed hall


def test_cli_accel(tmp_path, capsys):
    """--accel sets accel.level; a bad level is one line naming the choices, exit 2, nothing written."""
    from clsdf.cli import main

    room = str(REPO / "scenes" / "room.toml")
    bad = tmp_path / "bad.png"
    assert main(["render", room, "--accel", "cullled", "-o", str(bad), "--width", "8", "--height", "8"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--accel cullled" in err and "naive, deferred, culled" in err
    assert not bad.exists()
    out = tmp_path / "culled.png"
    assert main(["render", room, "--accel", "culled", "-o", str(out), "--width", "16", "--height", "9"]) == 0
    assert out.stat().st_size > 0


def test_auto_tile_max_fits_every_object_within_the_budget():
    from clsdf.accel import LIST_BUDGET, auto_tile_max

    assert auto_tile_max(20, 640, 360, 8) == 20  # small scenes: lists as long as the scene, no more
    assert auto_tile_max(1000, 320, 180, 16) == 1000  # 900 tiles x 1000 x 2 bytes fit in 16 MiB
    big = auto_tile_max(5000, 3840, 2160, 16)  # 129 600 tiles: the budget binds
    assert 64 <= big < 5000 and big * 129600 * 2 <= LIST_BUDGET
    assert auto_tile_max(300, 64, 64, 8) == 255  # 8-bit IDs: the list length's own limit


def test_default_lists_never_overflow_a_crowded_tile(device):
    """tile_cull.max = 0 (the default): 100 objects and a floor, lists long enough for all 101."""
    from clsdf.accel import object_boxes

    sc = random_scene(3, 100, 16, 8)
    r = Renderer(sc, device=device, width=16, height=8)
    assert r.culling.stage.tile_max == 101
    r.render(("depth",))
    count, _ = run_tile_cull(device, r._cam, 2.0, *object_boxes(r.scene, None, r.cam_origin), tile_max=101)
    assert np.all(count != TILE_OVERFLOW) and count.max() > 64  # 64, the old default, would have overflowed
