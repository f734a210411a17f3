"""Analytic instancing (issue 18 part 4): first frame (scene load and builds included, cold PoCL cache) and frame
time of N spheres of 10 distinct shapes at 160x90, with instancing on and off.

``python -m perf.instancing [--counts 10,1000,3000,20000] [--off-max 1000] [--frames 5]`` prints a table and
writes perf/results/instancing.json; ``--ab N --frames 7`` instead builds both renderers of N objects in one process
and prints their interleaved frames' per-stage medians and paired ratios (perf/results/instancing_ab.json). Each point runs in a fresh process with its own empty PoCL cache
(POCL_CACHE_DIR in a temporary folder) and clsdf field cache, so the first frame includes every kernel build.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from clsdf.scene import Scene

RESULTS = Path(__file__).parent / "results"
SHAPES = 10


def instanced_scene(
    n: int,
    shapes: int = SHAPES,
    width: int = 160,
    height: int = 90,
    mixed: bool = False,
    settings: dict | None = None,
) -> Scene:
    """``n`` spheres of ``shapes`` distinct radii on a jittered square grid over a floor plane, seen from above.

    ``mixed``: the shapes cycle through a sphere, a rotated box, a torus and a smooth CSG tree, and the objects
    are rotated and scaled, so every step of an instance record is exercised.
    """
    side = max(1, math.ceil(math.sqrt(n)))
    spacing = 2.2
    objs = [{"shape": {"plane": {"normal": [0, 1, 0], "offset": 0.0}}, "material": "a"}]  # object 0
    for i in range(n):
        s = i % shapes
        r = 0.35 + 0.06 * s
        if mixed:
            kind = s % 4
            if kind == 0:
                shape = {"sphere": {"radius": r}}
            elif kind == 1:
                shape = {"box": {"size": [1.6 * r, r, 1.2 * r]}}
            elif kind == 2:
                shape = {"torus": {"major": r, "minor": 0.3 * r}}
            else:
                shape = {
                    "op": "smooth_union",
                    "k": 0.1,
                    "a": {"sphere": {"radius": 0.7 * r}},
                    "b": {"translate": [0.5 * r, 0.0, 0.0], "shape": {"box": {"size": [r, r, r]}}},
                }
        else:
            shape = {"sphere": {"radius": r}}
        gx, gz = i % side, i // side
        jitter = ((i * 7919) % 97) / 97.0 - 0.5
        o = {
            "shape": shape,
            "material": "a" if i % 2 == 0 else "b",
            "position": [(gx - 0.5 * (side - 1)) * spacing + 0.3 * jitter, r, -gz * spacing + 0.3 * jitter],
        }
        if mixed:
            o["rotation"] = [0.0, (37.0 * i) % 360.0, 10.0 * (i % 3)] if i % 5 else [0.0, 0.0, 0.0]
            o["scale"] = 1.0 if i % 3 == 0 else 0.8 + 0.05 * (i % 7)
        objs.append(o)
    # The camera hovers over the middle of the grid looking 45 degrees down, so the frustum meets the floor
    # within about 20 units: the same hundred-odd objects are in view at every count, and the frame time
    # shows what the other objects cost (lists, culling, host tables), not a denser picture.
    data = {
        "camera": {
            "position": [0.0, 8.0, -0.5 * (side - 1) * spacing + 4.0],
            "target": [0.0, 0.0, -0.5 * (side - 1) * spacing - 4.0],
            "up": [0.0, 1.0, 0.0],
            "fov": 55.0,
            "resolution": [width, height],
        },
        "materials": {"a": {"color": [0.8, 0.5, 0.4]}, "b": {"color": [0.4, 0.6, 0.8]}},
        "lights": [{"position": [4.0, 12.0, -0.5 * (side - 1) * spacing + 2.0], "intensity": 1.5}],
        "objects": objs,
    }
    if settings:
        nested: dict = {}
        for k, v in settings.items():
            head, _, tail = k.partition(".")
            nested.setdefault(head, {})[tail] = v
        data["settings"] = nested
    return Scene.from_dict(data)


def _point(n: int, instancing: int, frames: int, level: str) -> dict:
    """One point in this process (the caller gives it a fresh process and an empty PoCL cache)."""
    from clsdf.render import Renderer
    from clsdf.settings import Settings
    from hostsched.program import CACHE

    settings = Settings.build(overrides={"accel.instancing": instancing, "accel.level": level})
    t0 = time.perf_counter()
    sc = instanced_scene(n)
    t1 = time.perf_counter()
    build = [0.0]
    program = CACHE.program

    def timed_program(*args, **kw):  # the builds' share of the first frame
        a = time.perf_counter()
        try:
            return program(*args, **kw)
        finally:
            build[0] += time.perf_counter() - a

    CACHE.program = timed_program
    r = Renderer(sc, device=os.environ.get("CLSDF_DEVICE", "pocl"), settings=settings)
    r.render(("color",))
    t2 = time.perf_counter()
    CACHE.program = program
    times = []
    for _ in range(frames):
        a = time.perf_counter()
        r.render(("color",))
        times.append(1e3 * (time.perf_counter() - a))
    return {
        "objects": n,
        "instancing": instancing,
        "level": level,
        "functions": r.gen.functions,
        "scene_h_bytes": len(r.generated["scene.h"]),
        "load_s": t1 - t0,
        "first_frame_s": t2 - t1,
        "build_s": build[0],
        "frame_ms_median": statistics.median(times),
        "device": str(r.device),
    }


def _run_fresh(n: int, instancing: int, frames: int, level: str, timeout: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, POCL_CACHE_DIR=str(Path(tmp) / "pocl"), CLSDF_CACHE=str(Path(tmp) / "clsdf"))
        env.setdefault("CLSDF_DEVICE", "pocl")
        cmd = [sys.executable, "-m", "perf.instancing", "--point", f"{n},{instancing},{frames},{level}"]
        try:
            out = subprocess.run(
                cmd,
                env=env,
                capture_output=True,
                text=True,
                timeout=timeout,
                cwd=Path(__file__).parent.parent,
            )
        except subprocess.TimeoutExpired:
            return {"objects": n, "instancing": instancing, "level": level, "timed_out_s": timeout}
        if out.returncode != 0:
            raise RuntimeError(f"point {n} objects, instancing {instancing} failed:\n{out.stderr}")
        rec = json.loads(out.stdout.strip().splitlines()[-1])
        rec["stderr"] = out.stderr.strip()
        return rec


def _ab(n: int, frames: int, level: str) -> dict:
    """Run-time cost of instancing: both renderers of one scene in this process, frames interleaved."""
    from clsdf.render import Renderer
    from clsdf.settings import Settings

    sc = instanced_scene(n)
    dev = os.environ.get("CLSDF_DEVICE", "pocl")
    rs = {}
    for inst in (1, 0):
        st = Settings.build(overrides={"accel.instancing": inst, "accel.level": level})
        rs[inst] = Renderer(sc, device=dev, settings=st, profile=True)
        rs[inst].render(("color",))
    wall: dict[int, list[float]] = {1: [], 0: []}
    stages: dict[int, dict[str, list[float]]] = {1: {}, 0: {}}
    for _ in range(frames):
        for inst, r in rs.items():
            a = time.perf_counter()
            f = r.render(("color",))
            wall[inst].append(1e3 * (time.perf_counter() - a))
            for k, v in f.timings.items():
                stages[inst].setdefault(k, []).append(v)
    med = statistics.median
    out = {
        "objects": n,
        "device": str(rs[1].device),
        "wall_ms": {str(i): med(w) for i, w in wall.items()},
        "wall_ratio": med([a / b for a, b in zip(wall[1], wall[0], strict=True)]),
        "stages_ms": {str(i): {k: med(v) for k, v in s.items()} for i, s in stages.items()},
        "stage_ratio": {
            k: med([a / b for a, b in zip(stages[1][k], stages[0][k], strict=True)]) for k in stages[1]
        },
    }
    print(f"{n} objects, {frames} interleaved frames each, {out['device']}")
    print(
        f"wall ms: on {out['wall_ms']['1']:.1f}, off {out['wall_ms']['0']:.1f}, paired ratio {out['wall_ratio']:.3f}"
    )
    for k, v in out["stage_ratio"].items():
        on, off = out["stages_ms"]["1"][k], out["stages_ms"]["0"][k]
        print(f"  {k}: on {on:.2f} ms, off {off:.2f} ms, paired ratio {v:.3f}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--counts", default="10,1000,3000,20000")
    ap.add_argument("--off-max", type=int, default=1000, help="largest count also run with instancing off")
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--level", default="culled")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per point before it is given up")
    ap.add_argument("--point", help=argparse.SUPPRESS)
    ap.add_argument("--ab", type=int, metavar="N", help="instead: frame cost on against off at N objects")
    a = ap.parse_args(argv)
    if a.ab:
        out = _ab(a.ab, a.frames, a.level)
        out["loadavg"] = os.getloadavg()
        RESULTS.mkdir(parents=True, exist_ok=True)
        (RESULTS / "instancing_ab.json").write_text(json.dumps(out, indent=1))
        print(f"load average {out['loadavg'][0]:.1f}; perf/results/instancing_ab.json")
        return 0
    if a.point:
        n, inst, frames, level = a.point.split(",")
        print(json.dumps(_point(int(n), int(inst), int(frames), level)))
        return 0
    counts = [int(c) for c in a.counts.split(",")]
    rows = []
    print(
        "| objects | instancing | functions | scene.h | load (s) | builds (s) | first frame (s) | frame (ms) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for n in counts:
        for inst in (1, 0) if n <= a.off_max else (1,):
            rec = _run_fresh(n, inst, a.frames, a.level, a.timeout)
            rows.append(rec)
            if "timed_out_s" in rec:
                print(f"| {n} | {'on' if inst else 'off'} | | | | | > {a.timeout:.0f} | |", flush=True)
                continue
            print(
                f"| {n} | {'on' if inst else 'off'} | {rec['functions']} | {rec['scene_h_bytes'] / 1024:.1f} KiB "
                f"| {rec['load_s']:.2f} | {rec['build_s']:.2f} | {rec['load_s'] + rec['first_frame_s']:.2f} "
                f"| {rec['frame_ms_median']:.1f} |",
                flush=True,
            )
    for inst in (1, 0):  # first frame and builds of the largest count against the smallest, same run
        pts = [r for r in rows if r["instancing"] == inst and "first_frame_s" in r]
        lo = next((r for r in pts if r["objects"] == counts[0]), None)
        hi = max(pts, key=lambda r: r["objects"], default=None)
        if lo and hi and hi is not lo:
            print(
                f"instancing {'on' if inst else 'off'}: {hi['objects']} vs {lo['objects']} objects: first frame "
                f"{(hi['load_s'] + hi['first_frame_s']) / (lo['load_s'] + lo['first_frame_s']):.2f}x, "
                f"builds {hi['build_s'] / lo['build_s']:.2f}x"
            )
    RESULTS.mkdir(parents=True, exist_ok=True)
    load = os.getloadavg()
    out = {"rows": rows, "loadavg": load, "cpu_count": os.cpu_count(), "level": a.level}
    (RESULTS / "instancing.json").write_text(json.dumps(out, indent=1))
    print(f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; perf/results/instancing.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
