"""Primary rays of the peers' scene B (N distinct 64^3 grids): clsdf's accel levels against Mitsuba 3, one run.

    python -m perf.scene_b [--quick] [--json PATH] [--objects 20,60] [--rounds N] [--peers DIR]
                           [--peers-python PY] [--no-drjit] [--rows NAME,...] [--device SPEC ...]

Scene B of the peer benchmark (``perf/peerscene.py``, equal to the peers' ``common.scene_b(n)``: n distinct
64^3 float32 torus grids, grid-local
[-1, 1]^3 placed at world ``c + s [-1, 1]^3``), 640x360 (``--quick``: 320x180), eye (28, 20, -34) looking at the
origin, 40 degrees vertical FOV, at most 256 steps, hit when d < 1e-3 t, miss beyond t = 100, normals by central
differences with h = 1e-3. Each grid is a clsdf mesh object whose field is the peers' array itself, handed to
``Renderer(fields=...)``: values (64, 64, 64) [z, y, x] x fastest, exactly as the peers store them; origin
(-1, -1, -1) and cell 2/63, so node i sits at -1 + 2 i / 63 as in ``common.py``; the object's position is c and
its scale s (no rotation: the peers baked the tori's rotations into the grids). ``margin`` = the peers'
GMARGIN (0.1 local units: every torus keeps at least that far inside its box).

What is mapped so that clsdf runs the peers' algorithm (as perf/trace_bench.py does for scene A):
``trace.hit_epsilon`` = 1e-3 / footprint (clsdf hits when d < hit_epsilon x footprint x t, footprint =
2 tan(fov / 2) / height), and ``trace.mesh_epsilon`` the same (the peers have one band); ``trace.refine`` = 0
and ``trace.pass_by`` = off (the peers stop at the hit test; both were left at the renderer's defaults from
their arrival until 2026-12-24, when the rows' hit masks read 99.68 % and the check failed);
``trace.fallback_epsilon`` = 0 (the peers miss when the steps run out);
``trace.far`` = 100; ``trace.max_steps`` = 256; the normal step fixed at h = 1e-3 (``normal_epsilon`` = 0,
``normal_min`` = h). No lights, ``ao.enabled`` = 0, and only the depth and steps AOVs are read back, so the
frame graph runs no effect and no shade: the frame is the primary trace (and tile_cull / world_update where the
level has them). What differs and is not mapped: outside a grid's box clsdf's field term is
max(e + margin, sample - slack - e) where the peers' is max(e + margin, sample - e) (slack = sqrt(3)/2 cell:
clsdf's is the more conservative bound, so its steps outside boxes can only be shorter; hits are unchanged);
culled and world levels evaluate fewer objects per step, so the union (and the step count) differs away from
surfaces; perbox traces each object in its own box (at most 256 steps per box) and takes the winning
object's normal alone.

Check before timing: every row's first frame is compared with the numpy reference (the peers' ``tool_numpy.py``
and ``compare.py`` where their folder is given, else ``perf/peerscene.py``'s, bit-identical to them), the same
rays: depth agrees where |dd| <= 1e-2 + 2e-3 t, normals where the
cosine > 0.99. A clsdf row passes when the hit masks agree on >= 99.9 % of pixels, depth on >= 99.9 % and
normals on >= 97 % of common hits (a trilinear field's gradient jumps across cell faces, and cells are
0.03-0.1 world units, as wide as the hit band: a hit point moved within the band by another step sequence can
land in the next cell; perbox's normals are the winning object's alone); a row that fails is still timed but
never chosen as "best". Dr.Jit is held to the same thresholds. Mitsuba intersects the exact surface (the sphere
tracers stop up to 1e-3 t before it, on silhouettes dilated by as much) with the trilinear cell's analytic
normal: it passes with >= 99 % of hit masks and >= 98 % of depths agreeing, normals not compared (a sanity
check that it renders the same scene; the peers' ``validate_mitsuba.py`` compares it with a tight-epsilon
tracer).

The peers' folder (``--peers DIR`` or ``CLSDF_PEERS=DIR``: a checkout of the peer benchmark) is needed only for
the Mitsuba 3 and Dr.Jit rows; without it they are left out, said in one line, and clsdf's rows run alone.
``--device`` (repeatable, or comma-separated) runs every clsdf row on each device named, rows ``IMPL/row``, in
the same interleaved rounds; a row a device cannot build is skipped with the build error in the JSON.

Timing: ``--rounds`` interleaved rounds after warm-up (in an order drawn afresh every round,
perf.round_order, so the host's load and a peer's spinning threads hit every row alike). clsdf: the sum of
the frame's stage times from OpenCL event timestamps (``Frame.timings``: trace, plus tile_cull / world_update / trace_box where the level runs them; readback excluded; per stage
medians kept); Mitsuba 3 and Dr.Jit: the wall time of the peers' ``Tool.frame()`` (one batched
``ray_intersect`` with normals, or the Dr.Jit tracer), each run in the peers' virtual environment in a
subprocess that this process drives one frame at a time. ``ratio_to_mitsuba`` is the median over rounds of
(row time / Mitsuba time in the same round). ``best`` is the fastest clsdf row that passed its check;
``target_met``: best faster than Mitsuba at every N; ``target_met_by_world_level``: the world row itself.
``world_build_ms``: the world field's first (full) build, paid once; later frames update nothing (no object
moves), so their world_update is 0.

``samples_per_pixel`` counts field samples of the primary trace: (steps + 6 normal samples per hit) times the
mesh objects evaluated per step (all of them for deferred, the tile's list for culled and world, one for
perbox, whose steps AOV counts every box's steps); at the world level a step in empty space reads only the world
field, which the steps AOV cannot tell apart, so the figure is an upper bound there (and at hybrid).

Rows (``--rows`` picks some): the levels deferred (the naive union), culled, world, perbox in float fields, the
same with half fields (``*_half``), knob variants of the world and perbox levels, and ``hybrid`` /
``hybrid_half`` (per box with the world field; left out where ``clsdf.accel`` has no such level). Writes JSON (default
``perf/results/scene_b.json``) and prints a table. Run with ``--worker TOOL`` (by the peers' Python, never by
the user), it is the Mitsuba / Dr.Jit driver: it reads ``setup N W H`` / ``frame`` / ``dump PATH`` / ``quit``
lines on stdin and answers one JSON line each.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
DEFAULT_PEERS_PY = Path("/tmp/peers-venv/bin/python")
DEFAULT_JSON = Path(__file__).resolve().parent / "results" / "scene_b.json"
N_NORMAL = 6  # central differences

# name -> (accel level, field precision, extra settings)
ROWS: dict[str, tuple[str, str, dict]] = {
    "deferred": ("deferred", "float", {}),
    "culled": ("culled", "float", {}),
    "world": ("world", "float", {}),
    "perbox": ("perbox", "float", {}),
    "culled_half": ("culled", "half", {}),
    "world_half": ("world", "half", {}),
    "perbox_half": ("perbox", "half", {}),
    "world_r128": ("world", "float", {"world.resolution": 128}),
    "perbox_object": ("perbox", "float", {"trace_box.dispatch": "object"}),
    "hybrid": ("hybrid", "float", {}),  # rows of levels the renderer lacks are left out of the default
    "hybrid_half": ("hybrid", "half", {}),
}
QUICK_ROWS = ("deferred", "culled", "world", "perbox", "world_half", "perbox_half")
# A clsdf row is checked against the numpy reference before timing (see the module docstring).
MIN_HIT_AGREE = 0.999
MIN_PIX_AGREE = 0.999
MIN_NRM_AGREE = 0.97
MITSUBA_MIN_HIT = 0.99
MITSUBA_MIN_PIX = 0.98


class BenchInputError(ValueError):
    """A bad option or a missing input of this benchmark (``main`` prints it as one line, exit status 2)."""


def camera_rays(common, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The peers' primary rays at ``width`` x ``height``: origin (3,) float32, directions (H*W, 3) float32."""
    old = common.W, common.H
    common.W, common.H = width, height  # camera_rays reads the module's W, H
    try:
        return common.camera_rays()
    finally:
        common.W, common.H = old


# -- the clsdf side ------------------------------------------------------------------------------------------

# Scene.from_dict checks that a mesh object's file exists and has a mesh suffix; the renderer never opens it
# because Renderer(fields=...) supplies every field. A tetrahedron, so the file is at least a valid mesh.
STUB_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def peer_fields(common, inst: np.ndarray, grids: np.ndarray, precision: str) -> dict:
    """The peers' grids as :class:`clsdf.bake.Field` objects, by object index.

    Parameters
    ----------
    inst : (n, 4) float32 [cx, cy, cz, s]; grids : (n, 64, 64, 64) float32 [z, y, x], x fastest
    precision : 'float' (the peers' values unchanged) or 'half' (rounded toward zero, as the atlas stores
        them, so ``values`` is what the device reads)

    ``mesh_hash`` is the SHA-256 of the grid's float32 bytes (there is no mesh: the grid is the asset);
    ``settings`` names the source and the grid; ``info['margin']`` is the peers' GMARGIN.
    """
    from clsdf.bake import Field
    from hostsched.atlas import half_rtz_bits

    res = int(common.GRID_RES)
    out = {}
    for i, g in enumerate(grids):
        vals = np.ascontiguousarray(g, np.float32)
        if precision == "half":
            vals = half_rtz_bits(vals).view(np.float16).astype(np.float32)
        out[i] = Field(
            values=vals,
            origin=np.full(3, -1.0),  # node (0, 0, 0) at local -1; node i at -1 + 2 i / (res - 1)
            cell=2.0 / (res - 1),
            precision=precision,
            mesh_hash=hashlib.sha256(np.ascontiguousarray(g, "<f4").tobytes()).hexdigest(),
            settings={"source": "peers common.scene_b", "n": len(grids), "grid": i, "resolution": res},
            info={"margin": float(common.GMARGIN), "source": "the peer benchmark's scene_b"},
        )
    return out


def build_scene(common, inst: np.ndarray, precision: str, width: int, height: int, stub: Path):
    """Scene B as a clsdf :class:`~clsdf.scene.Scene`: one mesh object per grid (position c, scale s)."""
    from clsdf.scene import Scene

    objs = [
        {
            "name": f"grid{i}",
            "mesh": str(stub),
            "field": {"resolution": int(common.GRID_RES), "precision": precision},
            "position": [float(v) for v in row[:3]],
            "scale": float(row[3]),
            "material": "m",
        }
        for i, row in enumerate(inst)
    ]
    data = {
        "camera": {
            "position": [float(v) for v in common.EYE],
            "target": [float(v) for v in common.TARGET],
            "up": [float(v) for v in common.UP],
            "fov": float(common.FOV_Y_DEG),
            "resolution": [int(width), int(height)],
        },
        "materials": {"m": {"color": [0.8, 0.8, 0.8]}},
        "objects": objs,
    }
    return Scene.from_dict(data)


def settings_for(common, level: str, height: int, extra: dict):
    """Settings that make clsdf's primary trace the peers' algorithm (module docstring), at ``level``."""
    from clsdf.settings import Settings

    footprint = 2.0 * math.tan(math.radians(common.FOV_Y_DEG) / 2.0) / height
    return Settings.build(
        overrides={
            "accel.level": level,
            "trace.max_steps": int(common.MAX_STEPS),
            "trace.hit_epsilon": float(common.EPS_REL) / footprint,
            # The peers stop at the hit test, in one band for every object: no refinement, no pass-by, and
            # the mesh band (the renderer's default, narrower at whole fields) at the peers' band.
            "trace.mesh_epsilon": float(common.EPS_REL) / footprint,
            "trace.refine": 0,
            "trace.pass_by": "off",
            "trace.fallback_epsilon": 0.0,
            "trace.far": float(common.TMAX),
            "trace.normal": "central",
            "ao.enabled": 0,
            "shadow.enabled": 0,
            **extra,
        }
    )


def make_renderer(
    common, inst, grids, row: str, width: int, height: int, stub: Path, device: str | None = None
):
    """A :class:`Renderer` for one row of :data:`ROWS` on ``device`` (a spec; None: the renderer's choice).
    Programs build here: raises ``hostsched.program.BuildError`` where the device cannot build the row."""
    from clsdf.render import Renderer

    level, precision, extra = ROWS[row]
    h = float(common.H_NRM)

    class _PeerNormals(Renderer):
        def trace_params(self):
            # The peers use a fixed h; ours is h = max(normal_epsilon * footprint * t, normal_min).
            return replace(super().trace_params(), normal_epsilon=0.0, normal_min=h)

    scene = build_scene(common, inst, precision, width, height, stub)
    fields = peer_fields(common, inst, grids, precision)
    return _PeerNormals(
        scene, device=device, settings=settings_for(common, level, height, extra), fields=fields
    )


def frame_arrays(frame) -> dict[str, np.ndarray]:
    """depth (N,) float32 (-1 on miss), nrm (N, 3) float32, steps (N,) int64: the peers' image layout."""
    out = {
        "depth": frame.aovs["depth"].reshape(-1).astype(np.float32),
        "steps": frame.aovs["steps"].reshape(-1).astype(np.int64),
    }
    nrm = frame.aovs.get("normal")
    out["nrm"] = np.zeros((0, 3), np.float32) if nrm is None else nrm.reshape(-1, 3).astype(np.float32)
    return out


def stage_ms(frame) -> dict[str, float]:
    """Per-stage device ms of one frame, readback left out."""
    return {k: float(v) for k, v in frame.timings.items() if k != "readback"}


def samples_per_pixel(r, img: dict) -> tuple[float, bool]:
    """Mean field samples per pixel of the primary trace, and whether it is an upper bound (module docstring)."""
    from perf.ladder import _mesh_objects_per_pixel

    hit = (img["depth"] > 0).reshape(r.height, r.width)
    per_step = img["steps"].reshape(r.height, r.width) + N_NORMAL * hit
    if r.perbox is not None:  # hybrid: its world-field steps are in the steps AOV too
        return float(per_step.mean()), r.world is not None
    return float((per_step * _mesh_objects_per_pixel(r)).mean()), r.world is not None


def check(a: dict) -> bool:
    """Whether a clsdf row's first frame agrees with the numpy reference (the thresholds above)."""
    ok = a["hit_agree"] >= MIN_HIT_AGREE and a["pix_agree"] >= MIN_PIX_AGREE
    return ok and a.get("nrm_agree", 1.0) >= MIN_NRM_AGREE


def check_peer(tool: str, a: dict) -> bool:
    """Dr.Jit runs the reference's algorithm: the clsdf thresholds. Mitsuba hits the exact surface (no hit band,
    no dilated silhouettes, the trilinear cell's analytic normal): the same scene if >= 99 % of hit masks and
    >= 98 % of depths agree (grazing hits stop farther before the surface along the ray); normals not compared."""
    if tool == "drjit":
        return check(a)
    return a["hit_agree"] >= MITSUBA_MIN_HIT and a["pix_agree"] >= MITSUBA_MIN_PIX


# -- the peers' side: a worker in the peers' venv ------------------------------------------------------------


class Peer:
    """Drives one peers' tool (``mitsuba`` or ``drjit``) in a subprocess, one frame per :meth:`frame`."""

    def __init__(self, tool: str, python: Path, peers: Path):
        from perf.peerscene import llvm_library

        if not Path(python).is_file():
            raise RuntimeError(f"no peers' Python at {python} (see perf/README.md, scene_b, for the set-up)")
        llvm = llvm_library()
        if llvm is None:
            raise RuntimeError(
                "no libLLVM-*.so for the LLVM backend (apt-get install libllvm19; drjit 1.5 fails on LLVM 15)"
            )
        env = dict(os.environ)
        env["DRJIT_LIBLLVM_PATH"] = llvm
        self.tool = tool
        self.proc = subprocess.Popen(
            [str(python), str(Path(__file__).resolve()), "--worker", tool, "--peers", str(peers)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
            text=True,
            cwd=str(peers),
        )
        self.info = self._read()

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            rc = self.proc.wait()
            tail = " | ".join(self.proc.stderr.read().strip().splitlines()[-3:])
            raise RuntimeError(f"{self.tool} worker exited (status {rc}): {tail}")
        rec = json.loads(line)
        if "error" in rec:
            raise RuntimeError(f"{self.tool} worker: {rec['error']}")
        return rec

    def _ask(self, cmd: str) -> dict:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()
        return self._read()

    def setup(self, n: int, width: int, height: int) -> dict:
        """Load scene B with ``n`` grids; returns the tool's info with ``setup_s`` and ``first_s``."""
        return self._ask(f"setup {n} {width} {height}")

    def frame(self) -> float:
        """Seconds for one frame."""
        return float(self._ask("frame")["s"])

    def images(self, path: Path) -> dict[str, np.ndarray]:
        self._ask(f"dump {path}")
        with np.load(path) as z:
            return {k: z[k] for k in z.files}

    def close(self) -> None:
        try:
            self._ask("quit")
            self.proc.wait(timeout=30)
        except (OSError, RuntimeError, ValueError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()


def worker(tool: str, peers: Path) -> None:
    """The peers' driver loop (runs in the peers' venv; imports nothing from clsdf but clsdf.atomic)."""
    sys.path.insert(0, str(peers))
    sys.path.insert(0, str(REPO))  # clsdf.atomic needs only the standard library
    import importlib

    import common

    from clsdf.atomic import atomic_path

    try:
        mod = importlib.import_module({"mitsuba": "tool_mitsuba", "drjit": "tool_drjit"}[tool])
    except Exception as e:  # noqa: BLE001 (any import failure becomes the row's reason)
        print(json.dumps({"error": f"import {tool}: {type(e).__name__}: {e}"}), flush=True)
        return
    print(json.dumps({"tool": tool}), flush=True)
    t, out = None, None
    for line in sys.stdin:
        cmd = line.split()
        if not cmd or cmd[0] == "quit":
            print("{}", flush=True)
            return
        if cmd[0] == "setup":
            n, w, h = (int(v) for v in cmd[1:4])
            o, dirs = camera_rays(common, w, h)
            t = mod.Tool()
            t0 = time.perf_counter()
            info = dict(t.setup("B", o, dirs, common.scene_b(n)) or {})
            info["setup_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            out = t.frame()  # traces and compiles
            info["first_s"] = time.perf_counter() - t0
            print(json.dumps(info), flush=True)
        elif cmd[0] == "frame":
            t0 = time.perf_counter()
            out = t.frame()
            print(json.dumps({"s": time.perf_counter() - t0}), flush=True)
        elif cmd[0] == "dump":
            depth, nrm, steps = out
            with atomic_path(cmd[1]) as tmp:
                np.savez(  # noqa: TID251 (inside atomic_path)
                    tmp,
                    depth=np.asarray(depth, np.float32).reshape(-1),
                    nrm=np.asarray(nrm, np.float32).reshape(-1, 3),
                    steps=np.zeros(0, np.int64) if steps is None else np.asarray(steps, np.int64).reshape(-1),
                )
            print("{}", flush=True)


# -- the benchmark -------------------------------------------------------------------------------------------


def _reference(common, tool_numpy, n: int, width: int, height: int) -> tuple[dict, float]:
    o, dirs = camera_rays(common, width, height)
    t0 = time.perf_counter()
    tn = tool_numpy.Tool()
    tn.setup("B", o, dirs, common.scene_b(n))
    depth, nrm, steps = tn.frame()
    ref = {"depth": depth.reshape(-1), "nrm": nrm.reshape(-1, 3), "steps": steps.astype(np.int64).reshape(-1)}
    return ref, time.perf_counter() - t0


def _stats(ts: list[float]) -> dict:
    a = np.asarray(ts, np.float64)
    return {
        "ms": float(np.median(a)),
        "ms_iqr": [float(np.percentile(a, 25)), float(np.percentile(a, 75))],
        "ms_min": float(a.min()),
        "times_ms": [round(float(x), 3) for x in a],
    }


def run_n(
    n: int,
    rows: tuple[str, ...],
    peers_rows: dict,
    width: int,
    height: int,
    rounds: int,
    warmup: int,
    ctx: dict,
) -> dict:
    """One N: reference, checks, then the interleaved rounds. ``peers_rows``: tool -> :class:`Peer`."""
    from perf import PEER_SETTLE_S, round_order  # not at the top: the worker runs in the peers' venv

    common, compare, tool_numpy = ctx["peers"]
    ref, ref_s = _reference(common, tool_numpy, n, width, height)
    print(f"N={n}: numpy reference {ref_s:.1f} s, {int((ref['depth'] > 0).sum())} hits", file=sys.stderr)
    inst, grids = common.scene_b(n)
    out: dict = {
        "objects": n,
        "peer_settle_ms": 1e3 * PEER_SETTLE_S,
        "reference": {
            "tool": f"numpy ({ctx['source']})",
            "seconds": ref_s,
            "hits": int((ref["depth"] > 0).sum()),
        },
        "rows": {},
    }
    from hostsched.device import DeviceError
    from hostsched.program import BuildError
    from perf.trace_bench import _first_line

    renderers = {}
    for spec, tag, name in [(d, t, nm) for d, t in ctx["tags"] for nm in rows]:
        t0 = time.perf_counter()
        key = tag + name
        try:
            r = make_renderer(common, inst, grids, name, width, height, ctx["stub"], spec)
            f = r.render(("depth", "normal", "steps"))
        except (BuildError, DeviceError) as e:
            out["rows"][key] = {"tool": "clsdf", "skipped": _first_line(e)}
            print(f"  {key:14s} skipped: {_first_line(e)}", file=sys.stderr)
            continue
        first_s = time.perf_counter() - t0
        img = frame_arrays(f)
        a = compare.compare(ref, img)
        spp, upper = samples_per_pixel(r, img)
        level, precision, extra = ROWS[name]
        out["rows"][key] = {
            "tool": "clsdf",
            "device": f"{r.device.profile.name} ({r.device.profile.platform})",
            "level": level,
            "precision": precision,
            "settings": extra,
            "build_and_first_s": first_s,
            "first_frame_stages_ms": stage_ms(f),
            "world_build_ms": float(f.timings.get("world_update", 0.0)),
            "hits": int((img["depth"] > 0).sum()),
            "steps_per_pixel": float(img["steps"].mean()),
            "samples_per_pixel": spp,
            "samples_upper_bound": upper,
            "agreement": a,
            "check_passed": check(a),
        }
        renderers[key] = r
        ctx["devices"][f"{r.device.profile.name} ({r.device.profile.platform})"] = r.features.pw
        print(
            f"  {key:14s} first {first_s:5.1f} s  hit {100 * a['hit_agree']:.3f}%  depth "
            f"{100 * a['pix_agree']:.3f}%  nrm {100 * a.get('nrm_agree', 0):.2f}%  {spp:8.1f} samples/px",
            file=sys.stderr,
        )
    live = {}
    for tool, p in peers_rows.items():
        if p is None:
            continue
        try:
            info = p.setup(n, width, height)
            with tempfile.TemporaryDirectory() as tmp:
                img = p.images(Path(tmp) / f"{tool}_B_{n}.npz")
            a = compare.compare(ref, img)
            out["rows"][tool] = {
                "tool": tool,
                "version": info.get("version", ""),
                "note": info.get("note", ""),
                "setup_s": info.get("setup_s"),
                "first_s": info.get("first_s"),
                "hits": int((img["depth"] > 0).sum()),
                "agreement": a,
                "check_passed": check_peer(tool, a),
            }
            live[tool] = p
            print(
                f"  {tool:14s} first {info.get('first_s', 0):5.1f} s  hit {100 * a['hit_agree']:.3f}%",
                file=sys.stderr,
            )
        except (OSError, RuntimeError, ValueError) as e:
            out["rows"][tool] = {"tool": tool, "unavailable": f"{type(e).__name__}: {e}"}
            print(f"  {tool} unavailable: {e}", file=sys.stderr)

    names = list(renderers) + list(live)
    times: dict[str, list[float]] = {k: [] for k in names}
    stages: dict[str, list[dict]] = {k: [] for k in renderers}
    # Not "normal": decoding it is host work, not tracing (the kernel writes it anyway).
    aovs = ("depth", "steps")
    for rnd in range(warmup + rounds):
        for name in round_order(names, rnd):  # no row always follows the same one (a peer's pool spins)
            if name in live:
                ms = 1e3 * live[name].frame()
                time.sleep(PEER_SETTLE_S)  # until its pool idles: perf.PEER_SETTLE_S
                st = None
            else:
                st = stage_ms(renderers[name].render(aovs))
                ms = sum(st.values())
            if rnd >= warmup:
                times[name].append(ms)
                if st is not None:
                    stages[name].append(st)
    for name in names:
        row = out["rows"][name]
        row.update(_stats(times[name]))
        if name in stages:
            keys = sorted({s for d in stages[name] for s in d})
            row["stages_ms"] = {s: float(np.median([d.get(s, 0.0) for d in stages[name]])) for s in keys}
        row["mrays_per_s"] = width * height / row["ms"] / 1e3
        if "mitsuba" in live:
            ratios = np.asarray(times[name]) / np.asarray(times["mitsuba"])
            row["ratio_to_mitsuba"] = float(np.median(ratios))
            row["ratio_iqr"] = [float(np.percentile(ratios, 25)), float(np.percentile(ratios, 75))]
    ok = [k for k in renderers if out["rows"][k]["check_passed"]]  # across devices: the best of all
    if ok:
        best = min(ok, key=lambda k: out["rows"][k]["ms"])
        out["best"] = {"row": best, "ms": out["rows"][best]["ms"]}
        if "ratio_to_mitsuba" in out["rows"][best]:
            out["best"]["ratio_to_mitsuba"] = out["rows"][best]["ratio_to_mitsuba"]
            out["best"]["faster_than_mitsuba"] = out["rows"][best]["ratio_to_mitsuba"] < 1.0
    return out


def run(
    ns: tuple[int, ...],
    rows: tuple[str, ...],
    width: int,
    height: int,
    rounds: int,
    warmup: int,
    peers: Path | None,
    peers_python: Path,
    drjit: bool,
    devices: list[str | None] | None = None,
) -> dict:
    from perf import peerscene
    from perf.trace_bench import _device_tags, git_state

    common, compare, tool_numpy, source = peerscene.load(peers)
    ctx: dict = {
        "peers": (common, compare, tool_numpy),
        "source": source,
        "tags": _device_tags(devices or [None]),
        "devices": {},
    }
    res: dict = {
        "scene": "B",
        "scene_source": source,
        "width": width,
        "height": height,
        "max_steps": int(common.MAX_STEPS),
        "eps_rel": float(common.EPS_REL),
        "t_max": float(common.TMAX),
        "rounds": rounds,
        "warmup": warmup,
        "thresholds": {
            "hit_agree": MIN_HIT_AGREE,
            "pix_agree": MIN_PIX_AGREE,
            "nrm_agree": MIN_NRM_AGREE,
            "mitsuba_hit_agree": MITSUBA_MIN_HIT,
            "mitsuba_pix_agree": MITSUBA_MIN_PIX,
        },
        "command": " ".join(["python -m perf.scene_b", *sys.argv[1:]]),
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "commit": git_state(),
        "by_n": [],
    }
    tools = ("mitsuba", "drjit") if drjit else ("mitsuba",)
    peers_rows: dict = {}
    if peers is None:
        print(f"Mitsuba 3 and Dr.Jit rows not run: no peers' folder; give {peerscene.HOW}", file=sys.stderr)
    for tool in tools:
        if peers is None:
            peers_rows[tool] = None
            res[f"{tool}_unavailable"] = f"no peers' folder ({peerscene.HOW})"
            continue
        try:
            peers_rows[tool] = Peer(tool, peers_python, peers)
        except (OSError, RuntimeError, ValueError) as e:
            peers_rows[tool] = None
            res[f"{tool}_unavailable"] = f"{type(e).__name__}: {e}"
            print(f"{tool} unavailable: {e}", file=sys.stderr)
    with tempfile.TemporaryDirectory(prefix="clsdf-scene-b-") as tmp:
        ctx["stub"] = Path(tmp) / "stand_in.obj"
        ctx["stub"].write_text(STUB_OBJ)
        try:
            for n in ns:
                res["by_n"].append(run_n(n, rows, peers_rows, width, height, rounds, warmup, ctx))
        finally:
            for p in peers_rows.values():
                if p is not None:
                    p.close()
    for n_res in res["by_n"]:
        for tool in tools:
            if peers_rows[tool] is None:
                n_res["rows"][tool] = {"tool": tool, "unavailable": res[f"{tool}_unavailable"]}
    res["device"] = "; ".join(f"{d}, packet {pw}" for d, pw in ctx["devices"].items())
    bests = [b.get("best", {}) for b in res["by_n"]]
    if all("faster_than_mitsuba" in b for b in bests):
        res["target_met"] = all(b["faster_than_mitsuba"] for b in bests)
    # The wording: "with culling and the world field": the world row itself, at every N.
    worlds = [b["rows"].get("world", {}) for b in res["by_n"]]
    if all("ratio_to_mitsuba" in w and w["check_passed"] for w in worlds):
        res["target_met_by_world_level"] = all(w["ratio_to_mitsuba"] < 1.0 for w in worlds)
    return res


def table(res: dict) -> str:
    lines = [
        f"scene B {res['width']}x{res['height']}, {res.get('device')}, {res['rounds']} interleaved rounds",
        "| N | row | ms median [IQR] | x Mitsuba [IQR] | stages ms | steps/px | samples/px | hit agree "
        "| depth agree | normals agree |",
        "|" + "---|" * 10,
    ]
    for b in res["by_n"]:
        for name, v in b["rows"].items():
            if "unavailable" in v or "skipped" in v:
                why = v.get("unavailable") or v["skipped"]
                lines.append(f"| {b['objects']} | {name} | not run: {why} |" + " |" * 7)
                continue
            a = v["agreement"]
            ratio = "-"
            if "ratio_to_mitsuba" in v:
                ratio = f"{v['ratio_to_mitsuba']:.2f} [{v['ratio_iqr'][0]:.2f}-{v['ratio_iqr'][1]:.2f}]"
            st = " + ".join(f"{k} {x:.1f}" for k, x in v.get("stages_ms", {}).items()) or "-"
            spp = "-"
            if "samples_per_pixel" in v:
                spp = f"{v['samples_per_pixel']:.0f}" + ("*" if v["samples_upper_bound"] else "")
            spx = f"{v['steps_per_pixel']:.1f}" if "steps_per_pixel" in v else "-"
            mark = "" if v["check_passed"] else " (check failed)"
            lines.append(
                f"| {b['objects']} | {name}{mark} | {v['ms']:.1f} [{v['ms_iqr'][0]:.1f}-{v['ms_iqr'][1]:.1f}] "
                f"| {ratio} | {st} | {spx} | {spp} | {100 * a['hit_agree']:.3f}% | {100 * a['pix_agree']:.3f}% "
                f"| {100 * a.get('nrm_agree', 0):.2f}% |"
            )
        if "best" in b:
            bb = b["best"]
            r = f"{bb['ratio_to_mitsuba']:.2f}" if "ratio_to_mitsuba" in bb else "-"
            lines.append(f"| {b['objects']} | **best: {bb['row']}** | {bb['ms']:.1f} | {r} |" + " |" * 6)
    lines.append("* upper bound (world-field steps counted as object samples)")
    if "target_met_by_world_level" in res:
        met = "met" if res["target_met_by_world_level"] else "NOT met"
        lines.append(f"target at the world level alone (culling + world field) at every N: {met}")
    if "target_met" in res:
        lines.append(
            f"target (best clsdf row faster than Mitsuba 3 at every N): {'met' if res['target_met'] else 'NOT met'}"
        )
    return "\n".join(lines)


def _parse_list(text: str, what: str, choices=None) -> tuple:
    items = tuple(s.strip() for s in text.split(",") if s.strip())
    if not items:
        raise BenchInputError(f"--{what}: empty list")
    if choices is not None:
        bad = [s for s in items if s not in choices]
        if bad:
            raise BenchInputError(f"--{what}: unknown row '{bad[0]}'; expected one of: {', '.join(choices)}")
        return items
    try:
        ns = tuple(int(s) for s in items)
    except ValueError:
        raise BenchInputError(f"--{what}: {text!r}; expected object counts, e.g. 20,60") from None
    if any(not 1 <= v <= 255 for v in ns):
        raise BenchInputError(f"--{what}: {text!r}; expected counts from 1 to 255")
    return ns


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="320x180, fewer rows, 3 rounds, 1 warm-up")
    ap.add_argument("--rounds", type=int, default=None, help="timed rounds (default 7, --quick 3)")
    ap.add_argument("--objects", default="20,60", help="object counts N (default 20,60)")
    ap.add_argument("--rows", default=None, help=f"clsdf rows (default all: {','.join(ROWS)})")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON, help=f"output (default {DEFAULT_JSON})")
    ap.add_argument(
        "--peers",
        type=Path,
        default=None,
        help="the peer benchmark's folder, for the Mitsuba and Dr.Jit rows (default: $CLSDF_PEERS; none: none)",
    )
    ap.add_argument(
        "--device",
        action="append",
        default=None,
        metavar="SPEC",
        help="device(s) to run every clsdf row on, e.g. --device pocl --device intel (default: automatic)",
    )
    ap.add_argument(
        "--peers-python",
        type=Path,
        default=DEFAULT_PEERS_PY,
        help="Python of the peers' venv, with mitsuba and drjit (default /tmp/peers-venv/bin/python)",
    )
    ap.add_argument("--no-drjit", action="store_true", help="leave out the Dr.Jit row")
    ap.add_argument("--worker", default=None, choices=("mitsuba", "drjit"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:  # in the peers' venv: nothing of clsdf but clsdf.atomic may be imported there
        worker(a.worker, a.peers)
        return 0
    from clsdf import accel
    from clsdf.errors import UserError
    from hostsched.device import DeviceError, shared_device
    from perf import write_json  # not at the top: the worker runs in the peers' venv, without perf
    from perf.peerscene import PeersError, peers_dir

    known = tuple(k for k, v in ROWS.items() if v[0] in accel.LEVELS)
    try:
        ns = _parse_list(a.objects, "objects")
        rows = _parse_list(a.rows, "rows", known) if a.rows else (QUICK_ROWS if a.quick else known)
        rounds = a.rounds if a.rounds is not None else (3 if a.quick else 7)
        if rounds < 1:
            raise BenchInputError(f"--rounds: {rounds}; expected at least 1")
        w, h = (320, 180) if a.quick else (640, 360)
        peers = peers_dir(a.peers)
        devices = [d.strip() for x in a.device for d in x.split(",") if d.strip()] if a.device else [None]
        for d in devices:
            shared_device(d)  # a spec that matches nothing: one line before any work
        warm = 1 if a.quick else 2
        res = run(ns, rows, w, h, rounds, warm, peers, a.peers_python, not a.no_drjit, devices)
    except (BenchInputError, UserError, PeersError, DeviceError) as e:
        print(f"perf.scene_b: {e}", file=sys.stderr)
        return 2
    write_json(a.json, res)
    print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
