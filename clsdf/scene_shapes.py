"""The analytic shape tree of a scene object: primitives, operators, repetition and transforms.

In the file (sizes are FULL edge lengths, shapes centred at the origin, Y up)::

    { sphere = { radius = 1.0 } }                       a primitive: a one-key table
    { op = "smooth_union", k = 0.5, a = SHAPE, b = SHAPE }
    { op = "union", children = [SHAPE, ...] }           union, intersect, smooth_union, smooth_intersect
    { repeat = { period = [4, 0, 4], count = [2, 0, 2] }, shape = SHAPE }
    { translate = [0, 1, 0], rotate = [0, 45, 0], scale = 2.0, shape = SHAPE }

The tree keeps the file's units: ``box.size`` is the full size (the code generator halves it), ``cone.angle``
and ``rotate`` are degrees. ``plane.normal`` is normalized here. Every ``kind`` and ``op`` string in the tree
is the constant from :data:`PRIMITIVES` / :data:`OPS`, never a string taken from the file.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from clsdf.errors import choices, nearest
from clsdf.scene_check import Ctx, array, describe, integer, number, quote, table, vec3
from clsdf.scene_locate import Path

MAX_DEPTH = 64  # nesting levels of one object's tree; the generated code recurses as deep
MAX_NODES = 4096  # nodes in one object's tree: bounds the size of the generated kernel
MAX_REPEAT_COUNT = 10000  # copies on each side, per axis

Vec3 = tuple[float, float, float]
ParamValue = float | tuple[float, ...]


@dataclass(frozen=True)
class Prim:
    """A primitive: ``kind`` from :data:`PRIMITIVES`, ``params`` in the table's order, e.g.
    ``Prim("box", (("size", (2.0, 1.0, 1.0)),))``."""

    kind: str
    params: tuple[tuple[str, ParamValue], ...]

    def get(self, key: str) -> ParamValue:
        """The value of parameter ``key``; ``KeyError`` if this kind has none."""
        for k, v in self.params:
            if k == key:
                return v
        raise KeyError(f"{self.kind} has no parameter {key!r}; it has {', '.join(k for k, _ in self.params)}")


@dataclass(frozen=True)
class Op:
    """A combiner from :data:`OPS` over ``children`` (``(a, b)`` for subtraction: a minus b); ``k`` is the
    smoothing radius of the smooth variants (0 for the sharp ones)."""

    op: str
    children: tuple[Shape, ...]
    k: float = 0.0


@dataclass(frozen=True)
class Repeat:
    """Domain repetition: ``period`` per axis (0 = not repeated); ``count`` copies on each side per axis
    (integral floats), or ``None`` for unbounded repetition."""

    period: Vec3
    count: Vec3 | None
    shape: Shape


@dataclass(frozen=True)
class Transform:
    """``shape`` scaled uniformly, rotated (degrees, about X then Y then Z), then translated."""

    translate: Vec3
    rotate: Vec3
    scale: float
    shape: Shape


Shape = Prim | Op | Repeat | Transform

# -- primitive parameters ---------------------------------------------------------------------------
Reader = Callable[[Ctx, Any, Path], ParamValue]


def _size(ctx: Ctx, v: Any, p: Path) -> float:
    return number(ctx, v, p, lo=0.0, lo_open=True)


def _real(ctx: Ctx, v: Any, p: Path) -> float:
    return number(ctx, v, p)


def _size3(ctx: Ctx, v: Any, p: Path) -> Vec3:
    return vec3(ctx, v, p, lo=0.0, lo_open=True)


def _point3(ctx: Ctx, v: Any, p: Path) -> Vec3:
    return vec3(ctx, v, p)


def _size2(ctx: Ctx, v: Any, p: Path) -> tuple[float, float]:
    a = array(ctx, v, p, 2, "[width, depth]")
    w, d = (_size(ctx, c, p + (i,)) for i, c in enumerate(a))
    return (w, d)


def _cone_angle(ctx: Ctx, v: Any, p: Path) -> float:
    return number(ctx, v, p, lo=0.0, hi=90.0, lo_open=True, hi_open=True)


def _normal(ctx: Ctx, v: Any, p: Path) -> Vec3:
    n = vec3(ctx, v, p)
    m = max(abs(c) for c in n)
    if m < 1e-12:
        ctx.fail(p, "the normal is zero", "a non-zero vector [x, y, z]")
    s = [c / m for c in n]  # scale first so the norm cannot underflow
    length = math.sqrt(sum(c * c for c in s))
    return (s[0] / length, s[1] / length, s[2] / length)


_PARAMS: dict[str, tuple[tuple[str, Reader], ...]] = {
    "sphere": (("radius", _size),),
    "box": (("size", _size3),),
    "round_box": (("size", _size3), ("radius", lambda c, v, p: number(c, v, p, lo=0.0))),
    "torus": (("major", _size), ("minor", _size)),
    "cylinder": (("radius", _size), ("height", _size)),
    "capsule": (("a", _point3), ("b", _point3), ("radius", _size)),
    "cone": (("angle", _cone_angle), ("height", _size)),
    "plane": (("normal", _normal), ("offset", _real)),
    "ellipsoid": (("radii", _size3),),
    "tri_prism": (("size", _size2),),
}

PRIMITIVES: dict[str, tuple[str, ...]] = {kind: tuple(n for n, _ in ps) for kind, ps in _PARAMS.items()}
"""Primitive kind -> its parameter names, in the order of :attr:`Prim.params`."""

SMOOTH_OPS = ("smooth_union", "smooth_intersect", "smooth_subtract")
N_ARY_OPS = ("union", "intersect", "smooth_union", "smooth_intersect")  # may take ``children``
OPS = ("union", "intersect", "subtract") + SMOOTH_OPS
"""Operator names of :attr:`Op.op`."""

_OP_KEYS = ("op", "k", "a", "b", "children")
_REPEAT_KEYS = ("repeat", "shape")
_TRANSFORM_KEYS = ("translate", "rotate", "scale", "shape")
_NODE_WORDS = tuple(PRIMITIVES) + ("op", "repeat") + _TRANSFORM_KEYS
_SHAPE_EXPECTED = (
    f"one of: {choices(PRIMITIVES)}; or a table with 'op', 'repeat' or 'translate'/'rotate'/'scale' + 'shape'"
)


def canonical(word: str, table: tuple[str, ...] | dict[str, Any]) -> str:
    """The constant in ``table`` equal to ``word``, so the tree never holds a string object from the file."""
    return next(t for t in table if t == word)


class Budget:
    """Counts shape nodes against the per-object and per-scene limits."""

    def __init__(self, scene_limit: int) -> None:
        self.scene_left = scene_limit
        self.object_nodes = 0

    def take(self, ctx: Ctx, path: Path) -> None:
        self.object_nodes += 1
        self.scene_left -= 1
        if self.object_nodes > MAX_NODES:
            ctx.fail(
                path, f"the shape tree has more than {MAX_NODES} nodes", f"at most {MAX_NODES} per object"
            )
        if self.scene_left < 0:
            ctx.fail(path, "the scene has too many shape nodes in all", "fewer nodes, or mesh objects")


def parse_shape(ctx: Ctx, v: Any, path: Path, budget: Budget, depth: int = 1) -> Shape:
    """Check one shape table (and its subtree) at ``path``; returns the tree."""
    if depth > MAX_DEPTH:
        ctx.fail(
            path, f"the shape tree is nested deeper than {MAX_DEPTH} levels", f"at most {MAX_DEPTH} levels"
        )
    budget.take(ctx, path)
    d = table(ctx, v, path, f"a shape table: {_SHAPE_EXPECTED}")
    if "op" in d:
        return _op(ctx, d, path, budget, depth)
    if "repeat" in d:
        return _repeat(ctx, d, path, budget, depth)
    if any(k in d for k in _TRANSFORM_KEYS):
        return _transform(ctx, d, path, budget, depth)
    prims = [k for k in d if k in PRIMITIVES]
    if not prims:
        if not d:
            ctx.fail(path, "empty shape table", _SHAPE_EXPECTED)
        word = next(iter(d))
        ctx.fail(path + (word,), f"unknown shape {quote(word)}{nearest(word, _NODE_WORDS)}", _SHAPE_EXPECTED)
    kind = canonical(prims[0], PRIMITIVES)
    for k in d:
        if k != kind:
            ctx.fail(
                path + (k,),
                "unknown key beside the primitive",
                f"a primitive alone in its table, e.g. {{ {kind} = {{ ... }} }}",
            )
    return _prim(ctx, kind, d[kind], path + (kind,))


def _prim(ctx: Ctx, kind: str, v: Any, path: Path) -> Prim:
    spec = _PARAMS[kind]
    names = PRIMITIVES[kind]
    d = table(ctx, v, path, f"a table of parameters: {choices(names)}")
    for k in d:
        if k not in names:
            ctx.fail(
                path + (k,), f"unknown parameter of {kind}{nearest(k, names)}", f"one of: {choices(names)}"
            )
    for k in names:
        if k not in d:
            ctx.fail(path, f"missing parameter '{k}'", f"all of: {choices(names)}")
    params = tuple((name, read(ctx, d[name], path + (name,))) for name, read in spec)
    if kind == "round_box":
        size, radius = params[0][1], params[1][1]
        assert isinstance(size, tuple) and isinstance(radius, float)
        if radius > 0.5 * min(size):
            ctx.fail(
                path + ("radius",),
                f"radius {radius:g} is more than half the smallest size {min(size):g}",
                f"a radius in [0, {0.5 * min(size):g}]",
            )
    return Prim(kind, params)


def _op(ctx: Ctx, d: dict[str, Any], path: Path, budget: Budget, depth: int) -> Op:
    for k in d:
        if k not in _OP_KEYS:
            ctx.fail(
                path + (k,),
                f"unknown key in an operator{nearest(k, _OP_KEYS)}",
                f"one of: {choices(_OP_KEYS)}",
            )
    raw = d["op"]
    if not isinstance(raw, str) or raw not in OPS:
        hint = nearest(raw, OPS) if isinstance(raw, str) else ""
        got = f"unknown operator {quote(raw)}" if isinstance(raw, str) else f"got {describe(raw)}"
        ctx.fail(path + ("op",), got + hint, f"one of: {choices(OPS)}")
    op = canonical(raw, OPS)
    k = 0.0
    if op in SMOOTH_OPS:
        if "k" not in d:
            ctx.fail(path, f"missing key 'k' (the smoothing radius of {op})", "a number > 0")
        k = number(ctx, d["k"], path + ("k",), lo=0.0, lo_open=True)
    elif "k" in d:
        ctx.fail(
            path + ("k",), f"'k' applies only to smooth operators, not {op}", f"one of: {choices(SMOOTH_OPS)}"
        )
    if "children" in d:
        if op not in N_ARY_OPS:
            ctx.fail(path + ("children",), f"{op} takes 'a' and 'b', not children", "keys a, b")
        extra = [x for x in ("a", "b") if x in d]
        if extra:
            ctx.fail(path + (extra[0],), "give either 'a' and 'b' or 'children', not both", "one form")
        kids = d["children"]
        if not isinstance(kids, list | tuple) or not kids:
            what = f"got {'an empty array' if isinstance(kids, list | tuple) else 'no array'}"
            ctx.fail(path + ("children",), what, "an array of one or more shapes")
        return Op(
            op,
            tuple(parse_shape(ctx, c, path + ("children", i), budget, depth + 1) for i, c in enumerate(kids)),
            k,
        )
    for x in ("a", "b"):
        if x not in d:
            form = "'a' and 'b'" if op not in N_ARY_OPS else "'a' and 'b', or 'children'"
            ctx.fail(path, f"missing key '{x}' of {op}", form)
    a = parse_shape(ctx, d["a"], path + ("a",), budget, depth + 1)
    b = parse_shape(ctx, d["b"], path + ("b",), budget, depth + 1)
    return Op(op, (a, b), k)


def _repeat(ctx: Ctx, d: dict[str, Any], path: Path, budget: Budget, depth: int) -> Repeat:
    for k in d:
        if k not in _REPEAT_KEYS:
            ctx.fail(path + (k,), f"unknown key in a repeat{nearest(k, _REPEAT_KEYS)}", "keys: repeat, shape")
    if "shape" not in d:
        ctx.fail(path, "missing key 'shape' (what to repeat)", "keys: repeat, shape")
    rp = path + ("repeat",)
    r = table(ctx, d["repeat"], rp, "a table { period = [x, y, z], count = [x, y, z] }")
    for k in r:
        if k not in ("period", "count"):
            ctx.fail(rp + (k,), f"unknown key{nearest(k, ('period', 'count'))}", "one of: count, period")
    if "period" not in r:
        ctx.fail(rp, "missing key 'period'", "keys: count (optional), period")
    period = vec3(ctx, r["period"], rp + ("period",), lo=0.0)
    count = None
    if "count" in r:
        cp = rp + ("count",)
        a = array(ctx, r["count"], cp, 3, "[x, y, z] (whole copies on each side)")
        cx, cy, cz = (float(integer(ctx, c, cp + (i,), 0, MAX_REPEAT_COUNT)) for i, c in enumerate(a))
        count = (cx, cy, cz)
    shape = parse_shape(ctx, d["shape"], path + ("shape",), budget, depth + 1)
    return Repeat(period, count, shape)


def _transform(ctx: Ctx, d: dict[str, Any], path: Path, budget: Budget, depth: int) -> Transform:
    for k in d:
        if k not in _TRANSFORM_KEYS:
            ctx.fail(
                path + (k,),
                f"unknown key in a transform{nearest(k, _TRANSFORM_KEYS)}",
                f"one of: {choices(_TRANSFORM_KEYS)}",
            )
    if "shape" not in d:
        ctx.fail(path, "missing key 'shape' (what to transform)", f"keys: {choices(_TRANSFORM_KEYS)}")
    if not any(k in d for k in ("translate", "rotate", "scale")):
        ctx.fail(path, "a transform needs at least one of translate, rotate, scale", "one or more of them")
    t = vec3(ctx, d.get("translate", (0.0, 0.0, 0.0)), path + ("translate",))
    r = vec3(ctx, d.get("rotate", (0.0, 0.0, 0.0)), path + ("rotate",))
    s = number(ctx, d.get("scale", 1.0), path + ("scale",), lo=0.0, lo_open=True)
    shape = parse_shape(ctx, d["shape"], path + ("shape",), budget, depth + 1)
    return Transform(t, r, s, shape)


def walk(shape: Shape):
    """Every node of ``shape``, parents before children."""
    stack = [shape]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, Op):
            stack.extend(reversed(node.children))
        elif isinstance(node, Repeat | Transform):
            stack.append(node.shape)
