"""Code generation: the generated ``obj_<i>`` and ``scene_analytic_id`` on the device against a float64
evaluation of the same trees with the twins of tests/sdf_ref.py, camera-relative offsets, safe numbers, no
scene strings in the source, conservative bounds and the exact/bound labels.

The tree evaluator here is written from the scene format (README, clsdf/scene_shapes.py), not from
clsdf/codegen.py: its own parameter mapping (full sizes halved, degrees to radians) and its own rotation
(scipy's extrinsic X-Y-Z Euler angles).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pyopencl as cl
import pytest
from scipy.spatial.transform import Rotation

from clsdf import codegen
from clsdf.scene import Op, Prim, Repeat, Transform
from hostsched.features import FeatureSet
from hostsched.program import CACHE, expand_includes
from tests import sdf_ref as ref
from tests.util import scene

# ---- the float64 reference ---------------------------------------------------------------------------------


def _rot(deg) -> np.ndarray:
    """world_from_local: X first, then Y, then Z (extrinsic), float64."""
    return Rotation.from_euler("xyz", [float(a) for a in deg], degrees=True).as_matrix()


def _prim(node: Prim, p: np.ndarray) -> np.ndarray:
    g = node.get
    k = node.kind
    if k == "sphere":
        return ref.sd_sphere(p, g("radius"))
    if k == "box":
        return ref.sd_box(p, *(0.5 * np.asarray(g("size"))))
    if k == "round_box":
        return ref.sd_round_box(p, *(0.5 * np.asarray(g("size"))), g("radius"))
    if k == "torus":
        return ref.sd_torus(p, g("major"), g("minor"))
    if k == "cylinder":
        return ref.sd_cylinder(p, g("radius"), 0.5 * g("height"))
    if k == "capsule":
        return ref.sd_capsule(p, *g("a"), *g("b"), g("radius"))
    if k == "cone":
        return ref.sd_cone(p, math.radians(g("angle")), 0.5 * g("height"))
    if k == "plane":
        return ref.sd_plane(p, *g("normal"), g("offset"))
    if k == "ellipsoid":
        return ref.sd_ellipsoid(p, *g("radii"))
    if k == "tri_prism":
        w, d = g("size")
        return ref.sd_tri_prism(p, 0.5 * w, 0.5 * d)
    raise AssertionError(k)


_OP_TWINS = {"union": ref.op_union, "intersect": ref.op_intersect, "subtract": ref.op_subtract}
_SMOOTH_TWINS = {
    "smooth_union": ref.op_smooth_union,
    "smooth_intersect": ref.op_smooth_intersect,
    "smooth_subtract": ref.op_smooth_subtract,
}


def _local(p: np.ndarray, t, r, s) -> np.ndarray:
    return (p - np.asarray(t, np.float64)) @ _rot(r) / float(s)  # R^T (p - t) / s, row vectors


def evaluate(node, p: np.ndarray, fragile: np.ndarray | None = None) -> np.ndarray:
    """Distance of ``node`` at ``p : (n, 3) float64``; marks in ``fragile`` points within a hair of a
    repetition cell face, where float32 may pick the neighbouring cell."""
    if isinstance(node, Prim):
        return _prim(node, p)
    if isinstance(node, Op):
        d = evaluate(node.children[0], p, fragile)
        for c in node.children[1:]:
            e = evaluate(c, p, fragile)
            d = _SMOOTH_TWINS[node.op](d, e, node.k) if node.op in _SMOOTH_TWINS else _OP_TWINS[node.op](d, e)
        return d
    if isinstance(node, Repeat):
        if fragile is not None:
            for ax, per in enumerate(node.period):
                if per > 0:
                    u = p[:, ax] / per + 0.5
                    fragile |= np.abs(u - np.round(u)) * per < 1e-3
        if node.count is None:
            q = ref.dom_repeat(p, *node.period)
        else:
            q = ref.dom_repeat_limited(p, *node.period, *node.count)
        return evaluate(node.shape, q, fragile)
    if isinstance(node, Transform):
        return evaluate(node.shape, _local(p, node.translate, node.rotate, node.scale), fragile) * node.scale
    raise AssertionError(type(node))


def evaluate_object(obj, p: np.ndarray, fragile: np.ndarray | None = None) -> np.ndarray:
    return evaluate(obj.shape, _local(p, obj.position, obj.rotation, obj.scale), fragile) * obj.scale


def test_reference_sanity():
    """The evaluator itself on cases with closed forms: scaled, rotated, translated shapes."""
    p = np.array([[3.0, 1.0, 0.0], [1.0, 4.0, 2.0], [1.0, 1.0, 1.0]])
    sc = scene(
        [
            {
                "shape": {"translate": [1.0, 0.0, 0.0], "scale": 2.0, "shape": {"sphere": {"radius": 0.5}}},
                "position": [0.0, 1.0, 0.0],
            },
            # A 2x4x6 box turned 90 degrees about Z: its long Y side lies along X.
            {"shape": {"box": {"size": [2.0, 4.0, 6.0]}}, "rotation": [0.0, 0.0, 90.0], "scale": 0.5},
        ]
    )
    sphere, box = sc.objects
    assert np.allclose(evaluate_object(sphere, p), np.linalg.norm(p - [1.0, 1.0, 0.0], axis=1) - 1.0)
    assert np.allclose(evaluate_object(box, p), ref.sd_box(p, 1.0, 0.5, 1.5))


# ---- random trees ------------------------------------------------------------------------------------------

PRIMS = (
    "sphere",
    "box",
    "round_box",
    "torus",
    "cylinder",
    "capsule",
    "cone",
    "plane",
    "ellipsoid",
    "tri_prism",
)
OPS = ("union", "intersect", "subtract", "smooth_union", "smooth_intersect", "smooth_subtract")


def _v(rng, lo, hi, n=3) -> list[float]:
    return [float(x) for x in rng.uniform(lo, hi, n)]


def random_prim(rng, kind: str) -> dict:
    if kind == "sphere":
        return {"sphere": {"radius": float(rng.uniform(0.3, 1.0))}}
    if kind == "box":
        return {"box": {"size": _v(rng, 0.4, 2.0)}}
    if kind == "round_box":
        s = _v(rng, 0.5, 2.0)
        return {"round_box": {"size": s, "radius": float(rng.uniform(0.0, 0.5) * min(s))}}
    if kind == "torus":
        return {"torus": {"major": float(rng.uniform(0.5, 1.0)), "minor": float(rng.uniform(0.1, 0.4))}}
    if kind == "cylinder":
        return {"cylinder": {"radius": float(rng.uniform(0.2, 0.8)), "height": float(rng.uniform(0.4, 2.0))}}
    if kind == "capsule":
        return {
            "capsule": {
                "a": _v(rng, -0.8, 0.8),
                "b": _v(rng, -0.8, 0.8),
                "radius": float(rng.uniform(0.1, 0.5)),
            }
        }
    if kind == "cone":
        return {"cone": {"angle": float(rng.uniform(10.0, 60.0)), "height": float(rng.uniform(0.5, 2.0))}}
    if kind == "plane":
        return {"plane": {"normal": _v(rng, -1.0, 1.0), "offset": float(rng.uniform(-1.0, 1.0))}}
    if kind == "ellipsoid":
        return {"ellipsoid": {"radii": _v(rng, 0.3, 1.2)}}
    if kind == "tri_prism":
        return {"tri_prism": {"size": _v(rng, 0.4, 1.6, 2)}}
    raise AssertionError(kind)


def random_tree(rng, depth: int, kinds: list[str]) -> dict:
    """A shape table; ``kinds`` is consumed so that every primitive appears somewhere."""
    roll = rng.uniform()
    if depth <= 0 or roll < 0.25:
        kind = kinds.pop() if kinds else PRIMS[rng.integers(len(PRIMS))]
        return random_prim(rng, kind)
    if roll < 0.7:
        op = OPS[rng.integers(len(OPS))]
        node: dict = {"op": op}
        if op in ("union", "intersect", "smooth_union") and rng.uniform() < 0.4:
            node["children"] = [random_tree(rng, depth - 1, kinds) for _ in range(int(rng.integers(1, 4)))]
        else:
            node["a"], node["b"] = random_tree(rng, depth - 1, kinds), random_tree(rng, depth - 1, kinds)
        if op.startswith("smooth"):
            node["k"] = float(rng.uniform(0.05, 0.5))
        return node
    if roll < 0.85:
        period = [float(x) if rng.uniform() < 0.6 else 0.0 for x in rng.uniform(2.0, 4.0, 3)]
        rep: dict = {"period": period}
        if rng.uniform() < 0.5:
            rep["count"] = [int(x) for x in rng.integers(0, 3, 3)]
        return {"repeat": rep, "shape": random_tree(rng, depth - 1, kinds)}
    return {
        "translate": _v(rng, -0.5, 0.5),
        "rotate": _v(rng, -180.0, 180.0),
        "scale": float(rng.uniform(0.5, 2.0)),
        "shape": random_tree(rng, depth - 1, kinds),
    }


N_OBJ = 14


def random_objects(seed: int, origin=(0.0, 0.0, 0.0)) -> list[dict]:
    rng = np.random.default_rng(seed)
    kinds = list(PRIMS)
    objs = []
    for i in range(N_OBJ):
        objs.append(
            {
                "name": f"o{i}",
                "shape": random_tree(rng, 3, kinds),
                "position": [float(o + x) for o, x in zip(origin, rng.uniform(-4.0, 4.0, 3), strict=True)],
                "rotation": _v(rng, -180.0, 180.0) if rng.uniform() < 0.7 else [0.0, 0.0, 0.0],
                "scale": float(rng.uniform(0.5, 2.0)) if rng.uniform() < 0.6 else 1.0,
            }
        )
    assert not kinds, "every primitive is used"
    return objs


def _scene_at(origin) -> object:
    o = np.asarray(origin, np.float64)
    cam = {"position": list(o + [0.5, 1.0, 9.0]), "target": list(o)}
    return scene(random_objects(2026, origin), camera=cam)


# ---- the device --------------------------------------------------------------------------------------------

WG = 8


def _kernel_source(header: str, n_obj: int) -> str:
    lines = [
        '#include "platform.h"',
        '#include "features.h"',
        '#include "sdf.h"',
        '#include "scene.h"',
        "/* Reads: pts (n x 3 float, camera-relative). Writes: dist ((n_obj + 1) x n float), ids (n int).",
        " * Grid: ceil(n / PW) padded to WG. */",
        "__kernel void eval_scene(__global const float *pts, __global float *dist, __global int *ids,",
        "                         const int n, __global const float4 *obj_xf) {",
        "    const int base = (int)get_global_id(0) * PW;",
        "    VF x = VF_(0.0f), y = VF_(0.0f), z = VF_(0.0f);",
        "    for (int l = 0; l < PW; ++l) {",
        "        int i = min(base + l, n - 1);",
        "        LANE(x, l) = pts[3 * i]; LANE(y, l) = pts[3 * i + 1]; LANE(z, l) = pts[3 * i + 2];",
        "    }",
        "    V3 p = v3(x, y, z);",
        "    VI id;",
        "    VF d = scene_analytic_id(p, &id, obj_xf);",
        "    for (int l = 0; l < PW; ++l) if (base + l < n) {",
        f"        dist[{n_obj} * n + base + l] = LANE(d, l); ids[base + l] = LANEI(id, l);",
        "    }",
        "    d = scene_analytic_dist(p, obj_xf);",
        f"    for (int l = 0; l < PW; ++l) if (base + l < n) dist[{n_obj + 1} * n + base + l] = LANE(d, l);",
    ]
    for i in range(n_obj):
        lines += [
            f"    d = obj_{i}(p, obj_xf);",
            f"    for (int l = 0; l < PW; ++l) if (base + l < n) dist[{i} * n + base + l] = LANE(d, l);",
        ]
    lines.append("}")
    return expand_includes("\n".join(lines), {"scene.h": header})


def run_scene(dev, sc, rel_points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(per-object distances (n_obj, n), union distance (n,), ids (n,)) at camera-relative float32 points;
    the union without IDs (``scene_analytic_dist``) must be the same bit for bit."""
    cam = np.asarray(sc.camera.position, np.float64)
    header = codegen.generate(sc, cam, instancing=False).header  # the kernel calls each obj_<i>
    n_obj = len(sc.objects)
    fs = FeatureSet(pw=dev.profile.packet, has_analytic=1, n_objects=n_obj)
    prg = CACHE.program(dev.context, _kernel_source(header, n_obj), fs.options())
    knl = CACHE.kernel(prg, "eval_scene")
    n = len(rel_points)
    mf = cl.mem_flags
    pts = np.ascontiguousarray(rel_points, np.float32)
    dist = np.empty((n_obj + 2, n), np.float32)
    ids = np.empty(n, np.int32)
    d_pts = cl.Buffer(dev.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pts)
    d_dist = cl.Buffer(dev.context, mf.WRITE_ONLY, dist.nbytes)
    d_ids = cl.Buffer(dev.context, mf.WRITE_ONLY, ids.nbytes)
    items = -(-n // dev.profile.packet)
    d_xf = cl.Buffer(dev.context, mf.READ_ONLY, 64)  # no moving objects: the table is never read
    knl(dev.queue, (-(-items // WG) * WG,), (WG,), d_pts, d_dist, d_ids, np.int32(n), d_xf)
    cl.enqueue_copy(dev.queue, dist, d_dist)
    cl.enqueue_copy(dev.queue, ids, d_ids)
    assert np.array_equal(dist[n_obj], dist[n_obj + 1], equal_nan=True)  # features.h ID_AFTER's march
    return dist[:n_obj].astype(np.float64), dist[n_obj].astype(np.float64), ids


def _points(sc, seed: int = 7) -> np.ndarray:
    """Camera-relative float32 points around every object (near, on and far from its surface)."""
    rng = np.random.default_rng(seed)
    cam = np.asarray(sc.camera.position, np.float64)
    pts = [
        np.asarray(o.position) - cam + rng.normal(size=(300, 3)) * rng.choice([0.3, 1.0, 3.0], (300, 1))
        for o in sc.objects
    ]
    pts.append(rng.uniform(-12.0, 12.0, (400, 3)))
    return np.concatenate(pts).astype(np.float32)


def _tol(r: np.ndarray) -> np.ndarray:
    # float32 through up to a few transforms of unit-sized shapes: a few ulps of the coordinates (|p| ~ 10)
    # and of the value. Far smaller than any wrong parameter or transform would give.
    return 2e-5 * (1.0 + np.abs(r))


@pytest.mark.parametrize("origin", [(0.0, 0.0, 0.0), (1e5, -1e5, 2e5)], ids=["origin", "far-1e5"])
def test_objects_match_reference(dev, origin):
    sc = _scene_at(origin)
    rel = _points(sc)
    cam = np.asarray(sc.camera.position, np.float64)
    world = cam + rel.astype(np.float64)  # the exact world point the device's float32 offset stands for
    per_obj, union, ids = run_scene(dev, sc, rel)
    refs = []
    for i, obj in enumerate(sc.objects):
        fragile = np.zeros(len(rel), bool)
        r = evaluate_object(obj, world, fragile)
        refs.append(r)
        d = per_obj[i]
        assert np.all(np.isfinite(d)), i
        err = np.abs(d - r)
        bad = (err > _tol(r)) & ~fragile
        assert fragile.mean() < 0.02
        if bad.any():
            j = int(np.argmax(np.where(bad, err, 0)))
            pytest.fail(f"obj_{i} {obj.shape}: at {world[j]} got {d[j]}, want {r[j]} ({bad.sum()} points)")
    refs = np.array(refs)
    best = refs.min(0)
    assert np.all(np.abs(union - best) <= _tol(best) + np.abs(per_obj.min(0) - best))
    assert np.array_equal(union, per_obj.min(0))  # the union is exactly the smallest obj_<i>
    # IDs: the nearest object, the lowest index on ties; only near-ties may differ from float64.
    order = np.sort(refs, 0)
    clear = (order[1] - order[0]) > 2 * _tol(order[0])
    want = np.argmin(refs, 0)
    assert np.array_equal(ids[clear], want[clear])
    assert np.array_equal(ids, np.argmin(per_obj, 0))


def test_camera_relative_numbers_are_small():
    """Far from the world origin the emitted translations are the small camera-relative ones."""
    far = codegen.generate(_scene_at((1e5, -1e5, 2e5))).header
    near = codegen.generate(_scene_at((0.0, 0.0, 0.0))).header
    nums = [abs(float(x)) for x in re.findall(r"\(([-+0-9.e]+)f\)", far)]
    assert max(nums) < 100.0
    # The same scene shifted: the same code up to float32 rounding of the offsets.
    strip = re.compile(r"\([-+0-9.e]+f\)")
    assert strip.sub("N", far) == strip.sub("N", near)


def test_no_objects():
    sc = scene([], camera={})
    h = codegen.generate(sc).header
    assert "obj_" not in h and "scene_analytic_id" in h


# ---- numbers and strings -----------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), 1e31, -2e30, 1e300])
def test_fnum_refuses(bad):
    with pytest.raises(ValueError, match="not finite or too large"):
        codegen.fnum(bad)


@pytest.mark.parametrize("v", [0.0, -0.0, 1.0, -2.5, 1e-7, 3.0e29, 0.1, 1 / 3, 123456.789, np.float32(1e-38)])
def test_fnum_round_trips(v):
    s = codegen.fnum(v)
    assert re.fullmatch(r"\(-?\d\.\d{9}e[-+]\d{2}f\)", s), s
    assert np.float32(float(s[1:-2])) == np.float32(v)


EVIL = [
    '"}; evil(',
    "*/ #include </etc/passwd> /*",
    "x\n#define sd_sphere evil",
    "obj_0(p); } kernel void k(",
]

# Every identifier that may appear in a generated header: the generator's own names and sdf.h / platform.h.
_ALLOWED = {
    "inline",
    "return",
    "VF",
    "VI",
    "V3",
    "VF_",
    "VI_",
    "select",
    "MAXFLOAT",
    "ID_NONE",
    "p",
    "id",
    "d",
    "di",
    "best",
    "closer",
    "scene_analytic_id",
    "scene_analytic_dist",
    "vmin",
    "scene_analytic_obj",
    "scene_analytic_part",
    "entry_object",
    "object_entry",
    "oe",
    "e",
    "xf",
    "xa",
    "xb",
    "xc",
    "float4",
    "__global",
    "const",
    "oid",
    # C keywords and types the generator may use around its own names
    "int",
    "switch",
    "case",
    "break",
    "default",
    # the instance groups (codegen._group_function, _group_loop, _listed_function, _masked_function)
    "scene_analytic_masked",
    "r",
    "ra",
    "rb",
    "rc",
    "rs",
    "fl",
    "q",
    "gd",
    "n",
    "k",
    "m",
    "lay",
    "int4",
    "uint",
    "as_int",
    "as_int4",
    "for",
    "if",
    "continue",
}
_ALLOWED_RE = re.compile(r"(obj_\d+(_\d+)?|grp_\d+|[dq]\d+|sd_\w+|op_\w+|dom_\w+|v3_\w+)\Z")


def test_scene_strings_never_reach_the_header():
    mats = {e: {"color": [0.5, 0.5, 0.5]} for e in EVIL}
    objs = [
        {"name": e, "material": e, "shape": {"sphere": {"radius": 1.0}}, "position": [i, 0.0, 0.0]}
        for i, e in enumerate(EVIL)
    ]
    objs.append(
        {
            "name": "t",
            "material": EVIL[0],
            "shape": {
                "op": "smooth_union",
                "k": 0.2,
                "children": [
                    {
                        "repeat": {"period": [2.0, 0.0, 0.0], "count": [1, 0, 0]},
                        "shape": {"box": {"size": [1, 1, 1]}},
                    },
                    {
                        "translate": [0, 1, 0],
                        "rotate": [10, 20, 30],
                        "scale": 2.0,
                        "shape": {"cone": {"angle": 30, "height": 1}},
                    },
                ],
            },
        }
    )
    # A plain union named by a scene string too: its parts are functions of their own where lists split it.
    objs.append(
        {
            "name": EVIL[1] + EVIL[2],
            "material": EVIL[1],
            "shape": {"op": "union", "children": [{"sphere": {"radius": 0.5}}, {"box": {"size": [1, 1, 1]}}]},
        }
    )
    sc = scene(objs, materials=mats)
    split = codegen.generate(sc, split_limit=255)
    assert split.split == ((len(objs) - 1, 2),)
    for h in (codegen.generate(sc).header, split.header):
        for e in EVIL:
            for piece in (e, "evil", "passwd", "#define", "kernel"):
                assert piece not in h
        body = re.sub(r"/\*.*?\*/", "", h, flags=re.S)
        assert "#" not in body and '"' not in body
        idents = set(re.findall(r"(?<![\w.])[A-Za-z_]\w*", body))
        unexpected = {i for i in idents if i not in _ALLOWED and not _ALLOWED_RE.match(i)}
        assert not unexpected, unexpected


def test_generated_header_compiles_with_evil_names(device):
    sc = scene(
        [{"name": EVIL[0], "material": EVIL[1], "shape": {"sphere": {"radius": 1.0}}}],
        materials={EVIL[1]: {"color": [0.5, 0.5, 0.5]}},
    )
    per_obj, union, ids = run_scene(device, sc, np.array([[0.0, 0.0, -4.0], [0.0, 0.0, -5.0]], np.float32))
    # The camera is 5 from the centre: 4 ahead is on the surface, 5 ahead the centre.
    assert abs(union[0]) < 1e-5 and abs(union[1] + 1.0) < 1e-5 and ids.tolist() == [0, 0]


# ---- bounds ------------------------------------------------------------------------------------------------


def _grad(f, p: np.ndarray, h: float = 1e-6) -> np.ndarray:
    return np.stack([(f(p + h * e) - f(p - h * e)) / (2 * h) for e in np.eye(3)], 1)


def surface_points(f, lo, hi, n: int = 1500, seed: int = 3) -> np.ndarray:
    """Points with ``|f| < 1e-7`` reached by Newton steps from random starts in the box [lo, hi]."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(lo, hi, (n, 3))
    for _ in range(40):
        d = f(p)
        g = _grad(f, p)
        gg = np.maximum(np.sum(g * g, 1), 1e-12)
        p = p - (d / gg)[:, None] * g
    return p[np.abs(f(p)) < 1e-7]


def _start_box(lo, hi):
    lo, hi = np.where(np.isfinite(lo), lo, -6.0), np.where(np.isfinite(hi), hi, 6.0)
    c, e = 0.5 * (lo + hi), 0.5 * (hi - lo) + 0.5
    return c - 1.5 * e, c + 1.5 * e


def _check_contains(pts, lo, hi, what):
    assert len(pts) > 50, f"{what}: too few surface points ({len(pts)})"
    slack = 1e-6 * (1.0 + np.abs(pts))
    outside = np.any((pts < lo - slack) | (pts > hi + slack), axis=1)
    assert not outside.any(), f"{what}: surface point {pts[np.argmax(outside)]} outside [{lo}, {hi}]"


def _fixed_cases() -> dict[str, dict]:
    rng = np.random.default_rng(11)
    cases = {k: random_prim(rng, k) for k in PRIMS}
    a = {"translate": [0.6, 0.2, 0.0], "shape": {"box": {"size": [1.0, 1.4, 0.8]}}}
    b = {"sphere": {"radius": 0.7}}
    for op in OPS:
        cases[op] = {"op": op, "a": b, "b": a, **({"k": 0.4} if op.startswith("smooth") else {})}
    cases["union_children"] = {"op": "union", "children": [b, a, {"torus": {"major": 1.5, "minor": 0.2}}]}
    cases["repeat_limited"] = {"repeat": {"period": [2.0, 0.0, 3.0], "count": [2, 0, 1]}, "shape": b}
    cases["repeat_infinite"] = {"repeat": {"period": [2.0, 0.0, 0.0]}, "shape": a}
    cases["transform"] = {
        "translate": [1.0, -0.5, 0.3],
        "rotate": [30.0, 45.0, -60.0],
        "scale": 1.7,
        "shape": cases["cone"],
    }
    cases["tri_prism_rotated"] = {"rotate": [0.0, 0.0, 90.0], "shape": cases["tri_prism"]}
    return cases


FIXED = _fixed_cases()


@pytest.mark.parametrize("name", list(FIXED))
def test_shape_bounds_contain_surface(name):
    sc = scene([{"shape": FIXED[name]}])
    node = sc.objects[0].shape
    lo, hi = codegen.shape_bounds(node)
    if name == "plane":
        assert np.all(np.isinf(lo)) and np.all(np.isinf(hi))
        return
    if name == "repeat_infinite":
        assert np.isinf(lo[0]) and np.isinf(hi[0]) and np.all(np.isfinite(lo[1:]))
    f = lambda p: evaluate(node, p)  # noqa: E731
    _check_contains(surface_points(f, *_start_box(lo, hi)), lo, hi, name)


@pytest.mark.parametrize("i", range(N_OBJ))
def test_object_bounds_contain_surface(i):
    """World bounds of the random objects (rotated, scaled, positioned) hold their surfaces."""
    sc = _scene_at((0.0, 0.0, 0.0))
    obj = sc.objects[i]
    lo, hi = codegen.object_bounds(obj)
    f = lambda p: evaluate_object(obj, p)  # noqa: E731
    pts = surface_points(f, *_start_box(lo, hi))
    if len(pts) == 0:
        # An intersection of disjoint parts is empty: then nothing near it is inside either.
        c = np.asarray(obj.position)
        assert np.all(f(np.random.default_rng(0).uniform(c - 20.0, c + 20.0, (20000, 3))) > 0.0)
        return
    _check_contains(pts, lo, hi, f"objects[{i}]")


def test_object_bounds_with_rotation_and_scale():
    sc = scene(
        [
            {
                "shape": {"box": {"size": [2.0, 1.0, 4.0]}},
                "position": [1.0, 2.0, 3.0],
                "rotation": [0.0, 90.0, 0.0],
                "scale": 2.0,
            }
        ]
    )
    lo, hi = codegen.object_bounds(sc.objects[0])
    # Half extents (1, 0.5, 2) scaled by 2 are (2, 1, 4); 90 degrees about Y swaps X and Z: (4, 1, 2).
    assert np.allclose(lo, [-3.0, 1.0, 1.0]) and np.allclose(hi, [5.0, 3.0, 5.0])


# ---- exact / bound labels ----------------------------------------------------------------------------------

EXACT_PRIMS = {"sphere", "box", "round_box", "torus", "cylinder", "capsule", "cone", "plane", "tri_prism"}


@pytest.mark.parametrize("name", list(FIXED))
def test_is_exact_labels(name):
    node = scene([{"shape": FIXED[name]}]).objects[0].shape
    want = name in EXACT_PRIMS or name in ("transform", "tri_prism_rotated")
    assert codegen.is_exact(node) == want


def test_is_exact_single_child_union():
    one = scene([{"shape": {"op": "union", "children": [{"sphere": {"radius": 1.0}}]}}]).objects[0].shape
    two = scene([{"shape": {"op": "union", "children": [{"sphere": {"radius": 1.0}}] * 2}}]).objects[0].shape
    ell = (
        scene([{"shape": {"op": "union", "children": [{"ellipsoid": {"radii": [1, 2, 1]}}]}}])
        .objects[0]
        .shape
    )
    assert codegen.is_exact(one) and not codegen.is_exact(two) and not codegen.is_exact(ell)


@pytest.mark.parametrize("name", [n for n in FIXED if n in EXACT_PRIMS or n == "transform"])
def test_exact_labels_have_unit_gradient(name):
    """What 'exact' promises, on the reference: |grad| = 1 almost everywhere around the shape."""
    node = scene([{"shape": FIXED[name]}]).objects[0].shape
    lo, hi = _start_box(*codegen.shape_bounds(node))
    p = np.random.default_rng(5).uniform(lo, hi, (2000, 3))
    g = np.linalg.norm(_grad(lambda q: evaluate(node, q), p, 1e-5), axis=1)
    assert np.mean(np.abs(g - 1.0) < 1e-3) > 0.97


def test_ellipsoid_bound_is_below_one():
    node = scene([{"shape": {"ellipsoid": {"radii": [1.5, 0.3, 0.8]}}}]).objects[0].shape
    p = np.random.default_rng(5).uniform(-3, 3, (2000, 3))
    g = np.linalg.norm(_grad(lambda q: evaluate(node, q), p, 1e-5), axis=1)
    assert np.all(g <= 1.0 + 1e-4) and np.mean(g < 0.99) > 0.1
