"""The peer benchmark's scenes, camera and numpy reference, restated so the benchmarks run without the peers.

``perf.trace_bench`` (scene A) and ``perf.scene_b`` (scene B) time clsdf against other tools (Dr.Jit,
Mitsuba 3) that live in the peers' folder, a checkout of the peer benchmark with its own virtual environment.
That folder is optional: given by ``--peers DIR`` or ``CLSDF_PEERS``, its ``common.py``, ``compare.py`` and
``tool_numpy.py`` are used (and this module's scenes are checked equal to them); without it, this module stands
in for those three, and the benchmarks run their own rows against this module's reference.

The benchmark's contract, as the peers state it: every pixel of a 640x360 image (eye (28, 20, -34) looking at
the origin, Y up, 40 degrees vertical field of view) marches t from 0: p = o + t d, one SDF evaluation per step,
a hit when d(p) < 1e-3 t, else t += d(p), a miss once t > 100 or after 256 steps; a hit's normal is the
normalized central difference of the SDF with step 1e-3 (6 evaluations); depth is t on a hit, -1 on a miss.
Scene A: 20 spheres and 20 axis-aligned boxes drawn from one seeded generator, union by min. Scene B: n tori,
each sampled on its own 64^3 grid with a random rotation baked in, placed at a random centre and scale, sampled
trilinearly, union by min over every grid. All arithmetic in float32.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

W, H = 640, 360
MAX_STEPS = 256
EPS_REL = np.float32(1e-3)
TMAX = np.float32(100.0)
H_NRM = np.float32(1e-3)
GRID_RES = 64
GMARGIN = np.float32(0.1)  # every torus keeps at least this far (grid-local units) inside its box
FOV_Y_DEG = 40.0
EYE = np.array([28.0, 20.0, -34.0])
TARGET = np.array([0.0, 0.0, 0.0])
UP = np.array([0.0, 1.0, 0.0])
SEED = 20240607  # the peers' seed: scene A draws from it, scene B from SEED + 1

ENV = "CLSDF_PEERS"
HOW = f"--peers DIR or {ENV}=DIR (a checkout of the peer benchmark: common.py, tool_drjit.py, ...)"
_F = np.float32
_CHUNK = 16384


def camera_rays(width: int | None = None, height: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Origin (3,) float32 and unit directions (height * width, 3) float32, row-major, first row on top.

    ``width`` and ``height`` default to the module's ``W`` and ``H`` (as the peers' ``camera_rays()``).
    """
    w, h = width or W, height or H
    fwd = TARGET - EYE
    fwd = fwd / np.linalg.norm(fwd)
    right = np.cross(fwd, UP)
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    half = np.tan(np.radians(FOV_Y_DEG) / 2)
    xs = ((np.arange(w) + 0.5) / w * 2 - 1) * half * (w / h)
    ys = (1 - (np.arange(h) + 0.5) / h * 2) * half
    gx, gy = np.meshgrid(xs, ys)
    d = fwd[None, None, :] + gx[..., None] * right + gy[..., None] * up
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return EYE.astype(_F), np.ascontiguousarray(d.reshape(-1, 3).astype(_F))


def scene_a() -> tuple[np.ndarray, np.ndarray]:
    """Spheres (20, 4) float32 [cx, cy, cz, r] and boxes (20, 6) float32 [cx, cy, cz, half extents]."""
    rng = np.random.default_rng(SEED)
    sph = np.zeros((20, 4), _F)
    sph[:, :3] = rng.uniform(-10, 10, (20, 3))
    sph[:, 3] = rng.uniform(0.5, 2.0, 20)
    box = np.zeros((20, 6), _F)
    box[:, :3] = rng.uniform(-10, 10, (20, 3))
    box[:, 3:] = rng.uniform(0.4, 1.5, (20, 3))
    return sph, box


def _rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix, from a unit quaternion."""
    q = rng.normal(size=4)
    a, b, c, d = q / np.linalg.norm(q)
    return np.array(
        [
            [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
            [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
            [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d],
        ]
    )


def scene_b(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Instances (n, 4) float32 [cx, cy, cz, s] and grids (n, 64, 64, 64) float32 [z, y, x], x fastest.

    Grid node i sits at grid-local -1 + 2 i / 63; instance k maps local [-1, 1]^3 to c_k + s_k [-1, 1]^3.
    Each grid is a torus about the local z axis (major radius 0.45-0.6, minor 0.12-0.25), rotated at random.
    """
    rng = np.random.default_rng(SEED + 1)
    inst = np.zeros((n, 4), _F)
    grids = np.zeros((n, GRID_RES, GRID_RES, GRID_RES), _F)
    xs = -1 + 2 * np.arange(GRID_RES) / (GRID_RES - 1)
    z, y, x = np.meshgrid(xs, xs, xs, indexing="ij")
    pts = np.stack([x, y, z], -1)
    for i in range(n):
        inst[i, :3] = rng.uniform(-10, 10, 3)
        inst[i, 3] = rng.uniform(1.0, 3.0)
        major, minor = rng.uniform(0.45, 0.6), rng.uniform(0.12, 0.25)
        p = pts @ _rotation(rng)
        ring = np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2) - major
        grids[i] = np.sqrt(ring**2 + p[..., 2] ** 2) - minor
    return inst, grids


# -- the numpy reference -------------------------------------------------------------------------------------


def _dot(v: np.ndarray) -> np.ndarray:
    """Squared length over the last axis (3), as three products: faster than ``(v ** 2).sum(-1)``."""
    return v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2]


def sdf_a(p: np.ndarray, sph: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Scene A's distance at points ``p`` (m, 3) float32, in chunks of pixels."""
    out = np.empty(len(p), _F)
    for s in range(0, len(p), _CHUNK):
        q = p[s : s + _CHUNK, None, :]
        ds = np.sqrt(_dot(q - sph[None, :, :3])) - sph[None, :, 3]
        e = np.abs(q - box[None, :, :3]) - box[None, :, 3:]
        db = np.sqrt(_dot(np.maximum(e, _F(0)))) + np.minimum(e.max(-1), _F(0))
        out[s : s + _CHUNK] = np.minimum(ds.min(1), db.min(1))
    return out


def sdf_b(inst: np.ndarray, grids: np.ndarray):
    """Scene B's distance as a function of points (m, 3) float32: every grid sampled at every point.

    Outside a grid's box the sample (of the clamped point) minus the distance to the box, but never below that
    distance plus the margin; the grid-local value times the instance's scale.
    """
    r = GRID_RES
    flat = grids.reshape(-1)
    base = np.arange(len(inst), dtype=np.int64) * r**3
    corner = np.array([0, 1, r, r + 1, r * r, r * r + 1, r * r + r, r * r + r + 1], np.int64)
    centre, scale = inst[:, :3], inst[:, 3]

    def sdf(p: np.ndarray) -> np.ndarray:
        out = np.empty(len(p), _F)
        for s in range(0, len(p), _CHUNK):
            q = (p[s : s + _CHUNK, None, :] - centre[None]) / scale[None, :, None]
            dbox = np.sqrt(_dot(np.maximum(np.abs(q) - _F(1), _F(0))))
            u = (np.clip(q, _F(-1), _F(1)) + _F(1)) * _F(0.5 * (r - 1))
            i0 = np.minimum(np.floor(u), _F(r - 2))
            f = u - i0
            i0 = i0.astype(np.int64)
            idx = base[None] + (i0[..., 2] * r + i0[..., 1]) * r + i0[..., 0]
            v = [flat[idx + c] for c in corner]
            fx, fy, fz = f[..., 0], f[..., 1], f[..., 2]
            x0, x1 = v[0] + (v[1] - v[0]) * fx, v[2] + (v[3] - v[2]) * fx
            x2, x3 = v[4] + (v[5] - v[4]) * fx, v[6] + (v[7] - v[6]) * fx
            y0, y1 = x0 + (x1 - x0) * fy, x2 + (x3 - x2) * fy
            loc = y0 + (y1 - y0) * fz - dbox
            loc = np.where(dbox > 0, np.maximum(loc, dbox + GMARGIN), loc)
            out[s : s + _CHUNK] = (loc * scale[None]).min(1)
        return out

    return sdf


def march(o: np.ndarray, dirs: np.ndarray, sdf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sphere-trace every ray (the contract in the module docstring): depth (m,), normals (m, 3), steps (m,).

    Only the rays still marching are evaluated at each step.
    """
    n = len(dirs)
    t = np.zeros(n, _F)
    steps = np.zeros(n, np.int32)
    hit = np.zeros(n, bool)
    live = np.arange(n)
    for _ in range(MAX_STEPS):
        if not len(live):
            break
        tl = t[live]
        d = sdf(o[None] + tl[:, None] * dirs[live])
        steps[live] += 1
        h = d < EPS_REL * tl
        hit[live[h]] = True
        tn = tl + d
        t[live[~h]] = tn[~h]
        live = live[~h & (tn <= TMAX)]
    nrm = np.zeros((n, 3), _F)
    idx = np.flatnonzero(hit)
    if len(idx):
        p = o[None] + t[idx, None] * dirs[idx]
        g = np.zeros((len(idx), 3), _F)
        for axis in range(3):
            e = np.zeros(3, _F)
            e[axis] = H_NRM
            g[:, axis] = sdf(p + e) - sdf(p - e)
        nrm[idx] = g / np.maximum(np.sqrt((g * g).sum(1)), _F(1e-20))[:, None]
    return np.where(hit, t, _F(-1)).astype(_F), nrm, steps


class Tool:
    """The reference as the peers' tools present themselves: ``setup(scene, o, dirs, data)``, ``frame()``."""

    name = "numpy"

    def setup(self, scene: str, o: np.ndarray, dirs: np.ndarray, data) -> dict:
        self.o, self.dirs = o, dirs
        self.sdf = (lambda p: sdf_a(p, *data)) if scene == "A" else sdf_b(*data)
        return {}

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return march(self.o, self.dirs, self.sdf)


def compare(ref: dict, oth: dict, tol_rel: float = 2e-3, tol_abs: float = 1e-2) -> dict:
    """Agreement of two images (``depth``, ``nrm``, ``steps``), with the peer benchmark's tolerances.

    ``hit_agree``: share of pixels where both hit or both miss; ``pix_agree``: share where, on common hits,
    |depth difference| <= tol_abs + tol_rel depth (elsewhere: the hit masks agree); ``nrm_agree``: share of
    common hits whose normals' cosine exceeds 0.99; ``steps_rel``: total steps of ``oth`` over ``ref``'s.
    """
    hr, ho = ref["depth"] > 0, oth["depth"] > 0
    both = hr & ho
    diff = np.abs(ref["depth"] - oth["depth"])
    ok = np.where(both, diff <= tol_abs + tol_rel * np.abs(ref["depth"]), hr == ho)
    out = {
        "hit_ref": int(hr.sum()),
        "hit_oth": int(ho.sum()),
        "hit_agree": float((hr == ho).mean()),
        "pix_agree": float(ok.mean()),
        "max_dd": float(diff[both].max()) if both.any() else 0.0,
        "p99_dd": float(np.percentile(diff[both], 99)) if both.any() else 0.0,
    }
    if both.any() and oth["nrm"].size:
        out["nrm_agree"] = float(((ref["nrm"][both] * oth["nrm"][both]).sum(1) > 0.99).mean())
    if ref["steps"].size and oth["steps"].size:
        out["steps_rel"] = float(oth["steps"].sum() / ref["steps"].sum())
    return out


# -- finding the peers ---------------------------------------------------------------------------------------


class PeersError(ValueError):
    """The peers' folder given does not hold the peer benchmark (a user mistake: one line, exit status 2)."""


def peers_dir(arg: Path | None, source: str = "--peers") -> Path | None:
    """The peers' folder from ``--peers`` (``arg``), else ``CLSDF_PEERS``, else None.

    Raises :class:`PeersError` naming the option or variable when the folder given has no ``common.py``.
    """
    if arg is None:
        env = os.environ.get(ENV, "").strip()
        if not env:
            return None
        arg, source = Path(env), ENV
    p = Path(arg).expanduser().resolve()
    missing = [f for f in ("common.py", "compare.py", "tool_numpy.py") if not (p / f).is_file()]
    if missing:
        raise PeersError(
            f"{source}: {arg} has no {', '.join(missing)}; expected a checkout of the peer benchmark "
            "(common.py, compare.py, tool_numpy.py, tool_drjit.py)"
        )
    return p


def load(peers: Path | None):
    """``(common, compare, tool_numpy, source)``: the peers' modules from ``peers``, else this module for all
    three; ``source`` says which, for the JSON. The peers' scene A and B (n = 5) must equal this module's."""
    me = sys.modules[__name__]
    if peers is None:
        return me, me, me, "perf/peerscene.py (no peers' folder)"
    if str(peers) not in sys.path:
        sys.path.insert(0, str(peers))
    import common
    import compare as cmp
    import tool_numpy

    theirs, ours = common.scene_a(), scene_a()
    tb, ob = common.scene_b(5), scene_b(5)
    same = all(np.array_equal(a, b) for a, b in zip((*theirs, *tb), (*ours, *ob), strict=True))
    if not same:
        raise PeersError(f"--peers: {peers}/common.py defines other scenes than perf/peerscene.py")
    return common, cmp, tool_numpy, f"{peers} (scenes equal to perf/peerscene.py)"


def llvm_library() -> str | None:
    """The LLVM shared library for Dr.Jit's backend: ``DRJIT_LIBLLVM_PATH``, else the newest installed
    ``libLLVM-*.so`` of the usual library folders, else None."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        return env
    found = []
    for folder in ("/usr/lib/x86_64-linux-gnu", "/usr/lib64", "/usr/lib", "/usr/local/lib"):
        for lib in Path(folder).glob("libLLVM-*.so"):
            ver = lib.name[len("libLLVM-") : -len(".so")].split(".")[0]
            if ver.isdigit():
                found.append((int(ver), str(lib)))
    return max(found)[1] if found else None
