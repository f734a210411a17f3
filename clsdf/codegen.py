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

- ``VF obj_<i>(V3 p, xf)`` for each unique analytic object ``i`` (its scene index, which is also its object ID);
  ``xf`` is the transform table (:func:`transform_table`; SCENE_PARAMS ``obj_xf``) holding the moving ones' poses;
- ``VF grp_<g>(V3 p, r)`` for each instance group: analytic objects whose shape code is equal (two or more;
  pose and material may differ) share one function, posed by their record ``r`` in the same table, so that the
  code, and the build time, follow the distinct shapes and not the objects (issue 18; ``accel.instancing``);
- ``VF scene_analytic_id(V3 p, VI *id, xf)``: the union over analytic objects and the ID of the nearest one (ties:
  lowest index), each group a loop over its records. It is the only entry point, so that each kernel inlines
  the scene's code once; ``VF scene_analytic_dist(V3 p, xf)``, the same union's distance alone, is the march's
  in scenes without mesh fields, whose tracers take the ID once, at each hit's final point (features.h
  ``ID_AFTER``);
- ``VF scene_analytic_obj(V3 p, int oid, xf)``: one object by its ID (instanced ones through the table's object
  map, the others through a ``switch``; MAXFLOAT for a non-analytic ID), for walking a tile's object list
  (kernels/include/scene_listed.h). A kernel calls one of the two;
- ``VF scene_analytic_part(V3 p, int e, int oid, xf)`` and ``int entry_object(int e)``: a tile list's entry
  (``GeneratedScene.entries``): one part ``obj_<i>_<c>`` of an object listed by part (``tile_cull.split``,
  :func:`union_parts`), else the object through ``scene_analytic_obj``; and the entry's object ID;
- ``VF scene_analytic_masked(V3 p, m, d, xf)``: the instanced objects whose bit is set in a light-cull mask
  (hostsched/stages/light_cull.py emits the unique ones).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from .scene import Object, Op, Prim, Repeat, Scene, Shape, Transform
from .transform import INF, box_corners, rotation_matrix, rotation_shared, transform_box

_MAX_ABS = 1e30


def fnum(x: float) -> str:
    """A float as a C literal; refuses anything that is not a finite, reasonably sized number."""
    v = float(x)
    if not math.isfinite(v) or abs(v) > _MAX_ABS:
        raise ValueError(f"code generation: number {x!r} is not finite or too large")
    return f"({np.float32(v):.9e}f)"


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


def object_function(
    index: int, obj: Object, cam: np.ndarray, slot: int | None = None, name: str | None = None
) -> str:
    """``VF obj_<index>(V3 p, __global const float4 *xf)`` for one analytic object, in anchor-relative space
    (``name`` in place of ``obj_<index>``: a part's function, :func:`union_parts`).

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
    fn = name or f"obj_{index}"
    return f"inline VF {fn}(V3 p, __global const float4 *xf) {{\n    {body}\n    return {d};\n}}\n"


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


# Analytic instancing. Objects whose shape code is equal (the same tree and sizes; pose and material may
# differ) share one ``grp_<g>(V3 p, r)`` function, evaluated in a loop over the group's instance records in
# the transform table, so that the code (and the build time) follows the distinct shapes, not the objects.
# The table (float4 rows; :func:`transform_table`):
#   [0, 4 max(D, 1))      the D unique moving objects' poses (dynamic_table's layout, by slot);
#   DIR + g, g < G        group g: (first instance, instance count) as int bits in .x, .y;
#   DIR + G               (first instance row, first row of the object map) as int bits in .x, .y;
#   instance rows         4 per instance, grouped by g, ascending object ID within a group;
#   object map            one int per object ID: (g << 16) | instance, or -1 for an object not instanced.
# DIR and G are the only layout numbers in the code: adding objects of known shapes changes the table, not
# the code, so the build is reused. An instance record mirrors the literal code of a unique object
# (``_Emitter._local`` and the scale after the shape) operation for operation, with flags for the steps that
# the literal code leaves out, so an instanced object's distance is bit-identical to the literal one:
#   row 0-2: R^T (row-major) with -t in .w;  row 3: (1/s, s, object ID, flags) with ID and flags as int bits;
#   flags: 1 translate, 2 rotate, 4 scale.
_F_T, _F_R, _F_S = 1, 2, 4


def union_parts(obj: Object) -> tuple[Shape, ...]:
    """The children of an analytic object whose shape is a plain union of two or more, else ().

    The tile lists can bound them apart (``tile_cull.split``): ``min`` is exact, so the object's distance is
    the least of its parts' in any order, and the object transform and scale, applied to each part as to the
    whole (``min(a, b) * s == min(a * s, b * s)`` for s > 0), give each part's value bit for bit."""
    sh = obj.shape
    if isinstance(sh, Op) and sh.op == "union" and len(sh.children) >= 2:
        return tuple(sh.children)
    return ()


@dataclass(frozen=True)
class GeneratedScene:
    header: str  # the text of scene.h
    analytic: tuple[int, ...]  # object indices that are analytic
    dynamic: tuple[int, ...] = ()  # unique analytic objects whose pose is read from the table, by slot
    groups: tuple[tuple[int, ...], ...] = ()  # instanced objects, per shape group, ascending IDs
    n_objects: int = 0  # objects in the scene (the object map's length)
    split: tuple[tuple[int, int], ...] = ()  # (object, part count) of the objects listed by part, ascending

    @functools.cached_property
    def entries(self) -> tuple[tuple[int, int], ...]:
        """The tile lists' entries, ascending: (object, part) for each part of a split object, (object, -1)
        for every other object. An entry's index is what a list holds (kernels/include/scene_listed.h)."""
        parts = dict(self.split)
        out: list[tuple[int, int]] = []
        for i in range(self.n_objects):
            out += [(i, c) for c in range(parts[i])] if i in parts else [(i, -1)]
        return tuple(out)

    @functools.cached_property
    def first_entry(self) -> tuple[int, ...]:
        """Each object's first entry (its only one unless it is split)."""
        first: dict[int, int] = {}
        for e, (i, _) in enumerate(self.entries):
            first.setdefault(i, e)
        return tuple(first[i] for i in range(self.n_objects))

    @functools.cached_property
    def unique(self) -> tuple[int, ...]:
        """Analytic objects with code of their own (``obj_<i>``)."""
        return tuple(i for i in self.analytic if i not in self.instanced_set)

    @functools.cached_property
    def instanced_set(self) -> frozenset[int]:
        """:attr:`instanced` as a set (``set_transform`` asks it once per move)."""
        return frozenset(self.instanced)

    @functools.cached_property
    def instanced(self) -> tuple[int, ...]:
        """Analytic objects evaluated through the instance table, ascending."""
        return tuple(sorted(i for g in self.groups for i in g))

    @property
    def functions(self) -> int:
        """Distance functions in the code: one per unique object and one per group (the build's size)."""
        return len(self.unique) + len(self.groups)

    @property
    def table_dir(self) -> int:
        """First row of the group directory in the transform table."""
        return 4 * max(len(self.dynamic), 1)


def shape_key(obj: Object) -> str:
    """The code of an object's shape in its own frame: objects with equal keys share one function."""
    return _shape_code(obj.shape)


@functools.lru_cache(maxsize=1 << 12)  # a scene regenerates its code on moves: format each shape once
def _shape_code(shape: Shape) -> str:
    e = _Emitter()
    d = e.shape(shape, "p")
    return "\n".join(e.lines) + f"\nreturn {d};"


def _group_function(g: int, obj: Object) -> str:
    """``VF grp_<g>(V3 p, __global const float4 *r)``: the shape of group ``g`` posed by instance record ``r``."""
    e = _Emitter()
    d = e.shape(obj.shape, "q")
    body = "\n    ".join(e.lines)
    return (
        f"inline VF grp_{g}(V3 p, __global const float4 *r) {{\n"
        "    const float4 ra = r[0], rb = r[1], rc = r[2], rs = r[3];\n"
        "    const int fl = as_int(rs.w);\n"
        "    V3 q = p;\n"
        f"    if (fl & {_F_T}) q = v3_addf(q, ra.w, rb.w, rc.w);\n"
        f"    if (fl & {_F_R}) q = v3_mat(q, ra.x, ra.y, ra.z, rb.x, rb.y, rb.z, rc.x, rc.y, rc.z);\n"
        f"    if (fl & {_F_S}) q = v3_scalef(q, rs.x);\n"
        f"    {body}\n"
        f"    return (fl & {_F_S}) ? {d} * rs.y : {d};\n"
        "}\n"
    )


def generate(
    scene: Scene,
    cam: np.ndarray | None = None,
    dynamic: tuple[int, ...] = (),
    instancing: bool = True,
    split_limit: int = 0,
) -> GeneratedScene:
    """Generate ``scene.h`` for the analytic objects of ``scene``; ``cam`` is the origin of the literals (the anchor).

    With ``instancing``, analytic objects whose shape code is equal (two or more) are one function evaluated
    over their records in the transform table (they move by a table write; ``dynamic`` need not name them);
    the others, and all of them without it, are emitted as ``obj_<i>``. Both give bit-identical distances.

    ``split_limit`` > 0: the unique objects whose shape is a plain union (:func:`union_parts`) are listed by
    part in the tile lists, each part a function ``obj_<i>_<c>`` of its own, in ascending order while the
    entries stay within ``split_limit`` (the lists' ID range); 0 splits none.
    """
    cam = np.asarray(scene.camera.position, np.float64) if cam is None else np.asarray(cam, np.float64)
    analytic = [i for i, o in enumerate(scene.objects) if o.shape is not None]
    groups: list[tuple[int, ...]] = []
    if instancing:
        by_key: dict[str, list[int]] = {}
        for i in analytic:
            by_key.setdefault(shape_key(scene.objects[i]), []).append(i)
        groups = [tuple(v) for v in by_key.values() if len(v) >= 2]
    inst = {i for g in groups for i in g}
    dynamic = tuple(int(i) for i in dynamic if scene.objects[int(i)].shape is not None and int(i) not in inst)
    slots = {i: k for k, i in enumerate(dynamic)}
    gen = GeneratedScene("", tuple(analytic), dynamic, tuple(groups), len(scene.objects))
    split: list[tuple[int, int]] = []
    n_entries = len(scene.objects)
    for i in gen.unique if split_limit > 0 else ():
        k = len(union_parts(scene.objects[i]))
        if k and n_entries + k - 1 <= split_limit:
            split.append((i, k))
            n_entries += k - 1
    gen = replace(gen, split=tuple(split))
    parts = ["/* scene.h: generated by clsdf.codegen for one scene; do not edit. */"]
    for i in gen.unique:
        parts.append(object_function(i, scene.objects[i], cam, slots.get(i)))
    for i, _k in split:
        o = scene.objects[i]
        for c, child in enumerate(union_parts(o)):
            parts.append(object_function(i, replace(o, shape=child), cam, slots.get(i), name=f"obj_{i}_{c}"))
    for g, members in enumerate(groups):
        parts.append(_group_function(g, scene.objects[members[0]]))
    parts.append(_union_function(gen))
    parts.append(_listed_function(gen))
    parts.append(_part_function(gen))
    parts.append(_masked_function(gen))
    return replace(gen, header="\n".join(parts) + "\n")


# The nearest object, ties to the lowest ID whatever the order of evaluation (groups, then unique objects):
# the same (distance, ID) as a walk in ascending ID with a strict "closer", as before instancing.
_CLOSER = "VI closer = (di < d) | ((di == d) & (VI_({oid}) < best));"
# Without groups the walk is in ascending ID, where a strict "closer" gives that already, so the generated code
# of scenes without instances is what it was before instancing. (Oclgrind 21.10 ran the tie test wrong at
# 8-lane packets: the room's floor got ID 254, an out-of-range read in naive.cl. That was its optimized IR, as
# was a later wrong floor ID; it now builds unoptimized: hostsched.program.simulator_options.)
_STRICT = "VI closer = di < d;"


def _group_loop(g: int, dirrow: int, inner: list[str]) -> list[str]:
    """A loop over group ``g``'s records: ``r`` the record, ``oid`` its object ID, ``di`` its distance."""
    return [
        "    {",
        f"        const float4 gd = xf[{dirrow + g}];",
        "        __global const float4 *r = xf + as_int(gd.z) + 4 * as_int(gd.x);",
        "        const int n = as_int(gd.y);",
        "        for (int k = 0; k < n; ++k, r += 4) {",
        "            const int oid = as_int(r[3].z);",
        *inner,
        "        }",
        "    }",
    ]


def _union_function(gen: GeneratedScene) -> str:
    """``scene_analytic_id``: the union over every analytic object and the nearest one's ID;
    ``scene_analytic_dist``: the same union's distance alone."""
    lines = [
        "inline VF scene_analytic_id(V3 p, VI *id, __global const float4 *xf) {",
        "    VF d = VF_(MAXFLOAT);",
        "    VI best = VI_(ID_NONE);",
    ]
    rule = _CLOSER if gen.groups else _STRICT
    closer = rule.format(oid="oid")
    for g in range(len(gen.groups)):
        lines += _group_loop(
            g,
            gen.table_dir,
            [
                f"            VF di = grp_{g}(p, r);",
                f"            {closer}",
                "            d = select(d, di, closer);",
                "            best = select(best, VI_(oid), closer);",
            ],
        )
    for i in gen.unique:
        lines += [
            "    {",
            f"        VF di = obj_{i}(p, xf);",
            f"        {rule.format(oid=i)}",
            "        d = select(d, di, closer);",
            f"        best = select(best, VI_({i}), closer);",
            "    }",
        ]
    lines += ["    *id = best;", "    return d;", "}"]
    # The distance alone (features.h ID_AFTER): a min per object where the ID takes a compare and two selects.
    # vmin(di, d) is di < d ? di : d, the select above, so the distance is the same bit for bit.
    lines += ["inline VF scene_analytic_dist(V3 p, __global const float4 *xf) {", "    VF d = VF_(MAXFLOAT);"]
    for g in range(len(gen.groups)):
        lines += _group_loop(g, gen.table_dir, [f"            d = vmin(grp_{g}(p, r), d);"])
    lines += [f"    d = vmin(obj_{i}(p, xf), d);" for i in gen.unique]
    lines += ["    return d;", "}"]
    return "\n".join(lines)


def _listed_function(gen: GeneratedScene) -> str:
    """``scene_analytic_obj``: one object by ID. Instanced objects go through the object map to their group's
    function and record; the others through a switch with each ``obj_<i>`` called once (one call site)."""
    lines = ["inline VF scene_analytic_obj(V3 p, int oid, __global const float4 *xf) {"]
    if gen.groups:
        t = gen.table_dir + len(gen.groups)
        lines += [
            f"    const int4 lay = as_int4(xf[{t}]);",
            "    const int m = ((__global const int *)(xf + lay.y))[oid];",
            "    if (m >= 0) {",
            "        __global const float4 *r = xf + lay.x + 4 * (m & 0xFFFF);",
            "        switch (m >> 16) {",
        ]
        lines += [f"        case {g}: return grp_{g}(p, r);" for g in range(len(gen.groups))]
        lines += ["        default: return VF_(MAXFLOAT);", "        }", "    }"]
    lines.append("    switch (oid) {")
    lines += [f"    case {i}: return obj_{i}(p, xf);" for i in gen.unique]
    lines += ["    default: return VF_(MAXFLOAT);", "    }", "}"]
    return "\n".join(lines)


def _part_function(gen: GeneratedScene) -> str:
    """``entry_object``: the object of tile-list entry ``e`` (GeneratedScene.entries), in code (a table read
    in its place made Intel's trace 1.56x as slow); ``scene_analytic_part``: entry ``e`` of object ``oid``, a
    split object's part through a switch with each ``obj_<i>_<c>`` called once, any other entry as its
    object."""
    lines = ["inline int entry_object(int e) {"]
    for i, k in gen.split:
        first = gen.first_entry[i]
        extra = first - i  # entries before this object beyond one per object
        lines.append(
            f"    if (e < {first}) return e - {extra};" if extra else f"    if (e < {first}) return e;"
        )
        lines.append(f"    if (e < {first + k}) return {i};")
    extra = len(gen.entries) - gen.n_objects
    lines += [f"    return e - {extra};" if extra else "    return e;", "}"]
    # The inverse for whole objects (their first entry): light-list bits of mesh and instanced objects.
    lines.append("inline int object_entry(int oid) {")
    terms = "".join(f" + (oid > {i} ? {k - 1} : 0)" for i, k in gen.split)
    lines += [f"    return oid{terms};", "}"]
    lines.append("inline VF scene_analytic_part(V3 p, int e, int oid, __global const float4 *xf) {")
    cases = [(e, i, c) for e, (i, c) in enumerate(gen.entries) if c >= 0]
    if cases:
        lines.append("    switch (e) {")
        lines += [f"    case {e}: return obj_{i}_{c}(p, xf);" for e, i, c in cases]
        lines.append("    default: break;")
        lines.append("    }")
    lines += ["    return scene_analytic_obj(p, oid, xf);", "}"]
    return "\n".join(lines)


def _masked_function(gen: GeneratedScene) -> str:
    """``scene_analytic_masked``: ``d`` lowered by the instanced objects whose bit is set in ``m`` (the
    light-cull masks of hostsched/stages/light_cull.py; the unique objects are emitted there)."""
    lines = ["inline VF scene_analytic_masked(V3 p, const uint *m, VF d, __global const float4 *xf) {"]
    for g in range(len(gen.groups)):
        lines += _group_loop(
            g,
            gen.table_dir,
            [
                "            const int oe = object_entry(oid); /* its light-list bit */",
                "            if (!((m[oe >> 5] >> (oe & 31)) & 1u)) continue;",
                f"            VF di = grp_{g}(p, r);",
                "            d = select(d, di, di < d);",
            ],
        )
    lines += ["    return d;", "}"]
    return "\n".join(lines)


def transform_table(scene: Scene, cam: np.ndarray, gen: GeneratedScene) -> np.ndarray:
    """The whole transform table ``obj_xf`` of ``gen`` (layout above), float32 (rows, 4), from the scene's
    current poses; composed in float64 and rounded as the literal code rounds its numbers."""
    head = dynamic_table(scene, cam, gen.dynamic)
    if not gen.groups:
        return head
    cam = np.asarray(cam, np.float64)
    n_groups = len(gen.groups)
    n_inst = sum(len(g) for g in gen.groups)
    first_inst = gen.table_dir + n_groups + 1
    first_map = first_inst + 4 * n_inst
    n_map = -(-max(gen.n_objects, 1) // 4)
    t = np.zeros((first_map + n_map, 4), np.float32)
    ti = t.view(np.int32)
    t[: len(head)] = head
    omap = np.full(4 * n_map, -1, np.int32)
    order = [i for members in gen.groups for i in members]
    objs = [scene.objects[i] for i in order]
    pos = np.array([o.position for o in objs], np.float64).reshape(-1, 3) - cam
    rot = [tuple(float(a) for a in o.rotation) for o in objs]
    scale = np.array([float(o.scale) for o in objs], np.float64)
    rec = np.zeros((n_inst, 4, 4), np.float32)
    rec[:, :3, :3] = np.array(
        [rotation_shared(r).T for r in rot]
    )  # rounded per entry, as fnum rounds literals
    rec[:, :3, 3] = -pos
    rec[:, 3, 0] = 1.0 / scale
    rec[:, 3, 1] = scale
    flags = np.where(np.any(pos != 0.0, axis=1), _F_T, 0) | np.where(scale != 1.0, _F_S, 0)
    flags |= np.array([_F_R if any(r) else 0 for r in rot], np.int32)
    rec.view(np.int32)[:, 3, 2] = order
    rec.view(np.int32)[:, 3, 3] = flags
    t[first_inst:first_map] = rec.reshape(-1, 4)
    k = 0
    for g, members in enumerate(gen.groups):
        ti[gen.table_dir + g, :3] = (k, len(members), first_inst)
        omap[list(members)] = (g << 16) | np.arange(k, k + len(members), dtype=np.int32)
        k += len(members)
    ti[gen.table_dir + n_groups, :2] = (first_inst, first_map)
    ti[first_map:] = omap.reshape(-1, 4)
    return t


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
    """World-space axis-aligned bounds of an analytic object (new arrays)."""
    lo, hi = _object_bounds(obj.shape, tuple(obj.position), tuple(obj.rotation), float(obj.scale))
    return lo.copy(), hi.copy()


@functools.lru_cache(maxsize=1 << 17)
def _object_bounds(
    shape: Shape, position: tuple, rotation: tuple, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = shape_bounds(shape)
    return transform_box(lo, hi, position, rotation, scale)


def objects_bounds(objects) -> tuple[np.ndarray, np.ndarray]:
    """World-space axis-aligned bounds of many objects at once, (n, 3) lo and hi float64, equal to
    :func:`object_bounds` object by object (the same products in the same order; tests/test_instancing.py);
    non-analytic objects get NaN. For scenes of many objects, where a loop over them costs seconds a frame."""
    last = _last_bounds[0]
    if last is not None and last[0] is objects:  # the renderer asks twice a frame for one unchanged scene
        return last[1].copy(), last[2].copy()
    n = len(objects)
    lo, hi = np.full((n, 3), np.nan), np.full((n, 3), np.nan)
    by_shape: dict[Shape, list[int]] = {}
    for i, o in enumerate(objects):
        if o.shape is not None:
            by_shape.setdefault(o.shape, []).append(i)
    for shape, idx in by_shape.items():
        slo, shi = _shape_bounds_cached(shape)
        if not (np.all(np.isfinite(slo)) and np.all(np.isfinite(shi))):
            lo[idx], hi[idx] = -INF, INF
            continue
        objs = [objects[i] for i in idx]
        s = np.array([float(o.scale) for o in objs], np.float64)
        rt = np.array([rotation_shared(tuple(float(a) for a in o.rotation)).T for o in objs])
        t = np.array([o.position for o in objs], np.float64).reshape(-1, 3)
        c = box_corners(slo, shi)[None] * s[:, None, None]
        c = np.matmul(c, rt) + t[:, None, :]
        lo[idx], hi[idx] = c.min(1), c.max(1)
    if isinstance(objects, tuple):  # immutable: its identity names its contents while the reference is held
        _last_bounds[0] = (objects, lo.copy(), hi.copy())
    return lo, hi


_last_bounds: list = [None]


@functools.lru_cache(maxsize=1 << 12)
def _shape_bounds_cached(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    return shape_bounds(shape)
