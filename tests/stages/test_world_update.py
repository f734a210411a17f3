"""world_update: the world field is conservative, incremental updates equal a full rebuild, tracing on it is
lossless.

- Conservative: at 1e5 random points of the grid, the world distance is never above the float64 scene
  distance (analytic objects: clsdf.reference.object_distance; mesh objects: a float64 twin of field.h over
  the baked field's own stored values), before and after 100 random moves. While moves are still queued, the
  cells the tracer would trust (at least the switch distance) are conservative too: the rest hold 0.
- Incremental equals full: after random moves drained under a small per-frame budget, the distances and IDs
  equal a fresh World's full rebuild bit for bit. The API moves objects (set_transform) and the camera; it has
  no add or remove, so those are not tested.
- Lossless, stated: world on against off (culled), a different step sequence lands elsewhere in the same hit
  band, as culling does (tests/stages/test_tile_cull.py): the same IDs except rays grazing a silhouette
  (at most 0.3% of pixels on the room, 0.2% on the random scenes: measured 1 of 1305), depth within
  hit_epsilon footprints x t where the ID is the same (measured up to 0.47), normals within 0.5 degree at the
  median and 6 degrees at 90% of those hits (measured 0 and 2-4.3 degrees). Unlike culling, which leaves most
  step sequences alone (most depths bitwise equal), every ray's steps in empty space change, so every hit
  point moves within its band; on these coarse images half a footprint is a good part of a torus tube, and
  the normal's central differences (half a footprint apart) see that.
"""

from __future__ import annotations

import numpy as np
import pytest

from clsdf import transform
from clsdf.reference import object_distance
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings
from hostsched.profile import Profiler
from hostsched.world import ID_AMBIGUOUS, DirtyQueue, World, WorldGrid
from tests.conftest import REPO
from tests.stages.test_tile_cull import random_scene
from tests.util import MARCH_ONLY, scene

GBUF = ("depth", "normal", "id", "steps")
KNOT = str(REPO / "scenes" / "assets" / "knot.ply")
SLACK = np.sqrt(3.0) / 2.0  # hostsched/atlas.py SLACK_CELLS


def _mixed_scene(seed: int) -> Scene:
    """A floor, analytic primitives and mesh instances (a coarse knot field)."""
    rng = np.random.default_rng(seed)
    objs = [{"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": -2.0}}}]
    kinds = [
        {"sphere": {"radius": 0.5}},
        {"box": {"size": [1.0, 0.6, 0.8]}},
        {"torus": {"major": 0.6, "minor": 0.2}},
        {"sphere": {"radius": 0.05}},
    ]  # smaller than a cell: kept by its bounding sphere
    for i in range(6):
        objs.append(
            {
                "shape": kinds[i % len(kinds)],
                "position": rng.uniform([-4, -1.5, -6], [4, 2, 1]).tolist(),
                "rotation": rng.uniform(0, 90, 3).tolist(),
            }
        )
    for _ in range(3):
        objs.append(
            {
                "mesh": KNOT,
                "field": {"resolution": 16},
                "position": rng.uniform([-4, -1, -6], [4, 2, 1]).tolist(),
                "rotation": rng.uniform(0, 90, 3).tolist(),
                "scale": float(rng.uniform(0.6, 1.2)),
            }
        )
    return scene(objs, camera={"position": [0.0, 1.0, 7.0], "target": [0.0, 0.0, -2.0], "resolution": [8, 6]})


def _renderer(sc, dev, **settings) -> Renderer:
    return Renderer(
        sc, device=dev, settings=Settings.build(overrides={"accel.level": "world", **MARCH_ONLY, **settings})
    )


# -- float64 twins ------------------------------------------------------------------------------------------
def _field_twin(f, p: np.ndarray) -> np.ndarray:
    """field.h field_dist in float64 over the stored values, at mesh-space points p (n, 3)."""
    from clsdf.bake import quantize_half_rtz

    v = quantize_half_rtz(f.values) if f.precision == "half" else f.values
    v = v.astype(np.float64)
    nz, ny, nx = v.shape
    o = np.asarray(f.origin, np.float64)
    n = np.array([nx, ny, nz])
    hi = o + f.cell * (n - 1)
    q = np.clip(p, o, hi)
    e = np.linalg.norm(p - q, axis=1)
    g = (q - o) / f.cell
    i = np.clip(np.floor(g).astype(int), 0, n - 2)
    t = g - i
    s = 0.0
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = (
                    (t[:, 0] if dx else 1 - t[:, 0])
                    * (t[:, 1] if dy else 1 - t[:, 1])
                    * (t[:, 2] if dz else 1 - t[:, 2])
                )
                s = s + w * v[i[:, 2] + dz, i[:, 1] + dy, i[:, 0] + dx]
    margin = float(f.info.get("margin", 0.0))
    return np.where(e > 0, np.maximum(e + margin, s - SLACK * f.cell - e), s)


def _scene_distance(r: Renderer, p: np.ndarray) -> np.ndarray:
    d = np.full(len(p), np.inf)
    for i, o in enumerate(r.scene.objects):
        if o.shape is not None:
            di = object_distance(o, p)
        else:
            rot = transform.rotation_matrix(o.rotation)
            local = (p - np.asarray(o.position)) @ rot / o.scale  # R^T (p - t) / s, rows as points
            di = _field_twin(r.fields[i], local) * o.scale
        d = np.minimum(d, di)
    return d


def _points(grid: WorldGrid, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    o = np.asarray(grid.origin)
    return rng.uniform(o, o + grid.cell * np.asarray(grid.dims), (n, 3))


def _random_moves(r: Renderer, rng, count: int, mesh_only: bool) -> None:
    idx = [i for i, o in enumerate(r.scene.objects) if o.shape is None or (not mesh_only and i > 0)]
    for _ in range(count):
        i = int(rng.choice(idx))
        o = r.scene.objects[i]
        r.set_transform(
            i,
            position=(np.asarray(o.position) + rng.normal(0, 0.7, 3)).tolist(),
            rotation=rng.uniform(0, 180, 3).tolist(),
        )


def _drain(r: Renderer, frames: int = 200) -> int:
    w = r.world.world
    for k in range(frames):
        r.render(("depth",))
        if len(w.queue) == 0:
            return k + 1
    raise AssertionError("world queue not drained")


def _full_rebuild(r: Renderer):
    """A fresh World over the same grid and the renderer's current scene, built in one go."""
    from clsdf.accel import _world_state

    w = r.world.world
    fresh = World(
        r.device.context,
        r.features,
        r.generated,
        w.grid,
        _inst(r),
        band_cells=w.band / w.grid.cell,
        switch_cells=w.switch / w.grid.cell,
    )
    fresh.sync(*_world_state(r.scene, getattr(r, "fields", None)), r.anchor, r.generated)
    fresh.frame(Profiler(enabled=False), r.device.queue, r.scene_args, budget=None)
    return fresh.read(r.device.queue)


def _inst(r):
    inst, k = np.full(len(r.scene.objects), -1, np.int32), 0
    for i, o in enumerate(r.scene.objects):
        if o.mesh is not None:
            inst[i], k = k, k + 1
    return inst


# -- tests ------------------------------------------------------------------------------------------------
def test_dirty_queue_budget():
    """Overlapping boxes are recomputed once per cell, within the budget (at least a row per call)."""
    q = DirtyQueue((6, 6, 5))
    q.push(((0, 0, 0), (5, 4, 3)))
    q.push(((1, 1, 1), (2, 2, 2)))
    q.push(((3, 3, 3), (2, 2, 2)))  # beyond the first box: slices 3-4 get their own rectangle
    dirty = q.mask.copy()
    seen = np.zeros((5, 6, 6), int)
    while len(q):
        boxes = q.take(7)
        assert sum(int(np.prod(b[1])) for b in boxes) <= max(7, 5)  # at least one 5-cell row per call
        for (x, y, z), (nx, ny, nz) in boxes:
            seen[z : z + nz, y : y + ny, x : x + nx] += 1
    assert np.all(seen[dirty] == 1) and seen.max() == 1 and not np.any(seen[~dirty])


def test_dirty_queue_many_overlapping_moves():
    """Twenty moves over one region (perf/temporal: 4.7x the grid per frame before the mask): the cells
    handed out are the dirty cells' per-slice rectangles, each once, never more than the grid."""
    rng = np.random.default_rng(3)
    dims = (26, 12, 20)
    q = DirtyQueue(dims)
    for _ in range(20):
        a = rng.integers(0, 8, 3)
        q.push((tuple(int(v) for v in a), tuple(int(v) for v in rng.integers(10, 13, 3))))
    dirty = q.mask.copy()
    seen = np.zeros(dirty.shape, int)
    for (x, y, z), (nx, ny, nz) in q.take(None):
        seen[z : z + nz, y : y + ny, x : x + nx] += 1
    assert len(q) == 0 and seen.max() == 1 and np.all(seen[dirty] == 1)
    assert seen.sum() <= int(np.prod(dims))


def test_box_of_covers_dilated_bounds():
    g = WorldGrid.over([-1, -1, -1], [1, 2, 3], 16)
    (x, y, z), (nx, ny, nz) = g.box_of([0.1, 0.2, 0.3], [0.4, 0.5, 0.6], 0.5)
    c = (
        np.asarray(g.origin)
        + (np.stack(np.meshgrid(*[np.arange(d) for d in g.dims], indexing="ij"), -1) + 0.5) * g.cell
    )
    within = np.all((c >= np.array([-0.4, -0.3, -0.2])) & (c <= np.array([0.9, 1.0, 1.1])), -1)
    got = np.zeros(g.dims, bool)
    got[x : x + nx, y : y + ny, z : z + nz] = True
    assert within.any() and np.all(got[within])


def test_conservative_before_and_after_moves(device):
    r = _renderer(_mixed_scene(0), device, **{"world.resolution": 32})
    r.render(("depth",))
    w = r.world.world
    p = _points(w.grid, 100_000, 1)
    for step in range(2):
        dist, ids = w.read(device.queue)
        ws = w.grid.sample(dist, p)
        exact = _scene_distance(r, p)
        assert np.all(ws <= exact), (ws - exact).max()
        assert np.mean(ws > 0) > 0.3 and np.mean(ws >= w.switch) > 0.1  # not trivially zero
        assert np.any(ids < 254) and np.any(ids == ID_AMBIGUOUS)
        if step == 0:  # 100 moves over 10 frames (mesh moves only rewrite instances: no rebuild), drained
            rng = np.random.default_rng(2)
            for _ in range(10):
                _random_moves(r, rng, 10, mesh_only=True)
                r.render(("depth",))
            _random_moves(r, rng, 2, mesh_only=False)  # analytic moves rebuild the programs
            _drain(r)


def test_stale_cells_make_the_tracer_fall_back(device):
    """With a budget far below a move's dirty box, the cells the tracer trusts stay conservative."""
    r = _renderer(_mixed_scene(3), device, **{"world.resolution": 32, "world.budget": 200})
    r.render(("depth",))
    w = r.world.world
    rng = np.random.default_rng(4)
    _random_moves(r, rng, 3, mesh_only=True)
    r.render(("depth",))
    assert len(w.queue) > 0
    dist, _ = w.read(device.queue)
    p = _points(w.grid, 100_000, 5)
    ws = w.grid.sample(dist, p)
    trusted = ws >= w.switch
    assert np.all(ws[trusted] <= _scene_distance(r, p[trusted]))
    assert np.mean(dist == 0) > 0.01  # queued cells are invalidated


@pytest.mark.parametrize("budget", [1 << 30, 900])
def test_incremental_equals_full_rebuild(device, budget):
    r = _renderer(
        _mixed_scene(6), device, **{"world.resolution": 24, "world.budget": budget, "trace.reanchor": 3.0}
    )
    r.render(("depth",))
    rng = np.random.default_rng(7)
    for k in range(6):
        _random_moves(r, rng, 4, mesh_only=k != 3)  # frame 3 moves analytic objects too
        r.render(("depth",))
    _drain(r)
    anchor = r.anchor.copy()
    r.set_camera(position=[0.5, 1.2, 6.5])
    r.render(("depth",))
    # The world field is in scene space (anchor-relative): a camera move within the anchor's reach queues
    # nothing, and the tracer gets the grid's camera-relative corner.
    assert np.array_equal(r.anchor, anchor) and len(r.world.world.queue) == 0
    r.set_camera(position=[0.5, 1.2, 16.5])  # beyond trace.reanchor: a new anchor re-queues it all
    r.render(("depth",))
    assert np.array_equal(r.anchor, r.cam_origin)
    _drain(r)
    got = r.world.world.read(device.queue)
    want = _full_rebuild(r)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def _compare(r, a, b, id_fraction: float) -> None:
    """The module docstring's tolerances: frames ``a`` (world off) and ``b`` (world on)."""
    a, b = a.aovs, b.aovs
    same = a["id"] == b["id"]
    assert np.mean(~same) <= id_fraction, np.argwhere(~same)[:10]
    hit = (a["depth"] >= 0) & same
    fp = r.camera().footprint
    tol = float(r.settings["trace.hit_epsilon"]) * fp * a["depth"][hit] * 1.05 + 1e-5
    assert np.all(np.abs(a["depth"][hit] - b["depth"][hit]) <= tol)
    ang = np.degrees(np.arccos(np.clip(np.sum(a["normal"][hit] * b["normal"][hit], -1), -1, 1)))
    assert np.quantile(ang, 0.5) < 0.5 and np.quantile(ang, 0.9) < 6.0, np.quantile(ang, [0.5, 0.9])


def _world_on_off(sc, dev, **kw):
    # Without the start pass, so that what differs is the world field alone (with it the two step sequences
    # differ twice over: 0.31 % of IDs on random scene 0, at grazing rays).
    st = {"trace.start_tile": 0}
    st = {**MARCH_ONLY, **st}
    off = Renderer(sc, device=dev, settings=Settings.build(overrides={"accel.level": "culled", **st}), **kw)
    on = Renderer(sc, device=dev, settings=Settings.build(overrides={"accel.level": "world", **st}), **kw)
    return off, off.render(GBUF), on, on.render(GBUF)


@pytest.mark.parametrize("seed", [0, 1])
def test_lossless_random_scene(dev, seed):
    off, a, on, b = _world_on_off(random_scene(seed, 24, 45, 29), dev)
    _compare(off, a, b, 0.002)
    dist, _ = on.world.world.read(dev.queue)
    assert np.mean(dist >= on.world.world.switch) > 0.2  # the tracer really steps on it


def test_lossless_room(device):
    off, a, on, b = _world_on_off(Scene.load(REPO / "scenes" / "room.toml"), device, width=96, height=54)
    _compare(off, a, b, 0.003)


def test_mixed_scene_after_moves_lossless(device):
    """After moves (drained), world on still matches world off on the moved scene."""
    sc = _mixed_scene(8)
    kw = {"width": 32, "height": 24}
    r_on = Renderer(
        sc,
        device=device,
        settings=Settings.build(overrides={"accel.level": "world", "world.resolution": 32, **MARCH_ONLY}),
        **kw,
    )
    r_off = Renderer(
        sc, device=device, settings=Settings.build(overrides={"accel.level": "culled", **MARCH_ONLY}), **kw
    )
    r_on.render(("depth",))
    rng = np.random.default_rng(9)
    _random_moves(r_on, rng, 6, mesh_only=True)
    for i, o in enumerate(r_on.scene.objects):
        r_off.set_transform(i, position=list(o.position), rotation=list(o.rotation), scale=o.scale)
    _drain(r_on)
    _compare(r_off, r_off.render(GBUF), r_on.render(GBUF), 0.01)


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet", [1, 16])
def test_oclgrind_clean(capfd, packet):
    """world_update (full build, a move, invalidation), the world trace and the shadows that step on the
    world field, and an analytic move through the transform table, on a tiny frame."""
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    dev = oclgrind_device(packet)
    sc = random_scene(0, 3, 9, 3, lights=[{"position": [0.0, 3.0, 0.0], "intensity": 1.0}])
    r = Renderer(
        sc,
        device=dev,
        settings=Settings.build(
            overrides={"accel.level": "world", "world.resolution": 6, "world.budget": 20, **MARCH_ONLY}
        ),
        width=9,
        height=3,
    )
    r.render(GBUF)
    r.set_transform(1, position=[0.5, 0.0, -3.0])
    f = r.render(("color", *GBUF))
    assert r.dynamic == ((1,) if r.scene.objects[1].shape is not None else ())
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.any(f.aovs["depth"] > 0) and np.all(np.isfinite(f.color))
