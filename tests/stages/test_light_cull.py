"""light_cull: lists against a float64 twin; lossless (factors equal with and without lists); overflow."""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from clsdf import codegen
from clsdf.render import Renderer
from clsdf.settings import Settings
from hostsched.profile import Profiler
from hostsched.stages.light_cull import LIST_ALL, LIST_MAX, LIST_STRIDE, bounds_table, cells
from tests.conftest import REPO
from tests.stages import effects_ref as ref
from tests.util import scene

PLANE = {"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": 0.0}}}
CAM = {"position": [0.0, 4.0, 9.0], "target": [0.0, 0.5, 0.0], "resolution": [40, 24]}
LIGHTS = [{"position": [2.0, 5.0, 1.0]}, {"position": [-4.0, 3.0, -2.0]}]


def _spread(n=14):
    rng = np.random.default_rng(7)
    objs = [PLANE]
    for i in range(n):
        x, z = rng.uniform(-5, 5), rng.uniform(-4, 3)
        if i % 2:
            objs.append({"shape": {"sphere": {"radius": 0.4}}, "position": [x, 0.4, z]})
        else:
            objs.append(
                {
                    "shape": {"box": {"size": [0.6, 1.2, 0.6]}},
                    "position": [x, 0.6, z],
                    "rotation": [0.0, 30.0, 0.0],
                }
            )
    return objs


def _clump(n=LIST_MAX + 9):
    # More objects near every cell than a list holds: lists overflow and fall back to every object.
    return [PLANE] + [
        {
            "shape": {"sphere": {"radius": 0.15}},
            "position": [0.35 * (i % 6) - 0.9, 0.15 + 0.3 * (i // 6), 0.0],
        }
        for i in range(n)
    ]


def _factors(objs, dev, cull, **extra):
    s = {"light_cull.enabled": int(cull), "shadow.divisor": 1, "ao.divisor": 1, "ao.radius": 0.8, **extra}
    r = Renderer(scene(objs, camera=CAM, lights=LIGHTS), device=dev, settings=Settings.build(overrides=s))
    return r, r.render(("depth", "shadow", "ao"))


@pytest.mark.parametrize("objs", [_spread(), _clump()], ids=["spread", "clump"])
@pytest.mark.parametrize("form", ["packet", "scalar"])
def test_lossless(objs, form, device, scalar_device):
    dev = device if form == "packet" else scalar_device
    r, on = _factors(objs, dev, True)
    assert "light_cull" in r.info()["stages"]
    r2, off = _factors(objs, dev, False)
    assert "light_cull" not in r2.info()["stages"]
    for k in ("shadow", "ao"):
        assert np.array_equal(on.aovs[k], off.aovs[k]), (k, np.abs(on.aovs[k] - off.aovs[k]).max())
    assert on.aovs["shadow"].min() < 0.5 and on.aovs["ao"].min() < 0.9  # there is something to lose


def _spread_unions():
    """_spread's objects grouped three by three into plain unions (their offsets as translates): objects whose
    parts lie apart, between the floor and a lone sphere (so the entries and objects interleave)."""
    rng = np.random.default_rng(11)
    objs = [PLANE]
    for g in range(4):
        parts = []
        for k in range(3):
            x, z = rng.uniform(-5, 5), rng.uniform(-4, 3)
            prim = {"sphere": {"radius": 0.4}} if k % 2 else {"box": {"size": [0.6, 1.2, 0.6]}}
            parts.append({"translate": [x, 0.4 if k % 2 else 0.6, z], "shape": prim})
        objs.append({"shape": {"op": "union", "children": parts}})
        if g == 1:
            objs.append({"shape": {"sphere": {"radius": 0.5}}, "position": [0.5, 0.5, 1.0]})
    return objs


@pytest.mark.parametrize("form", ["packet", "scalar"])
def test_lists_of_parts_are_lossless(form, device, scalar_device):
    """With tile_cull.split (the default) the light lists hold the tile lists' entries: each part of a plain
    union its own bounds and bit. The shadow and AO factors equal those without light lists and those with
    whole objects, byte for byte; and the parts are listed apart (a cell lists one part of a union without
    another)."""
    dev = device if form == "packet" else scalar_device
    objs = _spread_unions()
    r, parts = _factors(objs, dev, True)
    assert r.gen.split == ((1, 3), (2, 3), (4, 3), (5, 3)) and r.effects.n_entries == 14
    _, whole = _factors(objs, dev, True, **{"tile_cull.split": 0})
    _, off = _factors(objs, dev, False)
    for k in ("shadow", "ao"):
        assert np.array_equal(parts.aovs[k], off.aovs[k]), k
        assert np.array_equal(parts.aovs[k], whole.aovs[k]), k
    assert parts.aovs["shadow"].min() < 0.5 and parts.aovs["ao"].min() < 0.9
    hs, ha = _run_lists(r, parts.aovs["depth"])
    sets = [x for x in (_as_set(v) for v in ha.reshape(-1, LIST_STRIDE)) if x is not None]
    assert any(1 in x and 2 not in x for x in sets) or any(2 in x and 1 not in x for x in sets)


def _segment_meets_box(a, b, lo, hi):
    d = b - a
    t0, t1 = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-20:
            if a[k] < lo[k] or a[k] > hi[k]:
                return False
        else:
            u0, u1 = (lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]
            t0, t1 = max(t0, min(u0, u1)), min(t1, max(u0, u1))
    return t0 <= t1


def _run_lists(r, depth):
    """The light_cull stage alone on a read-back depth buffer: (shadow lists, ao lists) as numpy arrays."""
    e = r.effects
    ctx, q = r.device.context, r.device.queue
    cam = r.camera()
    cw, ch = cells(cam.width, cam.height)
    mf = cl.mem_flags
    dbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(depth, np.float32))
    sl = cl.Buffer(ctx, mf.READ_WRITE, e.n_lights * cw * ch * LIST_STRIDE)
    al = cl.Buffer(ctx, mf.READ_WRITE, cw * ch * LIST_STRIDE)
    e.light_cull.enqueue(
        Profiler(enabled=False),
        q,
        cam,
        e.cull_params(cam.footprint),
        dbuf,
        e.entry_bounds,
        e.entry_bounds_soa,
        e.n_entries,
        e.lights,
        e.n_lights,
        sl,
        al,
        e.dummy,
    )
    hs = np.empty((e.n_lights, ch, cw, LIST_STRIDE), np.uint8)
    ha = np.empty((ch, cw, LIST_STRIDE), np.uint8)
    cl.enqueue_copy(q, hs, sl)
    cl.enqueue_copy(q, ha, al)
    return hs, ha


def _as_set(lst):
    n = int(lst[0])
    return None if n == LIST_ALL else set(int(v) for v in lst[1 : 1 + n])


def test_lists_against_twin(device):
    objs = _spread()
    r = Renderer(
        scene(objs, camera={**CAM, "resolution": [96, 56]}, lights=LIGHTS),
        device=device,
        settings=Settings.build(overrides={"ao.radius": 0.8}),
    )
    f = r.render(("depth",))
    cam = r.camera()
    depth = f.aovs["depth"]
    hs, ha = _run_lists(r, depth)
    o = cam.position
    boxes = bounds_table([codegen.object_bounds(ob) for ob in r.scene.objects], o)
    p = r.effects.cull_params(cam.footprint)
    spheres = ref.cell_spheres(depth.astype(np.float64), cam.rays())
    n_obj = len(objs)
    counts, ao_counts = [], []
    for (cy, cx), sph in spheres.items():
        if sph is None:
            assert ha[cy, cx, 0] == 0 and np.all(hs[:, cy, cx, 0] == 0)
            continue
        c, rad, tmax = sph
        for j, li in enumerate(LIGHTS):
            L = np.asarray(li["position"], np.float64) - o
            reach = rad + 1e-5 * tmax + p.shadow_offset * tmax + p.bias_max
            margin = p.shadow_margin * (np.linalg.norm(L - c) + reach)
            got = _as_set(hs[j, cy, cx])
            assert got is not None  # 15 objects never overflow here
            counts.append(len(got))
            for i in range(n_obj):
                lo, hi = boxes[i, 0, :3].astype(np.float64), boxes[i, 1, :3].astype(np.float64)
                # Inside a thin shell around the boundary, float32 may decide either way.
                inner = _segment_meets_box(
                    c, L, lo - (reach + margin) * 0.999 + 1e-4, hi + (reach + margin) * 0.999 - 1e-4
                )
                outer = _segment_meets_box(
                    c, L, lo - (reach + margin) * 1.001 - 1e-4, hi + (reach + margin) * 1.001 + 1e-4
                )
                assert (not inner or i in got) and (outer or i not in got), (cy, cx, j, i)
        reach = rad + 1e-5 * tmax + 2 * (p.ao_offset * tmax + p.bias_max + p.ao_radius)
        got = _as_set(ha[cy, cx])
        ao_counts.append(len(got))
        for i in range(n_obj):
            lo, hi = boxes[i, 0, :3].astype(np.float64), boxes[i, 1, :3].astype(np.float64)
            dist = np.linalg.norm(np.maximum(np.maximum(lo - c, c - hi), 0))
            if dist < reach * 0.999 - 1e-4:
                assert i in got
            if dist > reach * 1.001 + 1e-4:
                assert i not in got
    # The lists do cull. AO lists are local (radius 0.8); shadow lists cover the capsule toward the light with
    # the step clamp's margin (2 / k of the light distance), which in this small, dense scene is most of it.
    assert np.mean(ao_counts) < 0.5 * n_obj and np.mean(counts) < 0.9 * n_obj, (
        np.mean(ao_counts),
        np.mean(counts),
    )


def _lists_by_lanes(r, depth, lanes):
    """The lists of a LightCull built with ``lanes`` objects per test, on ``r``'s tables and ``depth``."""
    from hostsched.stages.light_cull import LightCull

    e = r.effects
    kept = e.light_cull
    try:
        e.light_cull = LightCull(r.device.context, kept.features, lanes=lanes)
        assert e.light_cull.vec == (lanes == 8)
        return _run_lists(r, depth)
    finally:
        e.light_cull = kept


def _used(lists):
    """Each list's count and IDs, the bytes past them zeroed (the kernel leaves them as they were)."""
    a = lists.reshape(-1, LIST_STRIDE).copy()
    n = np.where(a[:, 0] == LIST_ALL, 0, a[:, 0]).astype(np.int64)
    a[np.arange(LIST_STRIDE)[None, :] > n[:, None]] = 0
    return a


@pytest.mark.parametrize("what", ["spread", "clump", "room"])
def test_eight_object_lanes_give_the_same_lists(device, what):
    """The object loops eight objects at a time (light_cull.cl LC_VEC, PoCL's CPU devices: DeviceProfile
    cull_lanes) against one at a time: the same bytes, shadow lists (two lights) and AO lists alike; with
    lists that overflow (clump), split parts and mesh fields (the room, 16 objects: a partial second lane
    group), and cells without a surface (the spread scene's sky)."""
    from clsdf.scene import Scene

    if what == "room":
        sc = Scene.load(REPO / "scenes" / "room.toml")
        r = Renderer(sc, device=device, width=64, height=36)
    else:
        objs = _spread() if what == "spread" else _clump()
        r = Renderer(
            scene(objs, camera={**CAM, "resolution": [44, 26]}, lights=LIGHTS),
            device=device,
            settings=Settings.build(overrides={"ao.radius": 0.8}),
        )
    depth = r.render(("depth",)).aovs["depth"]
    one = _lists_by_lanes(r, depth, 1)
    eight = _lists_by_lanes(r, depth, 8)
    for a, b in zip(one, eight, strict=True):
        assert np.array_equal(_used(a), _used(b))
    counts = _used(one[0])[:, 0]
    assert counts.max() > 0 and (what != "clump" or np.any(counts == LIST_ALL))
    if what == "spread":
        assert np.any(depth < 0)  # some cells see no surface


@pytest.mark.oclgrind
def test_eight_object_lanes_oclgrind_clean(capfd):
    """The eight-object loops under Oclgrind (which runs the one-object form by its profile): the rows of the
    bounds' struct-of-arrays copy are read in whole float8s, the last one partly padding."""
    from clsdf.scene import Scene
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    dev = oclgrind_device(1)
    r = Renderer(Scene.load(REPO / "scenes" / "room.toml"), device=dev, width=9, height=5)
    depth = r.render(("depth",)).aovs["depth"]
    capfd.readouterr()
    hs, ha = _lists_by_lanes(r, depth, 8)
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.all(hs[..., 0] > 0) and np.all(ha[..., 0] > 0)  # a closed hall: every cell sees its walls


def test_overflow_flags_all(device):
    r, f = _factors(_clump(), device, True)
    hs, ha = _run_lists(r, f.aovs["depth"])
    assert len(_clump()) > LIST_MAX
    assert np.any(ha[..., 0] == LIST_ALL) and np.any(hs[..., 0] == LIST_ALL)
    assert np.all((hs[..., 0] <= LIST_MAX) | (hs[..., 0] == LIST_ALL))


def test_no_lights_no_ao_no_light_cull(device):
    r = Renderer(
        scene(_spread(4), camera=CAM), device=device, settings=Settings.build(overrides={"ao.enabled": 0})
    )
    assert r.effects.light_cull is None
    # Only the primary path is left (with its tile lists at the default accel level): no effect stage at all.
    assert [s for s in r.info()["stages"] if s != "tile_cull"] == ["trace", "shade"]


def _many(n=300):
    """More objects than 8-bit cell lists hold: one small knot field instanced n times on a floor."""
    from tests.test_mesh_render import ASSETS

    knot = str(ASSETS / "knot.ply")
    cols = 20
    return [PLANE] + [
        {
            "mesh": knot,
            "field": {"resolution": 12},
            "position": [0.5 * (i % cols) - 4.75, 0.2 + 0.1 * (i % 3), 0.45 * (i // cols) - 5.0],
            "scale": 0.22,
        }
        for i in range(n - 1)
    ]


@pytest.mark.parametrize("form, cap", [("packet", 0), ("packet", 8), ("scalar", 0)])
def test_packet_lists_above_255_objects_are_lossless(form, cap, device, scalar_device):
    """Above 255 objects there are no cell lists; shadow and AO list objects per packet instead: the same
    factors, bit for bit, as walking every object, also where lists of ``cap`` IDs overflow."""
    dev = device if form == "packet" else scalar_device
    objs = _many()
    r, on = _factors(objs, dev, True, **{"light_cull.packet_max": cap})
    assert r.features.id_bits == 16 and r.effects.packet_cull and "light_cull" not in r.info()["stages"]
    assert r.features.packet_list == (cap or (300 if form == "packet" else 64))
    r2, off = _factors(objs, dev, False)
    assert not r2.effects.packet_cull
    for k in ("shadow", "ao"):
        assert np.array_equal(on.aovs[k], off.aovs[k]), (k, np.abs(on.aovs[k] - off.aovs[k]).max())
    assert on.aovs["shadow"].min() < 0.5 and on.aovs["ao"].min() < 0.9  # there is something to lose
