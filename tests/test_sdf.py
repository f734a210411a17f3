"""sdf.h on the real OpenCL device (packets of 16 and 1, portable and builtin forms) against its float64 twins
(tests/sdf_ref.py), and the twins against distances computed without them.

Every case is one C expression evaluated by one generated kernel (one PoCL build per form: builds cost
0.5-2 s each), at a fixed point set: a grid of coordinates that puts points at the origin, on the axes, on
faces, edges and corners of the shapes (their sizes are the same dyadic numbers) and at 1e4, plus random
points, finite-difference stencils and Lipschitz pairs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pyopencl as cl
import pytest
from scipy.spatial import cKDTree

from hostsched.program import CACHE, expand_includes
from tests import sdf_ref as ref

F32_EPS = float(np.finfo(np.float32).eps)


# ---- cases: a C expression and its twin, built from one description ----------------------------------------


@dataclass(frozen=True)
class Node:
    """An expression over the point ``p``: ``c(p_expr)`` is its OpenCL C text, ``f(p)`` its float64 twin."""

    c: Callable[[str], str]
    f: Callable[[np.ndarray], np.ndarray]


def _f32(v: float) -> float:
    return float(np.float32(v))


def _lit(v: float) -> str:
    return f"{_f32(v)!r}f"  # repr of a float32 value: the C literal rounds back to exactly it


def prim(name: str, *args: float) -> Node:
    """A primitive; its parameters are rounded to float32 first so the twin sees the device's values."""
    twin = getattr(ref, name)
    args = tuple(_f32(a) for a in args)
    return Node(lambda p: f"{name}({p}, {', '.join(_lit(a) for a in args)})", lambda p: twin(p, *args))


def shift(node: Node, dx: float, dy: float, dz: float) -> Node:
    """The shape moved by (dx, dy, dz)."""
    d = np.array([dx, dy, dz])
    return Node(
        lambda p: node.c(f"v3_addf({p}, {_lit(-dx)}, {_lit(-dy)}, {_lit(-dz)})"), lambda p: node.f(p - d)
    )


def op(name: str, a: Node, b: Node, k: float | None = None) -> Node:
    twin = getattr(ref, name)
    kc = "" if k is None else f", {_lit(k)}"
    kf = () if k is None else (_f32(k),)
    return Node(lambda p: f"{name}({a.c(p)}, {b.c(p)}{kc})", lambda p: twin(a.f(p), b.f(p), *kf))


def rep(
    node: Node, period: tuple[float, float, float], count: tuple[float, float, float] | None = None
) -> Node:
    if count is None:
        return Node(
            lambda p: node.c(f"dom_repeat({p}, {', '.join(_lit(v) for v in period)})"),
            lambda p: node.f(ref.dom_repeat(p, *period)),
        )
    args = ", ".join(_lit(v) for v in (*period, *count))
    return Node(
        lambda p: node.c(f"dom_repeat_limited({p}, {args})"),
        lambda p: node.f(ref.dom_repeat_limited(p, *period, *count)),
    )


CONE_ANGLE = 0.5  # radians
CONE_S, CONE_C = math.sin(CONE_ANGLE), math.cos(CONE_ANGLE)
SPHERE = prim("sd_sphere", 0.5)
BOX = prim("sd_box", 0.5, 0.25, 0.375)

# name -> (node, size (scale of the shape), kind): "exact" gets the |grad| = 1 check, everything the
# Lipschitz check and the comparison with the device.
CASES: dict[str, tuple[Node, float, str]] = {
    "sphere": (SPHERE, 0.5, "exact"),
    "box": (BOX, 0.5, "exact"),
    "round_box": (prim("sd_round_box", 0.5, 0.25, 0.375, 0.125), 0.5, "exact"),
    "round_box_full": (prim("sd_round_box", 0.5, 0.25, 0.375, 0.25), 0.5, "exact"),  # r == min(h)
    "torus": (prim("sd_torus", 0.5, 0.125), 0.6, "exact"),
    "cylinder": (prim("sd_cylinder", 0.375, 0.5), 0.5, "exact"),
    "capsule": (prim("sd_capsule", -0.25, -0.5, 0.125, 0.5, 0.25, -0.375, 0.25), 0.8, "exact"),
    "capsule_point": (prim("sd_capsule", 0.25, 0.0, 0.0, 0.25, 0.0, 0.0, 0.5), 0.5, "exact"),
    "cone": (prim("sd_cone", CONE_ANGLE, 0.5), 0.5, "exact"),
    "cone_sc": (prim("sd_cone_sc", CONE_S, CONE_C, 0.5), 0.5, "exact"),
    "cone_wide": (prim("sd_cone", 1.25, 0.125), 0.8, "exact"),
    "plane": (prim("sd_plane", 0.6, 0.0, 0.8, 0.25), 1.0, "exact"),
    "plane_y": (prim("sd_plane", 0.0, 1.0, 0.0, -0.5), 1.0, "exact"),
    "ellipsoid": (prim("sd_ellipsoid", 0.75, 0.25, 0.5), 0.75, "bound"),
    "ellipsoid_sphere": (prim("sd_ellipsoid", 0.5, 0.5, 0.5), 0.5, "exact"),
    "tri_prism": (prim("sd_tri_prism", 0.5, 0.25), 0.5, "exact"),
    "union": (op("op_union", SPHERE, shift(BOX, 0.5, 0.25, 0.0)), 0.75, "bound"),
    "intersect": (op("op_intersect", SPHERE, shift(BOX, 0.5, 0.25, 0.0)), 0.5, "bound"),
    "subtract": (op("op_subtract", SPHERE, shift(BOX, 0.5, 0.25, 0.0)), 0.5, "bound"),
    "smooth_union": (op("op_smooth_union", SPHERE, shift(BOX, 0.75, 0.0, 0.0), 0.25), 0.75, "bound"),
    "smooth_intersect": (op("op_smooth_intersect", SPHERE, shift(BOX, 0.5, 0.25, 0.0), 0.25), 0.5, "bound"),
    "smooth_subtract": (op("op_smooth_subtract", SPHERE, shift(BOX, 0.5, 0.25, 0.0), 0.25), 0.5, "bound"),
    "smooth_union_k0": (op("op_smooth_union", SPHERE, shift(BOX, 0.75, 0.0, 0.0), 0.0), 0.75, "bound"),
    "smooth_intersect_k0": (op("op_smooth_intersect", SPHERE, shift(BOX, 0.5, 0.0, 0.0), -1.0), 0.5, "bound"),
    "repeat_sphere": (rep(prim("sd_sphere", 0.25), (1.25, 0.0, 1.0)), 0.5, "exact"),
    "repeat_box_xyz": (rep(prim("sd_box", 0.25, 0.125, 0.375), (0.75, 0.5, 1.0)), 0.5, "exact"),
    "repeat_limited": (rep(prim("sd_sphere", 0.25), (1.0, 0.75, 0.0), (2.0, 0.0, 3.0)), 0.5, "exact"),
    "repeat_cylinder": (rep(prim("sd_cylinder", 0.25, 0.375), (1.0, 0.0, 0.0)), 0.5, "exact"),
}
NAMES = list(CASES)


# ---- points ------------------------------------------------------------------------------------------------

_rng = np.random.default_rng(20261213)
_COORDS = np.array([0.0, 0.125, 0.25, 0.375, 0.5, 0.75, 1.0, 1.25, 1e4])
_COORDS = np.concatenate([-_COORDS[1:], _COORDS])
_GRID = np.stack(np.meshgrid(_COORDS, _COORDS, _COORDS, indexing="ij"), -1).reshape(-1, 3)  # 4913 points
_RANDOM = np.concatenate(
    [
        _rng.normal(size=(1500, 3)) * 0.6,
        _rng.uniform(-3.0, 3.0, size=(500, 3)),
        _rng.normal(size=(100, 3)) * 1e4,
    ]
)
N_FD = 600
FD_H = 1e-3  # device stencil step: float32 output noise / FD_H stays near 1e-4
_FD_BASE = _rng.uniform(-1.2, 1.2, size=(N_FD, 3))
_FD = np.concatenate([_FD_BASE] + [_FD_BASE + s * FD_H * e for e in np.eye(3) for s in (1.0, -1.0)])
N_LIP = 800
_LIP_A = _rng.uniform(-1.5, 1.5, size=(N_LIP, 3))
_LIP_B = _LIP_A + _rng.normal(size=(N_LIP, 3)) * np.exp(_rng.uniform(np.log(1e-3), 0.0, size=(N_LIP, 1)))
POINTS = np.concatenate([_GRID, _RANDOM, _FD, _LIP_A, _LIP_B]).astype(np.float32)
P64 = POINTS.astype(np.float64)  # the twins see exactly the float32 points the device sees
_n_cmp = len(_GRID) + len(_RANDOM)
_SL_FD = slice(_n_cmp, _n_cmp + 7 * N_FD)
_SL_LA = slice(_SL_FD.stop, _SL_FD.stop + N_LIP)
_SL_LB = slice(_SL_LA.stop, _SL_LA.stop + N_LIP)


# ---- the device --------------------------------------------------------------------------------------------

WG = 8


def _source(names: list[str]) -> str:
    lines = [
        '#include "platform.h"',
        '#include "sdf.h"',
        "/* Reads: pts (n x 3 float). Writes: out (case x n float). Grid: ceil(n / PW) padded to WG. */",
        "__kernel void eval_sdf(__global const float *pts, __global float *out, const int n) {",
        "    const int base = (int)get_global_id(0) * PW;",
        "    VF x = VF_(0.0f), y = VF_(0.0f), z = VF_(0.0f);",
        "    for (int l = 0; l < PW; ++l) {",
        "        int i = min(base + l, n - 1);",
        "        LANE(x, l) = pts[3 * i]; LANE(y, l) = pts[3 * i + 1]; LANE(z, l) = pts[3 * i + 2];",
        "    }",
        "    V3 p = v3(x, y, z);",
        "    VF d;",
    ]
    for c, name in enumerate(names):
        lines.append(f"    d = {CASES[name][0].c('p')};  /* {name} */")
        lines.append(
            f"    for (int l = 0; l < PW; ++l) if (base + l < n) out[{c} * n + base + l] = LANE(d, l);"
        )
    lines.append("}")
    return expand_includes("\n".join(lines))


def evaluate(dev, builtins: int, points: np.ndarray, names: list[str] = NAMES) -> dict[str, np.ndarray]:
    """Every case at ``points : (n, 3) float32`` on ``dev``: name -> ``(n,) float64``."""
    pw = dev.profile.packet
    prg = CACHE.program(dev.context, _source(names), [f"-DPW={pw}", f"-DCLSDF_BUILTINS={builtins}"])
    knl = CACHE.kernel(prg, "eval_sdf")
    n = len(points)
    mf = cl.mem_flags
    pts = np.ascontiguousarray(points, dtype=np.float32)
    out = np.empty((len(names), n), np.float32)
    d_pts = cl.Buffer(dev.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pts)
    d_out = cl.Buffer(dev.context, mf.WRITE_ONLY, out.nbytes)
    items = -(-n // pw)
    knl(dev.queue, (-(-items // WG) * WG,), (WG,), d_pts, d_out, np.int32(n))
    cl.enqueue_copy(dev.queue, out, d_out)
    return {name: out[i].astype(np.float64) for i, name in enumerate(names)}


FORMS = [("packet", 0), ("packet", 1), ("scalar", 0)]


@pytest.fixture(scope="module", params=FORMS, ids=[f"{f}-builtins{b}" for f, b in FORMS])
def form(request, device, scalar_device):
    kind, builtins = request.param
    dev = device if kind == "packet" else scalar_device
    if builtins and not dev.profile.builtins:
        # The profile enables the x86 builtins only where the packet fits one vector register (AVX for 8
        # lanes, AVX-512 for 16) on PoCL for x86: hostsched.device.decide.
        pytest.skip(
            f"CLSDF_BUILTINS=1: this device's profile keeps the portable built-ins ({dev.profile.why})"
        )
    return dev, builtins, evaluate(dev, builtins, POINTS)


@pytest.fixture(scope="module")
def twin() -> dict[str, np.ndarray]:
    return {name: node.f(P64) for name, (node, _size, _kind) in CASES.items()}


def _fd_grad_norm(v: np.ndarray, h: float) -> np.ndarray:
    """|central-difference gradient| from values laid out as _FD (base, +x, -x, +y, -y, +z, -z)."""
    v = v.reshape(7, -1)
    g = np.stack([(v[1 + 2 * i] - v[2 + 2 * i]) / (2 * h) for i in range(3)])
    return np.linalg.norm(g, axis=0)


@pytest.mark.parametrize("name", NAMES)
def test_device_matches_twin(form, twin, name):
    _dev, _builtins, got = form
    size = CASES[name][1]
    sl = slice(0, _n_cmp)
    d, r = got[name][sl], twin[name][sl]
    assert np.all(np.isfinite(d)), name
    # Float32 arithmetic: relative to the shape's size and the value, plus the rounding of the point itself
    # (far points and cancellation, e.g. a plane through a point at 1e4).
    tol = 1e-5 * (size + np.abs(r)) + 8 * F32_EPS * np.abs(P64[sl]).max(axis=1)
    err = np.abs(d - r)
    worst = int(np.argmax(err - tol))
    assert np.all(err <= tol), (name, P64[sl][worst], d[worst], r[worst])


@pytest.mark.parametrize("name", NAMES)
def test_lipschitz_device(form, name):
    _dev, _builtins, got = form
    size = CASES[name][1]
    a, b = got[name][_SL_LA], got[name][_SL_LB]
    dist = np.linalg.norm(P64[_SL_LA] - P64[_SL_LB], axis=1)
    slack = 4 * F32_EPS * (np.abs(a) + np.abs(b) + size)
    assert np.all(np.abs(a - b) <= dist + slack), name


@pytest.mark.parametrize("name", [n for n in NAMES if CASES[n][2] == "exact"])
def test_unit_gradient_device(form, name):
    _dev, _builtins, got = form
    g = _fd_grad_norm(got[name][_SL_FD], FD_H)
    ok = np.abs(g - 1.0) < 1e-2
    # Almost everywhere: stencils that straddle a crease (medial axis, cell face) are the exceptions.
    assert ok.mean() > 0.95, (name, ok.mean())


# ---- the twins, without the device -------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_twin_lipschitz(name):
    f = CASES[name][0].f
    a, b = P64[_SL_LA], P64[_SL_LB]
    assert np.all(np.abs(f(a) - f(b)) <= np.linalg.norm(a - b, axis=1) * (1 + 1e-12) + 1e-12), name


@pytest.mark.parametrize("name", [n for n in NAMES if CASES[n][2] == "exact"])
def test_twin_gradient(name):
    f = CASES[name][0].f
    h = 1e-6
    base = _FD_BASE
    g = _fd_grad_norm(
        f(np.concatenate([base] + [base + s * h * e for e in np.eye(3) for s in (1.0, -1.0)])), h
    )
    assert (np.abs(g - 1.0) < 1e-4).mean() > 0.97, name


# ---- the twins against distances computed without them -----------------------------------------------------

DELTA = 0.005  # surface sample spacing: a sampled distance exceeds the true one by at most this
NEAR = np.concatenate([_GRID[np.abs(_GRID).max(axis=1) <= 1.25], _RANDOM[:1500]])  # (5596, 3), |p| < 3


def _grid(lo: float, hi: float, step: float = DELTA) -> np.ndarray:
    return np.linspace(lo, hi, max(2, int(math.ceil((hi - lo) / step)) + 1))


def _sphere_dirs(r: float) -> np.ndarray:
    """Fibonacci directions, spaced about DELTA apart on a sphere of radius r: (m, 3) float64."""
    m = max(16, int(4 * math.pi * r * r / (0.5 * DELTA * DELTA)))
    i = np.arange(m) + 0.5
    y = 1 - 2 * i / m
    phi = math.pi * (3 - math.sqrt(5)) * i
    s = np.sqrt(1 - y * y)
    return np.stack([s * np.cos(phi), y, s * np.sin(phi)], axis=1)


def _round_box_surface(h: np.ndarray, r: float) -> np.ndarray:
    """Faces, edge quarter-cylinders and corner spheres of the inner box h - r grown by r (r = 0: a box)."""
    c = np.asarray(h, float) - r
    pts = []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        u, v = np.meshgrid(_grid(-c[j], c[j]), _grid(-c[k], c[k]), indexing="ij")
        for s in (-1.0, 1.0):
            f = np.empty((u.size, 3))
            f[:, i], f[:, j], f[:, k] = s * (c[i] + r), u.ravel(), v.ravel()
            pts.append(f)
        if r > 0:
            t, a = np.meshgrid(_grid(-c[i], c[i]), _grid(0, math.pi / 2, DELTA / r), indexing="ij")
            for sj in (-1.0, 1.0):
                for sk in (-1.0, 1.0):
                    e = np.empty((t.size, 3))
                    e[:, i] = t.ravel()
                    e[:, j] = sj * (c[j] + r * np.cos(a.ravel()))
                    e[:, k] = sk * (c[k] + r * np.sin(a.ravel()))
                    pts.append(e)
    if r > 0:
        u = _sphere_dirs(r)
        pts.append(np.sign(u) * c + r * u)
    return np.concatenate(pts)


def _revolve(w: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A profile curve (w, y : (m,) float64, points DELTA apart) spun around Y, DELTA apart on the circles."""
    rings = []
    for wi, yi in zip(w, y, strict=True):
        a = _grid(0, 2 * math.pi, DELTA / max(float(wi), DELTA))
        rings.append(np.stack([wi * np.cos(a), np.full_like(a, yi), wi * np.sin(a)], axis=1))
    return np.concatenate(rings)


def _disk(r: float, y: float) -> np.ndarray:
    rr = _grid(0, r)
    return _revolve(rr, np.full_like(rr, y))


def _cone_surface(hh: float, tan: float) -> np.ndarray:
    """Slant (sampled DELTA apart along it) and base of sd_cone's cone."""
    y = _grid(-hh, hh, DELTA / math.sqrt(1 + tan * tan))
    return np.concatenate([_revolve((hh - y) * tan, y), _disk(2 * hh * tan, -hh)])


def _capsule_surface(a: np.ndarray, b: np.ndarray, r: float) -> np.ndarray:
    u = b - a
    length = float(np.linalg.norm(u))
    dirs = _sphere_dirs(r)
    if length == 0:
        return a + r * dirs
    ax = u / length
    e1 = np.cross(ax, [1.0, 0.0, 0.0] if abs(ax[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ax, e1)
    t, th = np.meshgrid(_grid(0, length), _grid(0, 2 * math.pi, DELTA / r), indexing="ij")
    side = a + t.reshape(-1, 1) * ax + r * (np.cos(th).reshape(-1, 1) * e1 + np.sin(th).reshape(-1, 1) * e2)
    caps = [a + r * dirs[dirs @ ax <= 0], b + r * dirs[dirs @ ax >= 0]]
    return np.concatenate([side, *caps])


def _tri_prism_surface(hw: float, hd: float) -> np.ndarray:
    hgt = math.sqrt(3) * hw
    corners = np.array([[0.0, hgt / 2], [hw, -hgt / 2], [-hw, -hgt / 2]])
    pts = []
    z = _grid(-hd, hd)
    for i in range(3):
        a, b = corners[i], corners[(i + 1) % 3]
        t = _grid(0, 1, DELTA / (2 * hw))
        e = a + t[:, None] * (b - a)
        pts.append(np.stack(np.broadcast_arrays(e[:, None, 0], e[:, None, 1], z[None, :]), -1).reshape(-1, 3))
    x, y = np.meshgrid(_grid(-hw, hw), _grid(-hgt / 2, hgt / 2), indexing="ij")
    keep = _in_tri_prism(np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1), hw, hd)
    for s in (-1.0, 1.0):
        pts.append(np.stack([x.ravel()[keep], y.ravel()[keep], np.full(keep.sum(), s * hd)], 1))
    return np.concatenate(pts)


def _in_tri_prism(p: np.ndarray, hw: float, hd: float) -> np.ndarray:
    hgt = math.sqrt(3) * hw
    return (
        (np.abs(p[:, 2]) <= hd)
        & (p[:, 1] >= -hgt / 2)
        & (np.abs(p[:, 0]) <= (hgt / 2 - p[:, 1]) / math.sqrt(3))
    )


def _in_box(p: np.ndarray, h) -> np.ndarray:
    return np.all(np.abs(p) <= np.asarray(h), axis=1)


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance to a segment by dense sampling of it (independent of the clamp in sd_capsule)."""
    t = np.linspace(0.0, 1.0, 4001)
    seg = a + t[:, None] * (b - a)
    return cKDTree(seg).query(p)[0]


_CAP_A, _CAP_B = np.array([-0.25, -0.5, 0.125]), np.array([0.5, 0.25, -0.375])
_TAN = math.tan(CONE_ANGLE)
_WTAN = math.tan(1.25)

# name -> (surface samples, membership predicate) of the exact primitives of CASES; float64, no twin used.
TRUTH = {
    "sphere": (lambda: 0.5 * _sphere_dirs(0.5), lambda p: np.linalg.norm(p, axis=1) <= 0.5),
    "box": (lambda: _round_box_surface([0.5, 0.25, 0.375], 0.0), lambda p: _in_box(p, [0.5, 0.25, 0.375])),
    "round_box": (
        lambda: _round_box_surface([0.5, 0.25, 0.375], 0.125),
        lambda p: (
            np.linalg.norm(p - np.clip(p, -np.array([0.375, 0.125, 0.25]), [0.375, 0.125, 0.25]), axis=1)
            <= 0.125
        ),
    ),
    "torus": (
        lambda: _revolve(
            0.5 + 0.125 * np.cos(_grid(0, 2 * math.pi, DELTA / 0.125)),
            0.125 * np.sin(_grid(0, 2 * math.pi, DELTA / 0.125)),
        ),
        lambda p: (np.hypot(p[:, 0], p[:, 2]) - 0.5) ** 2 + p[:, 1] ** 2 <= 0.125**2,
    ),
    "cylinder": (
        lambda: np.concatenate(
            [
                _revolve(np.full_like(_grid(-0.5, 0.5), 0.375), _grid(-0.5, 0.5)),
                _disk(0.375, 0.5),
                _disk(0.375, -0.5),
            ]
        ),
        lambda p: (np.hypot(p[:, 0], p[:, 2]) <= 0.375) & (np.abs(p[:, 1]) <= 0.5),
    ),
    "capsule": (
        lambda: _capsule_surface(_CAP_A, _CAP_B, 0.25),
        lambda p: _seg_dist(p, _CAP_A, _CAP_B) <= 0.25,
    ),
    "cone": (
        lambda: _cone_surface(0.5, _TAN),
        lambda p: (np.abs(p[:, 1]) <= 0.5) & (np.hypot(p[:, 0], p[:, 2]) <= (0.5 - p[:, 1]) * _TAN),
    ),
    "cone_wide": (
        lambda: _cone_surface(0.125, _WTAN),
        lambda p: (np.abs(p[:, 1]) <= 0.125) & (np.hypot(p[:, 0], p[:, 2]) <= (0.125 - p[:, 1]) * _WTAN),
    ),
    "tri_prism": (lambda: _tri_prism_surface(0.5, 0.25), lambda p: _in_tri_prism(p, 0.5, 0.25)),
}


@pytest.mark.parametrize("name", list(TRUTH))
def test_twin_against_surface_samples(name):
    surface, inside = TRUTH[name]
    d_s = cKDTree(surface()).query(NEAR)[0]
    f = CASES[name][0].f(NEAR)
    # Sampled distances are true ones rounded up by less than DELTA: an exact twin lies in [d_s - DELTA, d_s].
    assert np.all(np.abs(f) <= d_s + 1e-9), name
    assert np.all(np.abs(f) >= d_s - DELTA), (name, np.max(d_s - np.abs(f)))
    clear = np.abs(f) > 1e-9
    assert np.array_equal((f < 0)[clear], inside(NEAR)[clear]), name


def _ellipsoid_distance(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """True signed distance to an ellipsoid, float64. The nearest point is x_i = r_i^2 y_i / (u + r_i^2 - m^2)
    (y = |p| nudged off the coordinate planes, where the root is unique; m = min(r)), with u > 0 the root of
    sum((r_i y_i / (u + r_i^2 - m^2))^2) = 1, found by bisection on log u (u itself, not u - m^2, keeps the
    precision when p is near the centre and u is tiny)."""
    y = np.maximum(np.abs(p), 1e-12)
    shift = r * r - r.min() ** 2
    i = int(np.argmin(r))
    lo = np.log(r[i] * y[:, i] * (1 - 1e-9))  # below this the i-th term alone exceeds 1
    hi = np.log(np.full(len(y), r.max() * np.linalg.norm(y, axis=1) + 1.0))
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        big = ((r * y / (np.exp(mid)[:, None] + shift)) ** 2).sum(axis=1) > 1.0
        lo, hi = np.where(big, mid, lo), np.where(big, hi, mid)
    x = r * r * y / (np.exp(0.5 * (lo + hi))[:, None] + shift)
    d = np.linalg.norm(x - y, axis=1)
    return np.where(((p / r) ** 2).sum(axis=1) < 1.0, -d, d)


@pytest.mark.parametrize("radii", [(0.75, 0.25, 0.5), (1.0, 0.1, 0.3), (0.5, 0.5, 0.5)])
def test_ellipsoid_is_a_bound(radii):
    r = np.array(radii)
    p = np.concatenate([NEAR, _rng.normal(size=(2000, 3)) * r, 30 * _rng.normal(size=(200, 3))])
    d = _ellipsoid_distance(p, r)
    f = ref.sd_ellipsoid(p, *radii)
    assert np.all(np.sign(f[np.abs(d) > 1e-9]) == np.sign(d[np.abs(d) > 1e-9]))
    assert np.all(np.abs(f) <= np.abs(d) + 1e-9)
    ratio = f[np.abs(d) > 1e-6] / d[np.abs(d) > 1e-6]
    assert ratio.min() >= r.min() / r.max() - 1e-9  # the tightness sdf.h promises
    if r.min() == r.max():
        assert np.allclose(f, d, atol=1e-9)


def _sphere_box_surfaces():
    sphere = 0.5 * _sphere_dirs(0.5)
    box = _round_box_surface([0.5, 0.25, 0.375], 0.0) + [0.5, 0.25, 0.0]
    in_sphere = np.linalg.norm(box, axis=1) < 0.5
    in_box = _in_box(sphere - [0.5, 0.25, 0.0], [0.5, 0.25, 0.375])
    return sphere, box, in_sphere, in_box


@pytest.mark.parametrize("name", ["union", "intersect", "subtract"])
def test_csg_is_a_bound(name):
    sphere, box, box_in_sphere, sphere_in_box = _sphere_box_surfaces()
    surface = {
        "union": np.concatenate([sphere[~sphere_in_box], box[~box_in_sphere]]),
        "intersect": np.concatenate([sphere[sphere_in_box], box[box_in_sphere]]),
        "subtract": np.concatenate([sphere[~sphere_in_box], box[box_in_sphere]]),
    }[name]
    in_s = np.linalg.norm(NEAR, axis=1) <= 0.5
    in_b = _in_box(NEAR - [0.5, 0.25, 0.0], [0.5, 0.25, 0.375])
    inside = {"union": in_s | in_b, "intersect": in_s & in_b, "subtract": in_s & ~in_b}[name]
    d_s = cKDTree(surface).query(NEAR)[0]
    f = CASES[name][0].f(NEAR)
    assert np.all(np.abs(f) <= d_s + 1e-9), name
    clear = np.abs(f) > 1e-9
    assert np.array_equal((f < 0)[clear], inside[clear]), name
    if name == "union":  # exact outside
        assert np.all(np.abs(f - d_s)[~inside] <= DELTA)


@pytest.mark.parametrize("k", [0.25, 1.0, 0.0, -0.5])
def test_smooth_ops_definition(k):
    a, b = _rng.uniform(-2, 2, size=(2, 5000))
    for smooth, hard, sign in (
        (ref.op_smooth_union, np.minimum, 1.0),
        (ref.op_smooth_intersect, np.maximum, -1.0),
    ):
        s, m = smooth(a, b, k), hard(a, b)
        if k <= 0:
            assert np.array_equal(s, m)
            continue
        gap = sign * (m - s)  # how far the blend moves from the hard operator
        assert np.all((gap >= 0) & (gap <= k / 4 + 1e-12))
        assert np.all(gap[np.abs(a - b) >= k] == 0)
        assert np.allclose(gap[a == b], k / 4)
    assert np.array_equal(ref.op_smooth_subtract(a, b, k), ref.op_smooth_intersect(a, -b, k))


def _lattice_min(prim, p: np.ndarray, period, count=None) -> np.ndarray:
    """min over every copy of the primitive (all that can be nearest, or the limited copies), float64."""
    ranges = []
    for axis, (per, c) in enumerate(zip(period, count or (None,) * 3, strict=True)):
        if c is None and per > 0:
            c = int(np.abs(p[:, axis]).max() / per) + 2
        ranges.append([0.0] if per == 0 else per * np.arange(-c, c + 1))
    best = np.full(len(p), np.inf)
    for ox in ranges[0]:
        for oy in ranges[1]:
            for oz in ranges[2]:
                best = np.minimum(best, prim(p - [ox, oy, oz]))
    return best


@pytest.mark.parametrize(
    "name, prim, period, count",
    [
        ("repeat_sphere", lambda q: ref.sd_sphere(q, 0.25), (1.25, 0.0, 1.0), None),
        ("repeat_box_xyz", lambda q: ref.sd_box(q, 0.25, 0.125, 0.375), (0.75, 0.5, 1.0), None),
        ("repeat_limited", lambda q: ref.sd_sphere(q, 0.25), (1.0, 0.75, 0.0), (2, 0, 3)),
        ("repeat_cylinder", lambda q: ref.sd_cylinder(q, 0.25, 0.375), (1.0, 0.0, 0.0), None),
    ],
)
def test_repeat_equals_nearest_copy(name, prim, period, count):
    """A symmetric shape within its cell: the repeated distance is the distance to the whole lattice."""
    p = np.concatenate([NEAR[::2] * 2.0, _rng.uniform(-2.5, 2.5, size=(2000, 3))])
    assert np.allclose(CASES[name][0].f(p), _lattice_min(prim, p, period, count), atol=1e-12)


def test_repeat_of_asymmetric_shape_overestimates():
    """sdf.h's warning is real: a cone that fits its cell along Y still has nearer neighbours' copies."""
    p = _rng.uniform(-2.0, 2.0, size=(4000, 3))
    cone = lambda q: ref.sd_cone(q, 0.5, 0.25)  # noqa: E731
    rep_d = cone(ref.dom_repeat(p, 0.0, 1.0, 0.0))
    true_d = _lattice_min(cone, p, (0.0, 1.0, 0.0))
    assert np.all(rep_d >= true_d - 1e-12)
    assert np.max(rep_d - true_d) > 0.1


@pytest.mark.oclgrind
def test_clean_under_oclgrind(capfd):
    """Every case on Oclgrind (one point per work-item), tiny input: no invalid access, no undefined value."""
    from hostsched.device import DeviceError, shared_device

    try:
        dev = shared_device("oclgrind", packet=1)
    except DeviceError:
        pytest.skip("Oclgrind is not installed")
    pts = np.concatenate([_GRID[:: len(_GRID) // 23], _RANDOM[:8], _GRID[-1:]]).astype(
        np.float32
    )  # 33 points
    got = evaluate(dev, 0, pts)
    dev.queue.finish()
    err = capfd.readouterr().err
    assert "Invalid" not in err and "Uninitialized" not in err and "error" not in err.lower(), err
    p = pts.astype(np.float64)
    for name, (node, size, _kind) in CASES.items():
        r = node.f(p)
        assert np.all(
            np.abs(got[name] - r) <= 1e-5 * (size + np.abs(r)) + 8 * F32_EPS * np.abs(p).max(axis=1)
        )
