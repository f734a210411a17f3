"""Hit refinement (trace.refine, kernels/include/march.h) against exact intersections.

Analytic references are closed form where one exists (sphere, box by slabs, plane, float64 numpy) and the
float64 bisected root of clsdf/reference.py otherwise (torus, CSG subtraction); meshes against Embree's exact
ray-mesh depth (clsdf/reference.py trace_meshes). Errors are in pixel footprints (|t - t_ref| / (footprint x
t_ref)) over pixels where both hit the same object, which leaves out the silhouettes' ambiguous pixels; the
hit/miss disagreement is bounded separately.
"""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.reference import reference_frame
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings
from tests.conftest import REPO
from tests.util import scene

TARGET_PX = 1.0  # issue 15: depth p99 at most one pixel footprint on analytic scenes, at the default preset


def _frame(sc: Scene, dev, w: int, h: int, **over):
    st = Settings.build(scene_settings=sc.settings, overrides=over)
    r = Renderer(sc, device=dev, settings=st, width=w, height=h)
    return r, r.render(("depth", "normal", "id", "steps"))


def _closed_form(
    rays: np.ndarray, o: np.ndarray, objs: list[tuple[str, dict]]
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest t (inf on a miss) and object index of each ray against spheres, axis-aligned boxes, planes."""
    best = np.full(rays.shape[:-1], np.inf)
    idx = np.full(rays.shape[:-1], -1)
    for i, (kind, a) in enumerate(objs):
        c = np.asarray(a.get("center", (0.0, 0.0, 0.0)), np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            if kind == "sphere":
                oc = o - c
                b = rays @ oc
                disc = b * b - (oc @ oc - a["radius"] ** 2)
                t = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
            elif kind == "box":
                half = 0.5 * np.asarray(a["size"], np.float64)
                t0 = (c - half - o) / rays
                t1 = (c + half - o) / rays
                tn = np.minimum(t0, t1).max(-1)
                tf = np.maximum(t0, t1).min(-1)
                t = np.where((tn <= tf) & (tn > 0), tn, np.inf)
            else:  # plane n . p = offset
                n = np.asarray(a["normal"], np.float64)
                t = (a["offset"] - o @ n) / (rays @ n)
                t = np.where(t > 0, t, np.inf)
        nearer = t < best
        best = np.where(nearer, t, best)
        idx = np.where(nearer, i, idx)
    return best, idx


def _errors(r, f, t_ref: np.ndarray, id_ref: np.ndarray) -> tuple[np.ndarray, float]:
    """Pixel-footprint errors where both hit the same object; the share of pixels whose hit/miss differs."""
    d = f.aovs["depth"].astype(np.float64)
    hit, ref_hit = d >= 0, np.isfinite(t_ref) & (t_ref >= 0) & (t_ref < r.trace_params().far)
    both = hit & ref_hit & (f.aovs["id"].astype(np.int64) == id_ref)
    err = np.abs(d[both] - t_ref[both]) / (r.camera().footprint * t_ref[both])
    return err, float(np.mean(hit != ref_hit))


_CLOSED = [
    ("sphere", {"radius": 1.0, "center": (0.3, 0.1, -0.2)}),
    ("box", {"size": (1.2, 0.8, 1.6), "center": (-1.3, -0.2, 0.4)}),
    ("plane", {"normal": (0.0, 1.0, 0.0), "offset": -1.0}),
]


def _closed_scene(cam: dict) -> Scene:
    objs = []
    for kind, a in _CLOSED:
        if kind == "plane":
            objs.append({"shape": {"plane": {"normal": list(a["normal"]), "offset": a["offset"]}}})
        else:
            shape = {k: (list(v) if isinstance(v, tuple) else v) for k, v in a.items() if k != "center"}
            objs.append({"shape": {kind: shape}, "position": list(a["center"])})
    return scene(objs, camera=cam)


@pytest.mark.parametrize(
    "cam",
    [
        {"position": [1.5, 1.2, 5.0], "target": [0.0, -0.3, 0.0], "resolution": [96, 64]},
        # Grazing: the eye a little above the plane, looking along it (most floor rays under 10 degrees).
        {"position": [0.0, -0.75, 6.0], "target": [0.0, -0.9, 0.0], "resolution": [96, 64], "fov": 50.0},
    ],
    ids=["oblique", "grazing"],
)
def test_closed_form_shapes(dev, cam):
    """Sphere, box and plane: the refined depth's p99 is within the target, far below the unrefined one's,
    and refinement moves no hit out of the picture (hit/miss as exact at all but silhouette pixels)."""
    sc = _closed_scene(cam)
    r, f = _frame(sc, dev, *cam["resolution"])
    t_ref, id_ref = _closed_form(r.camera().rays(), np.asarray(cam["position"], np.float64), _CLOSED)
    err, hm = _errors(r, f, t_ref, id_ref)
    r0, f0 = _frame(sc, dev, *cam["resolution"], **{"trace.refine": 0})
    err0, hm0 = _errors(r0, f0, t_ref, id_ref)
    p99, p99_0 = np.percentile(err, 99), np.percentile(err0, 99)
    assert p99 <= TARGET_PX, (p99, p99_0)
    assert p99 < 0.5 * p99_0, (p99, p99_0)
    assert hm <= max(hm0, 0.01), (hm, hm0)

    # Signed: the unrefined march always stops short (the issue measured -3.6e-3 of t, the reference preset
    # -3.8e-4); refined, within 2e-4 and a fifth of the unrefined bias (grazing, measured -1.06e-4).
    def bias(fr):
        d = fr.aovs["depth"].astype(np.float64)
        both = (d >= 0) & (t_ref < r.trace_params().far) & (fr.aovs["id"] == id_ref)
        return float(np.mean((d[both] - t_ref[both]) / t_ref[both]))

    b, b0 = bias(f), bias(f0)
    assert abs(b) < 2e-4 and abs(b) < 0.2 * abs(b0), (b, b0)


def test_analytic_objects_pass_by_beside_a_mesh_field(dev):
    """trace.pass_by auto: a ray passing an analytic silhouette by marches on in a scene that holds a mesh
    field too (auto used to mean off with any mesh field: the room's floor and pillars kept its depth p99 at
    62 px). Small spheres before a far wall, a teapot field beside them, against the float64 reference
    (clsdf/reference.py, Embree for the mesh) over every pixel whose exact hit is analytic, whatever object
    the render stopped at (a ray stopped beside a silhouette is the error pass-by removes): within the target;
    with pass-by off, as before, far above it. Pixels within two of the mesh's exact silhouette are left out:
    there auto keeps the hit band's stop, as it must for a thin part of a field."""
    objs = [{"shape": {"plane": {"normal": [0.0, 0.0, 1.0], "offset": -4.0}}}]
    objs += [
        {"shape": {"sphere": {"radius": 0.22}}, "position": [0.9 * (i - 3), 0.8 * (j - 1.5), 0.0]}
        for i in range(7)
        for j in range(4)
    ]
    teapot = {
        "mesh": str(REPO / "scenes" / "assets" / "teapot.ply"),
        "field": {"resolution": 48},
        "position": [3.6, -1.6, 0.0],
        "rotation": [-90.0, 30.0, 0.0],
        "scale": 0.012,
    }
    sc = scene([*objs, teapot], camera={"position": [0.0, 0.0, 7.0], "resolution": [96, 64], "fov": 50.0})
    mesh_id = len(objs)
    p99 = {}
    for mode in ("auto", "off"):
        r, f = _frame(sc, dev, 96, 64, **{"trace.pass_by": mode})
        ref = reference_frame(r)
        d = f.aovs["depth"].astype(np.float64)
        near = ref.id == mesh_id
        assert near.sum() > 20  # the teapot is in view
        for _ in range(2):  # two pixels around it
            near = (
                near | np.roll(near, 1, 0) | np.roll(near, -1, 0) | np.roll(near, 1, 1) | np.roll(near, -1, 1)
            )
        both = (d >= 0) & (ref.depth >= 0) & ~near
        p99[mode] = float(
            np.percentile(np.abs(d - ref.depth)[both] / (r.camera().footprint * ref.depth[both]), 99)
        )
    assert p99["auto"] <= TARGET_PX and p99["off"] > 5 * TARGET_PX, p99


def test_curved_and_csg(dev):
    """Torus and a CSG subtraction (a box with a cylinder bored through it) against the float64 bisected
    root of clsdf/reference.py."""
    sc = scene(
        [
            {
                "shape": {"torus": {"major": 1.0, "minor": 0.35}},
                "position": [-0.9, 0.0, 0.0],
                "rotation": [60, 0, 0],
            },
            {
                "shape": {
                    "op": "subtract",
                    "a": {"box": {"size": [1.4, 1.4, 1.4]}},
                    "b": {"cylinder": {"radius": 0.45, "height": 3.0}},
                },
                "position": [1.1, 0.0, 0.0],
                "rotation": [35, 20, 0],
            },
        ],
        camera={"position": [0.0, 1.0, 4.5], "target": [0.0, 0.0, 0.0], "resolution": [96, 64]},
    )
    r, f = _frame(sc, dev, 96, 64)
    ref = reference_frame(r)
    err, hm = _errors(r, f, np.where(ref.depth >= 0, ref.depth, np.inf), ref.id)
    assert np.percentile(err, 99) <= TARGET_PX, np.percentile(err, 99)
    assert hm <= 0.01, hm


@pytest.mark.parametrize("level", ["culled", "naive", "perbox"])
@pytest.mark.parametrize(
    "cam",
    [
        {"position": [1.5, 1.2, 5.0], "target": [0.0, -0.3, 0.0], "resolution": [96, 64]},
        {"position": [0.0, -0.75, 6.0], "target": [0.0, -0.9, 0.0], "resolution": [96, 64], "fov": 50.0},
    ],
    ids=["oblique", "grazing"],
)
def test_zone_refines_early_within_the_target(dev, level, cam):
    """trace.zone (march.h MARCH_ZONE): rays at analytic objects start refining within 2 hit bands. Against the
    closed-form intersections the refined depth stays within the target, no more hits leave or enter the
    picture than unrefined (a root beyond the far plane is a miss), the IDs match, and the rays take fewer
    steps on the whole than without the zone (its point)."""
    sc = _closed_scene(cam)
    base = {"accel.level": level}
    t_ref = id_ref = None
    out = {}
    for name, over in (("off", {}), ("zone", {"trace.zone": 2.0}), ("unrefined", {"trace.refine": 0})):
        r, f = _frame(sc, dev, *cam["resolution"], **base, **over)
        if t_ref is None:
            t_ref, id_ref = _closed_form(r.camera().rays(), np.asarray(cam["position"], np.float64), _CLOSED)
        out[name] = (f, *_errors(r, f, t_ref, id_ref))
    (f_off, _, _), (f_z, err, hm), (_, _, hm0) = out["off"], out["zone"], out["unrefined"]
    assert np.percentile(err, 99) <= TARGET_PX, np.percentile(err, 99)
    assert hm <= max(hm0, 0.01), (hm, hm0)
    hit = f_z.aovs["depth"] >= 0
    assert np.mean(f_z.aovs["id"][hit] == id_ref[hit]) >= 0.99
    s_off, s_z = f_off.aovs["steps"].astype(np.int64), f_z.aovs["steps"].astype(np.int64)
    assert s_z.sum() < s_off.sum(), (s_z.sum(), s_off.sum())


@pytest.mark.parametrize("level", ["culled", "naive", "perbox"])
def test_check_angle_skips_the_check_only_at_face_on_hits(dev, level):
    """trace.check_angle (march.h MARCH_FACE_COS): a hit whose distance fell at least cos(angle) per unit t
    over its last step keeps the march's secant with no check sample. Looking down on the closed-form scene at
    65 degrees: hits within 55 degrees of their exact normal take a step fewer (measured 99.6 %); hits beyond
    75 degrees keep their depth and normal bit for bit on the sphere (the box's grazing rays beside an edge
    may fall faster: measured 85.5 % unchanged); the depth stays within the target (p99 0.025 -> 0.080 px
    measured). At 0, the default, nothing changes. (perbox's steps add up over the boxes a ray is traced in:
    a sphere's grazing ray is face-on in the plane's box.)"""
    cam = {"position": [0.5, 4.0, 3.5], "target": [0.0, -0.5, 0.0], "resolution": [96, 64]}
    sc = _closed_scene(cam)
    base = {"accel.level": level}
    r0, f0 = _frame(sc, dev, 96, 64, **base, **{"trace.check_angle": 0})
    _, fd = _frame(sc, dev, 96, 64, **base)
    r1, f1 = _frame(sc, dev, 96, 64, **base, **{"trace.check_angle": 65})
    for k in ("depth", "normal", "id") + (("steps",) if level != "perbox" else ()):  # perbox's: below
        assert np.array_equal(f0.aovs[k], fd.aovs[k]), k
    o = np.asarray(cam["position"], np.float64)
    t_ref, id_ref = _closed_form(r0.camera().rays(), o, _CLOSED)
    cos = np.abs(np.sum(reference_frame(r0).normal * r0.camera().rays(), -1))  # the exact normals
    s0, s1 = f0.aovs["steps"].astype(np.int64), f1.aovs["steps"].astype(np.int64)
    face = (id_ref >= 0) & (cos >= np.cos(np.radians(55.0)))
    graze = (id_ref >= 0) & (cos <= np.cos(np.radians(75.0)))
    assert face.sum() > 3000 and (graze & (id_ref == 0)).sum() > 30, (face.sum(), graze.sum())
    # perbox's steps vary between runs at some pixels (50-65 of 6,144 at packet 1 on PoCL; its G-buffer not):
    # a box's rays stop at the key stored when they start, which depends on the order the boxes run in
    assert np.mean((s1 < s0)[face]) >= (0.95 if level == "perbox" else 0.98), np.mean((s1 < s0)[face])
    same = (f0.aovs["depth"] == f1.aovs["depth"]) & np.all(f0.aovs["normal"] == f1.aovs["normal"], -1)
    assert same[graze & (id_ref == 0)].all()
    assert np.mean(same[graze]) >= 0.75, np.mean(same[graze])
    err0, hm0 = _errors(r0, f0, t_ref, id_ref)
    err1, hm1 = _errors(r1, f1, t_ref, id_ref)
    assert np.percentile(err1, 99) <= TARGET_PX, (np.percentile(err0, 99), np.percentile(err1, 99))
    assert hm1 <= max(hm0, 0.01), (hm0, hm1)


@pytest.mark.parametrize("level", ["naive", "culled", "perbox", "hybrid"])
def test_every_level_refines(device, level):
    """The per-box and hybrid paths and the single kernel refine too: each level's G-buffer meets the target
    against the exact one, on the room's analytic objects (fields left out: their error is the field's)."""
    sc = Scene.load(REPO / "scenes" / "room.toml")
    r, f = _frame(sc, device, 160, 90, **{"accel.level": level})
    ref = reference_frame(r)
    err, _ = _errors(r, f, np.where(ref.depth >= 0, ref.depth, np.inf), ref.id)
    analytic = np.isin(ref.id, [i for i, o in enumerate(sc.objects) if o.shape is not None])
    d = f.aovs["depth"].astype(np.float64)
    both = (d >= 0) & (ref.depth >= 0) & (f.aovs["id"].astype(np.int64) == ref.id) & analytic
    e = np.abs(d[both] - ref.depth[both]) / (r.camera().footprint * ref.depth[both])
    assert np.percentile(e, 99) <= TARGET_PX, (level, np.percentile(e, 99))


def test_packet_and_scalar_forms_agree(device, scalar_device):
    """Both kernel forms give the same refined G-buffer within the hit band (the lanes of a packet march
    together but each refines on its own samples)."""
    sc = Scene.load(REPO / "scenes" / "room.toml")
    (ra, fa), (_, fb) = (_frame(sc, d, 96, 54) for d in (device, scalar_device))
    a, b = fa.aovs, fb.aovs
    same = (a["id"] == b["id"]) & (a["depth"] >= 0)
    assert same.mean() >= 0.99
    band = np.abs(a["depth"] - b["depth"])[same] / (ra.camera().footprint * a["depth"][same])
    assert np.percentile(band, 99.5) <= 0.5 * ra.trace_params().hit_epsilon


def test_mesh_hits_within_a_cell(device):
    """The teapot (an open mesh, 128-node field, as the issue's): hits within one field cell of Embree's
    exact depth: measured 98.97 % with pass-by on (99.4 % unrefined at hit_epsilon 0.05: the field's own
    error at silhouettes is the rest), 97.9 % by default (pass-by off with mesh fields), 75.5 % unrefined."""
    sc = scene(
        [
            {
                "mesh": str(REPO / "scenes" / "assets" / "teapot.ply"),
                "field": {"resolution": 128},
                "position": [0.0, -0.6, 0.0],
                "rotation": [-90.0, 30.0, 0.0],
                "scale": 0.02,
            }
        ],
        camera={"position": [0.0, 1.2, 4.0], "target": [0.0, 0.1, 0.0], "resolution": [120, 80], "fov": 35.0},
    )
    r, f = _frame(sc, device, 120, 80)
    ref = reference_frame(r)
    cell = float(next(iter(r.fields.values())).cell) * float(sc.objects[0].scale)
    d = f.aovs["depth"].astype(np.float64)
    both = (d >= 0) & (ref.depth >= 0)
    assert both.mean() > 0.15  # the teapot fills much of the view
    within = np.mean(np.abs(d[both] - ref.depth[both]) <= cell)
    r0, f0 = _frame(sc, device, 120, 80, **{"trace.refine": 0})
    d0 = f0.aovs["depth"].astype(np.float64)
    both0 = (d0 >= 0) & (ref.depth >= 0)
    within0 = np.mean(np.abs(d0[both0] - ref.depth[both0]) <= cell)
    assert within >= 0.97 and within0 < 0.8, (within, within0)
    # With pass-by (off by default with mesh fields, to keep their thin parts: trace.pass_by).
    rp, fp_ = _frame(sc, device, 120, 80, **{"trace.pass_by": "on"})
    dp = fp_.aovs["depth"].astype(np.float64)
    bp = (dp >= 0) & (ref.depth >= 0)
    assert (
        np.mean(np.abs(dp[bp] - ref.depth[bp]) <= cell) >= 0.985
    )  # measured 98.97 %: the 99 % target missed


def _mesh_case(name: str, rotation, height: float, field: dict | None = None) -> Scene:
    """One mesh of the repository standing on a plane, ``height`` tall, turned 30 degrees, 128-node field
    (the issue's cases), at 240x160."""
    from clsdf.scenegen import mesh_bounds, place_mesh
    from clsdf.transform import rotation_matrix

    path = REPO / "scenes" / "assets" / name
    lo, hi = mesh_bounds(path)
    scale = height / float(np.abs(rotation_matrix(rotation) @ (hi - lo))[1])
    rot = (rotation[0], rotation[1] + 30.0, rotation[2])
    pos = [float(v) for v in place_mesh(lo, hi, rot, scale, (0.0, -0.6, 0.0))]
    obj = {"mesh": str(path), "field": {"resolution": 128, **(field or {})}, "position": pos}
    obj.update(rotation=list(rot), scale=float(scale))
    return scene(
        [obj, {"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": -0.62}}}],
        camera={
            "position": [0.0, 1.2, 4.0],
            "target": [0.0, 0.1, 0.0],
            "resolution": [240, 160],
            "fov": 35.0,
        },
    )


def _within_cell(r, f, ref) -> float:
    from clsdf.measure import mesh_hit_cells

    e = mesh_hit_cells(r, f.aovs["depth"], ref)
    assert e.size > 1000, e.size  # the mesh fills much of the view
    return float(np.mean(e <= 1.0))


@pytest.mark.parametrize(
    "name, rotation, height",
    [
        ("knot.ply", (0.0, 0.0, 0.0), 1.4),  # closed
        ("dragon.ply", (0.0, 0.0, 0.0), 1.4),  # small holes
        ("bowl.ply", (180.0, 0.0, 0.0), 0.8),  # open: a hemisphere shell
    ],
)
def test_mesh_hits_within_a_cell_at_whole_fields(device, name, rotation, height):
    """The issue's three kinds of mesh (closed, with holes, open), 128-node fields, 240x160: at least 99 % of
    the mesh hits within one field cell of Embree's exact depth at the defaults. Each field lost no part
    (Field.whole), so hits take trace.mesh_epsilon's band; at trace.hit_epsilon's (the band of before) the
    grazing rays beside a silhouette stop short of it. Measured (Intel, PoCL alike): knot 99.75 % (98.92 % in
    the wide band), dragon 99.50 % (94.51 %), bowl 99.72 % (99.72 %)."""
    sc = _mesh_case(name, rotation, height)
    r, f = _frame(sc, device, 240, 160)
    assert next(iter(r.fields.values())).whole
    ref = reference_frame(r)
    within = _within_cell(r, f, ref)
    assert within >= 0.99, within
    if name == "dragon.ply":
        rw, fw = _frame(sc, device, 240, 160, **{"trace.mesh_epsilon": 0.5})
        assert _within_cell(rw, fw, ref) < 0.97


@pytest.mark.parametrize(
    "level, form", [("naive", "packet"), ("deferred", "packet"), ("perbox", "packet"), ("hybrid", "packet"),
                    ("culled", "scalar"), ("perbox", "scalar")]
)  # fmt: skip
def test_every_level_takes_the_mesh_band(device, scalar_device, level, form):
    """The single kernel, the fullscreen trace without tile lists and the per-box paths read the whole flag
    too (scene_eval.h, scene_listed.h, trace_box.cl), in both kernel forms: the knot's hits within a cell."""
    sc = _mesh_case("knot.ply", (0.0, 0.0, 0.0), 1.4)
    dev = device if form == "packet" else scalar_device
    r, f = _frame(sc, dev, 240, 160, **{"accel.level": level})
    assert _within_cell(r, f, reference_frame(r)) >= 0.99


def test_outline_pixels_mark_object_edges_and_depth_steps():
    """clsdf.measure.outline_pixels on a G-buffer built by hand: another object or a miss beside a pixel, or a
    depth step of more than OUTLINE_STEP_CELLS of the pixel's own cells, makes it an outline; a slant within
    the step does not, and an analytic object (no cells) has outlines only where the ID changes."""
    from types import SimpleNamespace

    from clsdf.measure import OUTLINE_STEP_CELLS, outline_pixels

    ids = np.zeros((5, 8), np.int64)
    ids[:, 6:] = 1  # object 1 (analytic) on the right
    depth = np.tile(np.linspace(1.0, 1.14, 8), (5, 1))  # a slant of 0.02 a pixel: 0.2 cells, no step
    depth[0, 0] = -1.0  # a miss in the corner
    depth[2, 2] += (OUTLINE_STEP_CELLS + 1.0) * 0.1  # a part of object 0 behind the rest: a step
    depth[4, 7] = 9.0  # a depth step on the analytic object: no outline there
    cells = np.array([0.1, np.inf])
    got = outline_pixels(SimpleNamespace(id=ids, depth=depth), cells)
    want = np.zeros_like(got)
    want[:, 5:7] = True  # both sides of the ID change
    want[0, 0] = want[0, 1] = want[1, 0] = True  # the miss and its neighbours
    want[2, 2] = want[1, 2] = want[3, 2] = want[2, 1] = want[2, 3] = True  # the step and its neighbours
    assert np.array_equal(got, want), np.argwhere(got != want)


def test_a_field_that_lost_a_part_keeps_the_wide_band(device):
    """The teapot at 128 nodes loses one node's worth of a thin part (clsdf.thin.lost_nodes), so it keeps
    trace.hit_epsilon's band, which shows such parts' dips (tests/test_extremes.py::test_thin_mesh, the plate):
    trace.mesh_epsilon changes nothing there. With field.thin (a shell around the lost part) it is whole and
    takes the mesh band."""
    sc = _mesh_case("teapot.ply", (-90.0, 0.0, 0.0), 1.2)
    r, f = _frame(sc, device, 240, 160)
    fld = next(iter(r.fields.values()))
    assert not fld.whole and fld.lost_nodes > 0
    _, fw = _frame(sc, device, 240, 160, **{"trace.mesh_epsilon": 0.5})
    assert np.array_equal(f.aovs["depth"], fw.aovs["depth"])
    st = _mesh_case("teapot.ply", (-90.0, 0.0, 0.0), 1.2, field={"thin": 1.0})
    rt, ft = _frame(st, device, 240, 160)
    assert next(iter(rt.fields.values())).whole
    _, ftw = _frame(st, device, 240, 160, **{"trace.mesh_epsilon": 0.5})
    assert not np.array_equal(ft.aovs["depth"], ftw.aovs["depth"])
    # Its hits fall short of 99 % within a cell only at the outlines, where a field a fraction of a cell off
    # the mesh puts grazing rays on the other side (measured: 100.00 % away from them, 92.91 % at them, which
    # hold 15.4 % of the hits; 98.91 % over all; perf/README.md, "Mesh hits at the outlines").
    from clsdf.measure import mesh_hit_split

    inner, edge = mesh_hit_split(rt, ft.aovs["depth"], reference_frame(rt))
    assert inner.size > 4000 and edge.size > 500, (inner.size, edge.size)
    assert np.mean(inner <= 1.0) >= 0.99, np.mean(inner <= 1.0)


def test_check_angle_reaches_the_kernels_as_a_cosine_in_255ths():
    """TraceParams.refine_arg carries cos(check_angle) in bits 16-23 (march.h MARCH_FACE_COS), 0 when off;
    the other bits (samples, pass-by) are left as they were."""
    from hostsched.stages.trace import TraceParams, face_cos_bits

    assert face_cos_bits(0.0) == 0
    assert face_cos_bits(65.0) == round(255 * np.cos(np.radians(65.0))) == 108
    assert face_cos_bits(75.0) == 66  # the setting's limit: q <= 1 / cos < MARCH_REACH_LAST (4)
    assert face_cos_bits(1e-6) == 255
    bits = [face_cos_bits(a) for a in np.linspace(1.0, 75.0, 40)]
    assert bits == sorted(bits, reverse=True)
    p = TraceParams(refine=4, pass_by="analytic", check_angle=65.0)
    assert p.refine_arg == 4 | 256 | 108 << 16
    assert TraceParams(refine=4, pass_by="analytic").refine_arg == 4 | 256


def _crease_scene() -> Scene:
    """Objects that meet in creases: two overlapping spheres, a box sunk into them, a slab they rest on, and
    two equal tori (one instance group)."""
    objs = [
        {"shape": {"box": {"size": [6.0, 0.4, 6.0]}}, "position": [0.0, -1.2, 0.0]},
        {"shape": {"sphere": {"radius": 1.0}}, "position": [-0.5, 0.0, 0.0]},
        {"shape": {"sphere": {"radius": 0.8}}, "position": [0.6, 0.0, 0.2]},
        {
            "shape": {"box": {"size": [0.9, 0.9, 0.9]}},
            "position": [0.1, -0.7, 0.8],
            "rotation": [0.0, 30.0, 0.0],
        },
        {"shape": {"torus": {"major": 0.6, "minor": 0.2}}, "position": [-1.6, -0.8, 1.2]},
        {"shape": {"torus": {"major": 0.6, "minor": 0.2}}, "position": [1.7, -0.8, 1.0]},
    ]
    return scene(
        objs, camera={"position": [0.4, 1.6, 4.5], "target": [0.0, -0.4, 0.0], "resolution": [96, 64]}
    )


@pytest.mark.parametrize("level", ["naive", "deferred", "culled"])
@pytest.mark.parametrize("refine", [0, 4])
def test_analytic_ids_are_the_nearest_object_at_the_hit(dev, level, refine):
    """Without mesh fields the march evaluates distances alone and each hit takes its ID once, at its final
    point (features.h ID_AFTER): that ID is the float64 nearest object there, at every level and in both
    forms, the creases included, wherever the nearest is clear of the second by more than float32 noise."""
    from tests.test_codegen import evaluate_object

    sc = _crease_scene()
    r, f = _frame(sc, dev, 96, 64, **{"accel.level": level, "trace.refine": refine})
    d = f.aovs["depth"].astype(np.float64)
    hit = d >= 0
    assert hit.mean() > 0.5
    cam = np.asarray(sc.camera.position, np.float64)
    pts = cam + r.camera().rays()[hit] * d[hit][:, None]
    dist = np.array([evaluate_object(o, pts) for o in sc.objects])
    order = np.sort(dist, 0)
    clear = order[1] - order[0] > 1e-4 * (1.0 + d[hit])
    assert clear.mean() > 0.97
    got = f.aovs["id"][hit].astype(np.int64)
    want = np.argmin(dist, 0)
    wrong = np.flatnonzero(clear & (got != want))
    assert wrong.size == 0, (wrong.size, got[wrong][:5], want[wrong][:5])
