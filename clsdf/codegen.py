"""Scene tree to OpenCL C: the ``scene.h`` that the tracing kernels include.

Scene files are untrusted. The generator emits only identifiers from its own tables (``_PRIMS``, ``_OPS``) and
numbers that it formats itself from finite, range-checked floats; no string from a scene file ever reaches
the kernel source (object and material names appear nowhere in it).

Everything is in *anchor-relative* world space (scene space): the host subtracts the anchor, a recent camera
position, from every object's translation in float64 before rounding to float32, so precision does not depend
on where the scene sits (DESIGN.md, numerical stability). Kernels add the camera's offset from the anchor at
each entry to the scene (``SCENE_AT`` in kernels/include/scene_eval.h), so a camera move needs no new code
(``Renderer.reanchor_limit``).

The generated header defines, over the packet types of ``platform.h``:

- ``VF obj_<i>(V3 p, xf)`` for each analytic object ``i`` (its scene index, which is also its object ID);
  ``xf`` is the transform table of the moving ones (:func:`dynamic_table`; SCENE_PARAMS ``obj_xf``);
- ``VF scene_analytic_id(V3 p, VI *id, xf)``: the union over analytic objects and the ID of the nearest one (ties:
  lowest index). It is the only entry point, so that each kernel inlines the scene's code once;
- ``VF scene_analytic_obj(V3 p, int oid, xf)``: one object by its ID (a ``switch``; MAXFLOAT for a non-analytic
  ID), for walking a tile's object list (kernels/include/scene_listed.h). A kernel calls one of the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .scene import Object, Op, Prim, Repeat, Scene, Shape, Transform

_MAX_ABS = 1e30


def fnum(x: float) -> str:
    """A float as a C literal; refuses anything that is not a finite, reasonably sized number."""
    v = float(x)
    if not math.isfinite(v) or abs(v) > _MAX_ABS:
        raise ValueError(f"code generation: number {x!r} is not finite or too large")
    return f"({np.float32(v):.9e}f)"


def rotation_matrix(deg_xyz) -> np.ndarray:
    """``world_from_local`` rotation, applied X then Y then Z (``Rz @ Ry @ Rx``), float64."""
    ax, ay, az = (math.radians(float(a)) for a in deg_xyz)
    cx, sx, cy, sy, cz, sz = (
        math.cos(ax),
        math.sin(ax),
        math.cos(ay),
        math.sin(ay),
        math.cos(az),
        math.sin(az),
    )
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


# kind -> (C function, [(param, components, transform)]); transform maps the file's value to the argument.
_HALF = 0.5


def _prim_args(p: Prim) -> tuple[str, list[float]]:
    k = p.kind
    g = p.get
    if k == "sphere":
        return "sd_sphere", [g("radius")]
    if k == "box":
        s = g("size")
        return "sd_box", [s[0] * _HALF, s[1] * _HALF, s[2] * _HALF]
    if k == "round_box":
        s = g("size")
        return "sd_round_box", [s[0] * _HALF, s[1] * _HALF, s[2] * _HALF, g("radius")]
    if k == "torus":
        return "sd_torus", [g("major"), g("minor")]
    if k == "cylinder":
        return "sd_cylinder", [g("radius"), g("height") * _HALF]
    if k == "capsule":
        a, b = g("a"), g("b")
        return "sd_capsule", [*a, *b, g("radius")]
    if k == "cone":
        return "sd_cone", [math.radians(g("angle")), g("height") * _HALF]
    if k == "plane":
        return "sd_plane", [*g("normal"), g("offset")]
    if k == "ellipsoid":
        r = g("radii")
        return "sd_ellipsoid", list(r)
    if k == "tri_prism":
        s = g("size")
        return "sd_tri_prism", [s[0] * _HALF, s[1] * _HALF]
    raise ValueError(f"code generation: unknown primitive kind {k!r}")


_OPS = {
    "union": ("op_union", False),
    "intersect": ("op_intersect", False),
    "subtract": ("op_subtract", False),
    "smooth_union": ("op_smooth_union", True),
    "smooth_intersect": ("op_smooth_intersect", True),
    "smooth_subtract": ("op_smooth_subtract", True),
}

# Which primitives give exact distances (sdf.h says the same in its comments).
_EXACT = {"sphere", "box", "round_box", "torus", "cylinder", "capsule", "cone", "plane", "tri_prism"}


class _Emitter:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.n = 0

    def tmp(self, prefix: str) -> str:
        self.n += 1
        return f"{prefix}{self.n}"

    def shape(self, node: Shape, p: str) -> str:
        if isinstance(node, Prim):
            fn, args = _prim_args(node)
            d = self.tmp("d")
            self.lines.append(f"VF {d} = {fn}({p}, {', '.join(fnum(a) for a in args)});")
            return d
        if isinstance(node, Op):
            fn, smooth = _OPS[node.op]
            if not node.children:
                raise ValueError("code generation: operator without children")
            d = self.shape(node.children[0], p)
            for child in node.children[1:]:
                c = self.shape(child, p)
                nd = self.tmp("d")
                k = f", {fnum(node.k)}" if smooth else ""
                self.lines.append(f"VF {nd} = {fn}({d}, {c}{k});")
                d = nd
            return d
        if isinstance(node, Repeat):
            q = self.tmp("q")
            per = [fnum(v) for v in node.period]
            if node.count is None:
                self.lines.append(f"V3 {q} = dom_repeat({p}, {', '.join(per)});")
            else:
                cnt = [fnum(v) for v in node.count]
                self.lines.append(f"V3 {q} = dom_repeat_limited({p}, {', '.join(per + cnt)});")
            return self.shape(node.shape, q)
        if isinstance(node, Transform):
            q = self._local(p, node.translate, node.rotate, node.scale)
            d = self.shape(node.shape, q)
            if float(node.scale) != 1.0:
                nd = self.tmp("d")
                self.lines.append(f"VF {nd} = {d} * {fnum(node.scale)};")
                d = nd
            return d
        raise ValueError(f"code generation: unknown node {type(node).__name__}")

    def _local(self, p: str, translate, rotate, scale) -> str:
        """Emit ``local = R^T (p - t) / s``; returns the variable name."""
        q = p
        t = [float(v) for v in translate]
        if any(t):
            nq = self.tmp("q")
            self.lines.append(f"V3 {nq} = v3_addf({q}, {', '.join(fnum(-v) for v in t)});")
            q = nq
        if any(float(a) for a in rotate):
            rt = rotation_matrix(rotate).T
            nq = self.tmp("q")
            self.lines.append(f"V3 {nq} = v3_mat({q}, {', '.join(fnum(v) for v in rt.ravel())});")
            q = nq
        if float(scale) != 1.0:
            nq = self.tmp("q")
            self.lines.append(f"V3 {nq} = v3_scalef({q}, {fnum(1.0 / float(scale))});")
            q = nq
        return q


def object_function(index: int, obj: Object, cam: np.ndarray, slot: int | None = None) -> str:
    """``VF obj_<index>(V3 p, __global const float4 *xf)`` for one analytic object, in anchor-relative space.

    ``slot`` None: the pose is compiled in as literals. Otherwise the object moves (animated, or moved through
    ``Renderer.set_transform``): its pose is row ``slot`` of the transform table ``xf`` (:func:`dynamic_table`),
    read at run time, so moving it again rebuilds nothing."""
    e = _Emitter()
    if slot is None:
        pos = np.asarray(obj.position, np.float64) - cam
        q = e._local("p", pos, obj.rotation, obj.scale)
        d = e.shape(obj.shape, q)
        if float(obj.scale) != 1.0:
            nd = e.tmp("d")
            e.lines.append(f"VF {nd} = {d} * {fnum(obj.scale)};")
            d = nd
    else:
        k = 4 * int(slot)
        e.lines.append(f"const float4 xa = xf[{k}], xb = xf[{k + 1}], xc = xf[{k + 2}];")
        q = e.tmp("q")
        e.lines.append(
            f"V3 {q} = v3(v3_dotf(p, xa.x, xa.y, xa.z) + xa.w, v3_dotf(p, xb.x, xb.y, xb.z) + xb.w, "
            "v3_dotf(p, xc.x, xc.y, xc.z) + xc.w);"
        )
        d = e.shape(obj.shape, q)
        nd = e.tmp("d")
        e.lines.append(f"VF {nd} = {d} * xf[{k + 3}].x;")
        d = nd
    body = "\n    ".join(e.lines)
    return f"inline VF obj_{index}(V3 p, __global const float4 *xf) {{\n    {body}\n    return {d};\n}}\n"


def dynamic_table(scene: Scene, cam: np.ndarray, dynamic: tuple[int, ...]) -> np.ndarray:
    """The transform table of the moving analytic objects: (4 max(k, 1), 4) float32, row group ``slot`` for
    ``dynamic[slot]``: local_from_world (R^T / scale) in rows 0-2 with the anchor-relative translation in .w,
    the scale in row 3's x (distances scale back by it). Composed in float64."""
    t = np.zeros((max(len(dynamic), 1), 4, 4), np.float32)
    cam = np.asarray(cam, np.float64)
    for slot, i in enumerate(dynamic):
        o = scene.objects[i]
        s = float(o.scale)
        m = rotation_matrix(o.rotation).T / s
        t[slot, :3, :3] = m
        t[slot, :3, 3] = -m @ (np.asarray(o.position, np.float64) - cam)
        t[slot, 3, 0] = s
    return t.reshape(-1, 4)


@dataclass(frozen=True)
class GeneratedScene:
    header: str  # the text of scene.h
    analytic: tuple[int, ...]  # object indices that are analytic
    dynamic: tuple[int, ...] = ()  # analytic objects whose pose is read from the transform table, by slot


def generate(scene: Scene, cam: np.ndarray | None = None, dynamic: tuple[int, ...] = ()) -> GeneratedScene:
    """Generate ``scene.h`` for the analytic objects of ``scene``; ``cam`` is the origin of the literals (the anchor)."""
    cam = np.asarray(scene.camera.position if cam is None else cam, np.float64)
    dynamic = tuple(int(i) for i in dynamic if scene.objects[int(i)].shape is not None)
    slots = {i: k for k, i in enumerate(dynamic)}
    parts = ["/* scene.h: generated by clsdf.codegen for one scene; do not edit. */"]
    analytic = []
    for i, obj in enumerate(scene.objects):
        if obj.shape is not None:
            parts.append(object_function(i, obj, cam, slots.get(i)))
            analytic.append(i)
    uid = [
        "inline VF scene_analytic_id(V3 p, VI *id, __global const float4 *xf) {",
        "    VF d = VF_(MAXFLOAT);",
        "    VI best = VI_(ID_NONE);",
    ]
    for i in analytic:
        uid += [
            "    {",
            f"        VF di = obj_{i}(p, xf);",
            "        VI closer = di < d;",
            "        d = select(d, di, closer);",
            f"        best = select(best, VI_({i}), closer);",
            "    }",
        ]
    uid += ["    *id = best;", "    return d;", "}"]
    parts.append("\n".join(uid))
    parts.append(_listed_function(analytic))
    return GeneratedScene("\n".join(parts) + "\n", tuple(analytic), dynamic)


def _listed_function(analytic: list[int]) -> str:
    """``scene_analytic_obj``: a switch on the object ID with each ``obj_<i>`` called once (one call site)."""
    lines = ["inline VF scene_analytic_obj(V3 p, int oid, __global const float4 *xf) {", "    switch (oid) {"]
    lines += [f"    case {i}: return obj_{i}(p, xf);" for i in analytic]
    lines += ["    default: return VF_(MAXFLOAT);", "    }", "}"]
    return "\n".join(lines)


def is_exact(node: Shape) -> bool:
    """Whether the distance of ``node`` is exact everywhere (else it is a bound)."""
    if isinstance(node, Prim):
        return node.kind in _EXACT
    if isinstance(node, Op):
        return node.op == "union" and len(node.children) == 1 and is_exact(node.children[0])
    if isinstance(node, Repeat):
        return False
    if isinstance(node, Transform):
        return is_exact(node.shape)
    return False


def primitives_used(scene: Scene) -> list[str]:
    """Sorted primitive kinds and operators that the scene's analytic objects use."""
    seen: set[str] = set()

    def walk(n: Shape) -> None:
        if isinstance(n, Prim):
            seen.add(n.kind)
        elif isinstance(n, Op):
            seen.add(n.op)
            for c in n.children:
                walk(c)
        elif isinstance(n, Repeat):
            seen.add("repeat")
            walk(n.shape)
        elif isinstance(n, Transform):
            seen.add("transform")
            walk(n.shape)

    for o in scene.objects:
        if o.shape is not None:
            walk(o.shape)
    return sorted(seen)


INF = float("inf")


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def transform_box(lo, hi, translate, rotate_deg, scale) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of a local box after ``world = R (s local) + t``."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return np.full(3, -INF), np.full(3, INF)
    c = _box_corners(lo, hi) * float(scale)
    c = c @ rotation_matrix(rotate_deg).T + np.asarray(translate, np.float64)
    return c.min(0), c.max(0)


def shape_bounds(node: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Conservative axis-aligned bounds of a shape in its own frame (infinite where unbounded)."""
    if isinstance(node, Prim):
        k, g = node.kind, node.get
        if k == "sphere":
            r = g("radius")
            h = np.array([r, r, r])
        elif k in ("box", "round_box"):
            h = np.asarray(g("size"), np.float64) * 0.5
        elif k == "torus":
            a, b = g("major"), g("minor")
            h = np.array([a + b, b, a + b])
        elif k == "cylinder":
            h = np.array([g("radius"), g("height") * 0.5, g("radius")])
        elif k == "capsule":
            a, b, r = np.asarray(g("a")), np.asarray(g("b")), g("radius")
            return np.minimum(a, b) - r, np.maximum(a, b) + r
        elif k == "cone":
            hh = g("height") * 0.5
            rb = 2 * hh * math.tan(math.radians(g("angle")))
            h = np.array([rb, hh, rb])
        elif k == "ellipsoid":
            h = np.asarray(g("radii"), np.float64)
        elif k == "tri_prism":
            s = g("size")
            h = np.array([s[0] * 0.5, s[0] * 0.5, s[1] * 0.5])
        else:  # plane and anything unbounded
            return np.full(3, -INF), np.full(3, INF)
        return -h, h
    if isinstance(node, Op):
        boxes = [shape_bounds(c) for c in node.children]
        if node.op in ("union", "smooth_union"):
            lo = np.min([b[0] for b in boxes], 0)
            hi = np.max([b[1] for b in boxes], 0)
            if node.op == "smooth_union":
                lo, hi = lo - node.k, hi + node.k
            return lo, hi
        if node.op in ("intersect", "smooth_intersect"):
            return np.max([b[0] for b in boxes], 0), np.min([b[1] for b in boxes], 0)
        return boxes[0]  # subtraction never grows its first operand
    if isinstance(node, Repeat):
        lo, hi = shape_bounds(node.shape)
        per = np.asarray(node.period, np.float64)
        if node.count is None:
            rep = per > 0
            return np.where(rep, -INF, lo), np.where(rep, INF, hi)
        ext = per * np.asarray(node.count, np.float64)
        return lo - ext, hi + ext
    if isinstance(node, Transform):
        lo, hi = shape_bounds(node.shape)
        return transform_box(lo, hi, node.translate, node.rotate, node.scale)
    raise ValueError(f"unknown node {type(node).__name__}")


def object_bounds(obj: Object) -> tuple[np.ndarray, np.ndarray]:
    """World-space axis-aligned bounds of an analytic object."""
    lo, hi = shape_bounds(obj.shape)
    return transform_box(lo, hi, obj.position, obj.rotation, obj.scale)
