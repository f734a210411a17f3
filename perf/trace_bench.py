"""Primary-ray trace of the peers' scene A: clsdf's ``trace`` kernel in several forms against Dr.Jit, one run.

    python -m perf.trace_bench [--quick] [--json PATH] [--rounds N] [--device SPEC ...] [--variants A,B]
                               [--peers DIR] [--peers-python PY]

Scene A of the peer benchmark (``perf/peerscene.py``: 20 spheres and 20 boxes from one seeded generator, each
an object, union by min), 640x360, eye (28, 20, -34) looking at the origin, 40 degrees vertical FOV, at most 256
steps, hit when d < 1e-3 t, miss beyond t = 100, no fallback hit on running out of steps, normals by central
differences with the peers' step h = 1e-3. Before timing, every variant's hit mask, depth, normals and step
counts are compared with the numpy reference (the peers' ``tool_numpy.py`` and ``compare.py`` where the peers'
folder is given, else ``perf/peerscene.py``'s, which match them bit for bit).

Variants, timed frame by frame in interleaved rounds (in an order drawn afresh every round: perf.round_order): ``p16_builtins``
(packet 16, CLSDF_BUILTINS=1), ``p16_portable`` (packet 16, CLSDF_BUILTINS=0), ``p8`` (packet 8, builtins
as the device profile chooses), ``p8_builtins`` (forced on), ``p1`` (the GPU form), all at ``accel.level``
deferred (every object at every step, the peers' algorithm); ``p16_culled``: packet 16 at the renderer's
default level, culled (8x8 tile lists: rays in tiles without objects stop after one step, so its steps are
not the reference's and its check reads the step ratio, not equality); and ``drjit``: the peers'
``tool_drjit.py`` run unchanged in the peers' virtual environment (default ``/tmp/peers-venv``), in a
subprocess that this process drives one frame at a time. A variant that a device cannot build (the x86
builtins of p16 need AVX-512) is skipped, with the build error's first line in the JSON (``skipped``).

``--device`` (repeatable, or comma-separated; default: the renderer's own choice) puts every variant on each
device named, rows ``IMPL/variant`` (``pocl/p8``, ``intel/p8``) in the same interleaved rounds, so that
implementations are compared on the same machine state. Dr.Jit needs the peers' folder: ``--peers DIR`` or
``CLSDF_PEERS=DIR`` (a checkout of the peer benchmark, with ``tool_drjit.py``) and ``--peers-python``; without
it the Dr.Jit row is left out, said in one line, and clsdf's rows run alone.

Per variant: ``ms`` is the median over the timed rounds (clsdf: the trace kernel's time from OpenCL event
timestamps, ``Frame.timings["trace"]``, plus ``tile_cull`` for p16_culled; Dr.Jit: the wall time of its frame,
as the peers' bench measures it; ``wall_ms`` is clsdf's whole ``render(("depth", "steps"))`` call),
``mrays_per_s`` = pixels / ms, ``sdf_evals_per_s`` = (sum of the steps AOV + 6 per hit) / ms, and
``ratio_to_drjit``: the median over rounds of the variant's time over Dr.Jit's time in the same round.
Writes JSON (default ``perf/results/trace_bench.json``) and prints a table.

``--isa avx2`` runs every implementation that can be told so on AVX2 code, for the issue's "AVX2 and AVX-512
alike" on one AVX-512 machine: Intel's runtime through ``CL_CONFIG_CPU_TARGET_ARCH=core-avx2`` (its device
profile then takes the ISA's width, hostsched/device.py) and Dr.Jit through its LLVM target (``haswell``
features, 8 lanes). PoCL compiles for the CPU its LLVM knows and takes no such setting: the JSON's
``devices`` says what each implementation compiled for (``target_isa``; () where it is the CPU's own).

Run as a script with ``--worker`` (by the peers' Python, never by the user), it is the Dr.Jit driver: it reads
``frame`` / ``dump PATH`` / ``quit`` lines on stdin and answers one JSON line each.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
DEFAULT_PEERS_PY = Path("/tmp/peers-venv/bin/python")
DEFAULT_JSON = Path(__file__).resolve().parent / "results" / "trace_bench.json"

# name -> (packet width, CLSDF_BUILTINS value or None for the device profile's own choice, accel.level,
# refined). The peers' algorithm evaluates every object at every step and stops at the hit test:
# accel.level deferred (the renderer's default, culled, walks 8x8 tile lists and so takes other steps; it is
# the extra row p16_culled) and no hit refinement (trace.refine 0, trace.pass_by off; the renderer's default
# refinement, which moves hits onto the surface and lets grazing rays march on, is the extra row p8_refined).
VARIANTS = {
    "p16_builtins": (16, "1", "deferred", False),
    "p16_portable": (16, "0", "deferred", False),
    "p8": (8, None, "deferred", False),
    "p8_builtins": (8, "1", "deferred", False),
    "p1": (1, None, "deferred", False),
    "p16_culled": (16, None, "culled", False),
    "p8_refined": (8, None, "deferred", True),
}
TRACE_STAGES = ("tile_cull", "trace")  # what a variant's ms sums: the culled row's tile lists count too


# -- the clsdf side ------------------------------------------------------------------------------------------


def scene_a(common):
    """Scene A as a clsdf :class:`~clsdf.scene.Scene`: one object per sphere and per box, 640x360.

    Parameters
    ----------
    common : the peers' ``common`` module (its ``scene_a()``: spheres (20, 4) float32 [cx, cy, cz, r], boxes
        (20, 6) float32 [cx, cy, cz, half extents])
    """
    from tests.util import scene

    sph, box = common.scene_a()
    objs = [
        {"shape": {"sphere": {"radius": float(s[3])}}, "position": [float(v) for v in s[:3]]} for s in sph
    ]
    # clsdf box sizes are full edge lengths; the peers store half extents.
    objs += [
        {"shape": {"box": {"size": [2.0 * float(v) for v in b[3:]]}}, "position": [float(v) for v in b[:3]]}
        for b in box
    ]
    cam = {
        "position": [float(v) for v in common.EYE],
        "target": [float(v) for v in common.TARGET],
        "up": [float(v) for v in common.UP],
        "fov": float(common.FOV_Y_DEG),
        "resolution": [int(common.W), int(common.H)],
    }
    return scene(objs, camera=cam)


def _settings(common, packet: int, level: str = "deferred", refined: bool = False):
    import math

    from clsdf.settings import Settings

    # Our hit test is d < hit_epsilon * footprint * t with footprint = 2 tan(fov / 2) / height.
    footprint = 2.0 * math.tan(math.radians(common.FOV_Y_DEG) / 2.0) / common.H
    return Settings.build(
        overrides={
            "trace.max_steps": int(common.MAX_STEPS),
            "trace.hit_epsilon": float(common.EPS_REL) / footprint,
            "trace.fallback_epsilon": 0.0,  # the peers miss when steps run out
            "trace.far": float(common.TMAX),
            "trace.normal": "central",
            "trace.packet": packet,
            "accel.level": level,
            # The peers stop at the hit test; refined keeps the renderer's default refinement.
            **({} if refined else {"trace.refine": 0, "trace.pass_by": "off"}),
        }
    )


def make_renderer(
    common,
    packet: int,
    builtins: str | None,
    level: str = "deferred",
    device: str | None = None,
    refined: bool = False,
):
    """A :class:`Renderer` for scene A at one packet width on ``device`` (a spec, None for the renderer's own
    choice), with the peers' fixed normal step h. Raises ``hostsched.program.BuildError`` where the device
    cannot build that form."""
    from dataclasses import replace

    from clsdf.render import Renderer

    h = float(common.H_NRM)

    class _PeerNormals(Renderer):
        def trace_params(self):
            # The peers use a fixed h; ours is h = max(normal_epsilon * footprint * t, normal_min).
            return replace(super().trace_params(), normal_epsilon=0.0, normal_min=h)

    old = os.environ.get("CLSDF_BUILTINS")
    try:
        if builtins is None:
            os.environ.pop("CLSDF_BUILTINS", None)
        else:
            os.environ["CLSDF_BUILTINS"] = builtins
        # programs build here
        return _PeerNormals(
            scene_a(common), device=device, settings=_settings(common, packet, level, refined)
        )
    finally:
        if old is None:
            os.environ.pop("CLSDF_BUILTINS", None)
        else:
            os.environ["CLSDF_BUILTINS"] = old


def frame_arrays(frame) -> dict[str, np.ndarray]:
    """depth (N,) float32 (-1 on miss), nrm (N, 3) float32, steps (N,) int64: the peers' image layout."""
    return {
        "depth": frame.aovs["depth"].reshape(-1).astype(np.float32),
        "nrm": frame.aovs["normal"].reshape(-1, 3).astype(np.float32),
        "steps": frame.aovs["steps"].reshape(-1).astype(np.int64),
    }


def evals_of(img: dict[str, np.ndarray]) -> int:
    """SDF evaluations of one frame: one per step, plus the 6 central-difference samples of each hit."""
    return int(img["steps"].sum() + 6 * int((img["depth"] > 0).sum()))


# -- the Dr.Jit side: a worker in the peers' venv ------------------------------------------------------------


class DrJit:
    """Drives ``tool_drjit.Tool`` in a subprocess, one frame per :meth:`frame` call."""

    def __init__(self, python: Path, peers: Path, isa: str = ""):
        from perf.peerscene import llvm_library

        if not Path(python).is_file():
            raise RuntimeError(f"no peers' Python at {python} (--peers-python; set-up: perf/README.md)")
        llvm = llvm_library()
        if llvm is None:
            raise RuntimeError(
                "no libLLVM-*.so for Dr.Jit's LLVM backend (apt-get install libllvm19; drjit 1.5 fails on LLVM 15)"
            )
        env = dict(os.environ)
        env["DRJIT_LIBLLVM_PATH"] = llvm
        self.proc = subprocess.Popen(
            [
                str(python),
                str(Path(__file__).resolve()),
                "--worker",
                "--peers",
                str(peers),
                *(["--isa", isa] if isa else []),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
            text=True,
            cwd=str(peers),
        )
        self.info = self._read()

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"Dr.Jit worker exited (status {self.proc.wait()})")
        return json.loads(line)

    def _ask(self, cmd: str) -> dict:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()
        return self._read()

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
        except (OSError, RuntimeError, ValueError):
            pass
        self.proc.wait(timeout=30)


# Dr.Jit's LLVM target for ``--isa``: (CPU, features, lanes). Turning avx512f off turns off every AVX-512
# feature that needs it.
DRJIT_TARGETS = {"avx2": ("haswell", "+avx2,+fma,+f16c,+bmi,+bmi2,+lzcnt,+popcnt,+avx,+sse4.2,-avx512f", 8)}


def drjit_set_target(isa: str) -> dict:
    """Point Dr.Jit's LLVM backend at ``DRJIT_TARGETS[isa]``; what it reports before and after, for the JSON.

    drjit-core's ``jit_llvm_set_target`` has C++ linkage and no Python binding in drjit 1.5, so it is called
    by its symbol; a drjit without it is a RuntimeError (the Dr.Jit row is then not run, said in one line).
    """
    import ctypes

    import drjit as dr

    lib = ctypes.CDLL(str(Path(dr.__file__).parent / "libdrjit-core.so"))
    try:
        get_cpu = lib["_Z19jit_llvm_target_cpuv"]
        set_target = lib["_Z19jit_llvm_set_targetPKcS0_j"]
    except AttributeError as e:
        raise RuntimeError(f"this drjit has no jit_llvm_set_target ({e})") from None
    get_cpu.restype = ctypes.c_char_p
    set_target.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    dr.eval(dr.llvm.Float(1.0) + 1.0)  # the backend is up before its target is changed
    before = get_cpu().decode()
    cpu, features, lanes = DRJIT_TARGETS[isa]
    set_target(cpu.encode(), features.encode(), lanes)
    return {
        "target_cpu_before": before,
        "target_cpu": get_cpu().decode(),
        "features": features,
        "lanes": lanes,
    }


def worker(peers: Path, isa: str = "") -> None:
    """The Dr.Jit driver's loop (runs in the peers' venv; imports nothing from clsdf)."""
    sys.path.insert(0, str(peers))
    sys.path.insert(0, str(REPO))  # clsdf.atomic needs only the standard library
    import common
    import tool_drjit

    from clsdf.atomic import atomic_path

    target = drjit_set_target(isa) if isa else {}
    o, dirs = common.camera_rays()
    tool = tool_drjit.Tool()
    info = tool.setup("A", o, dirs, common.scene_a()) or {}
    if target:
        info["target"] = target
    t0 = time.perf_counter()
    out = tool.frame()  # traces and compiles
    info["first_s"] = time.perf_counter() - t0
    print(json.dumps(info), flush=True)
    for line in sys.stdin:
        cmd = line.split()
        if not cmd or cmd[0] == "quit":
            print("{}", flush=True)
            return
        if cmd[0] == "frame":
            t0 = time.perf_counter()
            out = tool.frame()
            print(json.dumps({"s": time.perf_counter() - t0}), flush=True)
        elif cmd[0] == "dump":
            depth, nrm, steps = out
            with atomic_path(cmd[1]) as tmp:
                np.savez(  # noqa: TID251 (inside atomic_path)
                    tmp,
                    depth=np.asarray(depth, np.float32).reshape(-1),
                    nrm=np.asarray(nrm, np.float32).reshape(-1, 3),
                    steps=np.asarray(steps, np.int64).reshape(-1),
                )
            print("{}", flush=True)


# -- the benchmark -------------------------------------------------------------------------------------------


def _agreement(compare, ref: dict, img: dict) -> dict:
    a = compare.compare(ref, img)
    a["steps_equal"] = float((ref["steps"] == img["steps"]).mean())
    return a


def _device_tags(devices: list[str | None]) -> list[tuple[str | None, str]]:
    """(spec, row prefix) per device: the implementation's name (``pocl``, ``intel``), or the spec where two
    devices share one; no prefix when there is one device."""
    from hostsched.device import shared_device

    devices = list(dict.fromkeys(devices))  # a device named twice runs once
    impls = [shared_device(d).profile.impl for d in devices]
    if len(devices) == 1:
        return [(devices[0], "")]
    return [(d, f"{i if impls.count(i) == 1 else d}/") for d, i in zip(devices, impls, strict=True)]


def git_state() -> str:
    """The commit the benchmark ran at, ``+changes`` when the working tree differs from it (for the JSON)."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "kernels", "hostsched", "clsdf"],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + (" +changes in kernels/hostsched/clsdf" if dirty else "")


def _first_line(e: Exception) -> str:
    """The build error in one line: its first ``error:`` line (the compiler's file path left out), else the
    message's first line."""
    import re

    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    # PoCL: "error: FILE:L:C: what"; Intel: "L:C: error: what"
    errs = [ln for ln in lines if re.match(r"^(error: |\S*\d+:\d+: error: )", ln)]
    if errs:
        return "build error: " + re.sub(r"^(error: \S+:\d+:\d+: |\S*\d+:\d+: error: )", "", errs[0])
    return f"{type(e).__name__}: {lines[0] if lines else ''}"


def run(
    rounds: int,
    warmup: int,
    peers: Path | None,
    peers_python: Path,
    devices: list[str | None] | None = None,
    variants: tuple[str, ...] = tuple(VARIANTS),
    isa: str = "",
    settle: float | None = None,
) -> dict:
    """Check and time every variant on every device (and Dr.Jit where the peers' folder is given).

    ``settle``: seconds of sleep after each Dr.Jit frame (default perf.PEER_SETTLE_S), so that its spinning
    pool does not slow the row after it: without it, each row's median depended on how often the draw put it
    there."""
    from hostsched.device import DeviceError
    from hostsched.program import BuildError
    from perf import PEER_SETTLE_S, peerscene, round_order

    settle = PEER_SETTLE_S if settle is None else settle

    common, compare, tool_numpy, source = peerscene.load(peers)
    o, dirs = common.camera_rays()
    t0 = time.perf_counter()
    tn = tool_numpy.Tool()
    tn.setup("A", o, dirs, common.scene_a())
    depth, nrm, steps = tn.frame()
    ref = {"depth": depth.reshape(-1), "nrm": nrm.reshape(-1, 3), "steps": steps.astype(np.int64).reshape(-1)}
    ref_s = time.perf_counter() - t0
    print(f"numpy reference: {ref_s:.1f} s, {int((ref['depth'] > 0).sum())} hits", file=sys.stderr)

    res: dict = {
        "scene": "A",
        "scene_source": source,
        "width": int(common.W),
        "height": int(common.H),
        "max_steps": int(common.MAX_STEPS),
        "eps_rel": float(common.EPS_REL),
        "t_max": float(common.TMAX),
        "rounds": rounds,
        "warmup": warmup,
        "command": " ".join(["python -m perf.trace_bench", *sys.argv[1:]]),
        "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        "commit": git_state(),
        "isa": isa or "each implementation's own",
        "settle_ms": 1e3 * settle,
        "reference": {
            "tool": "numpy (" + ("the peers' tool_numpy.py" if peers else "perf/peerscene.py") + ")",
            "seconds": ref_s,
            "hits": int((ref["depth"] > 0).sum()),
            "evals": evals_of(ref),
        },
        "devices": {},
        "variants": {},
    }
    runners: dict = {}
    for spec, tag in _device_tags(devices or [None]):
        for name in variants:
            packet, builtins, level, refined = VARIANTS[name]
            key = tag + name
            t0 = time.perf_counter()
            try:
                r = make_renderer(common, packet, builtins, level, spec, refined)
                f = r.render(("depth", "normal", "steps"))
            except (BuildError, DeviceError) as e:
                # A form this device cannot compile (x86 builtins wider than its registers) or refuses (a
                # packet wider than its compiler's registers, hostsched.device.decide): a row with the reason.
                res["variants"][key] = {"packet": packet, "accel_level": level, "skipped": _first_line(e)}
                print(f"{key}: skipped, {_first_line(e)}", file=sys.stderr)
                continue
            img = frame_arrays(f)
            runners[key] = r
            p = r.device.profile
            res["devices"][tag.rstrip("/") or p.impl] = {
                "spec": spec,
                "name": p.name,
                "platform": p.platform,
                "impl": p.impl,
                "native_vector_width_float": p.vector_width,
                "target_isa": list(r.device.info.target_isa),
                "target_cpu": r.device.info.target_cpu,
            }
            res["variants"][key] = {
                "device": f"{p.name} ({p.platform})",
                "packet": packet,
                "builtins": r.features.clsdf_builtins,
                "accel_level": level,
                "refined": refined,
                "build_and_first_s": time.perf_counter() - t0,
                "hits": int((img["depth"] > 0).sum()),
                "evals": evals_of(img),
                "agreement": _agreement(compare, ref, img),
            }
    res["device"] = "; ".join(f"{d['name']} ({d['platform']})" for d in res["devices"].values())
    drjit = None
    if peers is None:
        res["drjit_unavailable"] = f"no peers' folder ({peerscene.HOW})"
        print(f"Dr.Jit row not run: no peers' folder; give {peerscene.HOW}", file=sys.stderr)
    else:
        try:
            drjit = DrJit(peers_python, peers, isa)
            with tempfile.TemporaryDirectory() as tmp:
                img = drjit.images(Path(tmp) / "drjit_A.npz")
            res["variants"]["drjit"] = {
                "version": drjit.info.get("version", ""),
                "first_s": drjit.info.get("first_s"),
                "target": drjit.info.get("target", "the CPU's own"),
                "hits": int((img["depth"] > 0).sum()),
                "evals": evals_of(img),
                "agreement": _agreement(compare, ref, img),
            }
        except (OSError, RuntimeError, ValueError) as e:
            res["drjit_unavailable"] = f"{type(e).__name__}: {e}"
            print(f"Dr.Jit unavailable: {e}", file=sys.stderr)
            drjit = None

    names = [n for n in res["variants"] if n in runners or n == "drjit"]
    times: dict[str, list[float]] = {n: [] for n in names}
    walls: dict[str, list[float]] = {n: [] for n in names}
    # Not "normal": decoding it is host work (render.oct_decode), not tracing; the kernel writes it anyway.
    aovs = ("depth", "steps")
    for rnd in range(warmup + rounds):
        for name in round_order(names, rnd):  # no variant always follows the same one (Dr.Jit's pool spins)
            if name == "drjit":
                s = drjit.frame()
                if settle > 0:
                    time.sleep(settle)
                ms, wall = 1e3 * s, 1e3 * s
            else:
                t0 = time.perf_counter()
                f = runners[name].render(aovs)
                wall = 1e3 * (time.perf_counter() - t0)
                ms = float(sum(f.timings.get(k, 0.0) for k in TRACE_STAGES))
            if rnd >= warmup:
                times[name].append(ms)
                walls[name].append(wall)
    if drjit is not None:
        drjit.close()

    npix = common.W * common.H
    for name in names:
        v = res["variants"][name]
        ts = np.asarray(times[name])
        med = float(np.median(ts))
        v.update(
            ms=med,
            ms_min=float(ts.min()),
            ms_max=float(ts.max()),
            ms_iqr=[float(np.percentile(ts, 25)), float(np.percentile(ts, 75))],
            wall_ms=float(np.median(walls[name])),
            mrays_per_s=npix / med / 1e3,
            sdf_evals_per_s=v["evals"] / med * 1e3,
            times_ms=[float(x) for x in ts],
        )
        if "drjit" in times:
            ratios = ts / np.asarray(times["drjit"])
            v["ratio_to_drjit"] = float(np.median(ratios))
            v["ratio_iqr"] = [float(np.percentile(ratios, 25)), float(np.percentile(ratios, 75))]
    return res


def table(res: dict) -> str:
    lines = [
        f"scene A {res['width']}x{res['height']}, {res.get('device')}, {res['rounds']} interleaved rounds",
        "| variant | ms median [IQR] | wall ms | Mrays/s | M evals/s | x Dr.Jit [IQR] | hit agree "
        "| pixels agree | normals agree | steps vs ref |",
        "|" + "---|" * 10,
    ]
    for name, v in res["variants"].items():
        if "skipped" in v:
            lines.append(f"| {name} | skipped: {v['skipped']} |" + " |" * 8)
            continue
        a = v["agreement"]
        ratio = "-"
        if "ratio_to_drjit" in v:
            ratio = f"{v['ratio_to_drjit']:.2f} [{v['ratio_iqr'][0]:.2f}-{v['ratio_iqr'][1]:.2f}]"
        lines.append(
            f"| {name} | {v['ms']:.1f} [{v['ms_iqr'][0]:.1f}-{v['ms_iqr'][1]:.1f}] | {v['wall_ms']:.1f} "
            f"| {v['mrays_per_s']:.2f} | {v['sdf_evals_per_s'] / 1e6:.0f} | {ratio} "
            f"| {100 * a['hit_agree']:.3f}% | {100 * a['pix_agree']:.3f}% "
            f"| {100 * a.get('nrm_agree', 0):.3f}% | {a.get('steps_rel', 0):.4f} |"
        )
    if "drjit_unavailable" in res:
        lines.append(f"Dr.Jit not run: {res['drjit_unavailable']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m perf.trace_bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--quick", action="store_true", help="5 timed rounds, 1 warm-up (default 21, 3)")
    ap.add_argument("--rounds", type=int, default=None, help="timed rounds (overrides --quick)")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON, help=f"output (default {DEFAULT_JSON})")
    ap.add_argument(
        "--device",
        action="append",
        default=None,
        metavar="SPEC",
        help="device(s) to run every variant on, e.g. --device pocl --device intel (default: automatic)",
    )
    ap.add_argument("--variants", default=None, help=f"comma-separated subset of {','.join(VARIANTS)}")
    ap.add_argument(
        "--peers",
        type=Path,
        default=None,
        help="the peer benchmark's folder, for the Dr.Jit row (default: $CLSDF_PEERS; none: no Dr.Jit row)",
    )
    ap.add_argument(
        "--peers-python",
        type=Path,
        default=DEFAULT_PEERS_PY,
        help="Python of the peers' venv, with drjit (default /tmp/peers-venv/bin/python)",
    )
    ap.add_argument(
        "--isa",
        choices=sorted(DRJIT_TARGETS),
        default="",
        help="run Intel's runtime and Dr.Jit on this ISA's code (default: each its CPU's own)",
    )
    ap.add_argument(
        "--settle",
        type=float,
        default=None,
        metavar="MS",
        help="sleep this long after each Dr.Jit frame, until its spinning pool is idle (default 25)",
    )
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        worker(a.peers, a.isa)
        return 0
    if a.isa:
        # Read by Intel's runtime when it loads, which is below: set before any device is listed.
        from hostsched.device import INTEL_ARCH_VAR

        os.environ[INTEL_ARCH_VAR] = {"avx2": "core-avx2"}[a.isa]
    from hostsched.device import DeviceError, shared_device
    from perf import write_json  # not at the top: the worker runs in the peers' venv, without perf
    from perf.peerscene import PeersError, peers_dir

    rounds = a.rounds if a.rounds is not None else (5 if a.quick else 21)
    warmup = 1 if a.quick else 3
    if rounds < 1:
        print(f"perf.trace_bench: --rounds: {rounds}; expected at least 1", file=sys.stderr)
        return 2
    variants = tuple(VARIANTS)
    if a.variants:
        variants = tuple(v.strip() for v in a.variants.split(",") if v.strip())
        bad = [v for v in variants if v not in VARIANTS]
        if bad or not variants:
            print(
                f"perf.trace_bench: --variants: unknown '{bad[0] if bad else ''}'; expected some of "
                f"{', '.join(VARIANTS)}",
                file=sys.stderr,
            )
            return 2
    devices = [d.strip() for spec in a.device for d in spec.split(",") if d.strip()] if a.device else [None]
    try:
        peers = peers_dir(a.peers)
        for d in devices:
            shared_device(d)  # a spec that matches nothing: one line before any work
    except (PeersError, DeviceError) as e:
        print(f"perf.trace_bench: {e}", file=sys.stderr)
        return 2
    if a.settle is not None and not 0.0 <= a.settle <= 10_000.0:
        print(f"perf.trace_bench: --settle: {a.settle}; expected 0 to 10000 ms", file=sys.stderr)
        return 2
    settle = None if a.settle is None else a.settle / 1e3
    res = run(rounds, warmup, peers, a.peers_python, devices, variants, a.isa, settle)
    write_json(a.json, res)
    print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
