"""The optimization ladder (issue 5): ms per frame at each acceleration level against the number of objects.

    python -m perf.ladder [--quick] [--json PATH] [--frames N] [--objects 5,20] [--levels naive,tight]

Renders ``clsdf.scenegen.family(n)`` (the room with n mesh objects) at each level of ``accel.level`` on the
talk's chart (naive, deferred, culled, undersampled, world, tight), full frame with every effect the scene
has, interleaved level by level in each round so that all levels see the same machine state. As in the talk,
the levels below ``undersampled`` run shadows and AO at full resolution (divisor 1), and the levels below
``tight`` use float32 mesh fields; ``tight`` is ``world`` with half fields (octahedral normals and 8-bit
factors and IDs are the only storage the renderer has, at every level), so tight against world is the
half-field measurement. Reports the median over the rounds of the frame's device time (sum of the OpenCL
event times of its stages, readback excluded), after a warm-up frame per renderer, and the per-stage medians.
``--quick``: N = 5, 20 at 160x90, 2 rounds (about a minute); otherwise N = 5, 10, 15, 20, 40, 60, 100 at
640x360 (``--objects`` and ``--levels`` take subsets).

``samples_per_pixel`` counts the primary trace's field samples only (marching steps plus normal samples,
times the mesh objects evaluated: all of them, or the tile's list when culled); the effects' samples are not
counted yet. With the world field a step in empty space is one world-field read, but the steps AOV does not
say which steps those were, so the world levels' count is an upper bound (``samples_upper_bound``).
JSON (default ``perf/ladder.json``): the device name and rows ``{level, objects, ms, samples_per_pixel,
samples_upper_bound, stages}``; a PNG beside it where matplotlib is installed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

LEVELS = ("naive", "deferred", "culled", "undersampled", "world", "tight")
FULL_RES_EFFECTS = ("naive", "deferred", "culled")  # shadow and AO at divisor 1, as the talk's first rows
FLOAT_FIELDS = ("naive", "deferred", "culled", "undersampled", "world")
N_NORMAL = 6  # central differences (trace.normal = central, the default)


def _frame_ms(f) -> float:
    return float(sum(v for k, v in f.timings.items() if k != "readback"))


def _mesh_objects_per_pixel(r) -> np.ndarray:
    """(H, W) number of mesh objects the trace evaluates at each pixel."""
    is_mesh = np.array([o.mesh is not None for o in r.scene.objects])
    if r.culling is None:
        return np.full((r.height, r.width), float(is_mesh.sum()))
    import pyopencl as cl

    from hostsched.profile import Profiler
    from hostsched.stages.tile_cull import TILE_OVERFLOW, cull_margin, tiles_of

    st = r.culling.stage
    tw, th = tiles_of(r.width, r.height)
    count = np.zeros(tw * th, np.uint16)
    ids = np.zeros((tw * th, st.tile_max), st.id_dtype)
    ctx, q = r.device.context, r.device.queue
    cb, ib = (
        cl.Buffer(ctx, cl.mem_flags.READ_WRITE, count.nbytes),
        cl.Buffer(ctx, cl.mem_flags.READ_WRITE, ids.nbytes),
    )
    cam, tp = r.camera(), r.trace_params()
    st.enqueue(
        Profiler(enabled=False),
        q,
        cam,
        cull_margin(cam, tp.hit_epsilon, tp.normal_epsilon),
        r.culling.bounds,
        len(r.scene.objects),
        {"tile_count": cb, "tile_ids": ib},
    )
    cl.enqueue_copy(q, count, cb)
    cl.enqueue_copy(q, ids, ib)
    q.finish()
    per_tile = np.array(
        [is_mesh.sum() if c == TILE_OVERFLOW else is_mesh[ids[i, :c]].sum() for i, c in enumerate(count)],
        float,
    ).reshape(th, tw)
    return np.repeat(np.repeat(per_tile, 8, 0), 8, 1)[: r.height, : r.width]


def run(ns: tuple[int, ...], width: int, height: int, frames: int, levels: tuple[str, ...] = LEVELS) -> dict:
    from clsdf import scenegen
    from clsdf.reference import scene_with_fields
    from clsdf.render import Renderer
    from clsdf.settings import Settings
    from hostsched.device import shared_device

    dev = shared_device()
    rows = []
    for n in ns:
        sc = scenegen.family(n, width=width, height=height)
        sc_float = scene_with_fields(sc, precision="float")
        rs = {}
        for lvl in levels:
            over: dict[str, object] = {"accel.level": lvl}
            if lvl in FULL_RES_EFFECTS:
                over.update({"shadow.divisor": 1, "ao.divisor": 1})
            s = Settings.build(overrides=over)
            rs[lvl] = Renderer(sc_float if lvl in FLOAT_FIELDS else sc, device=dev, settings=s)
        for r in rs.values():
            r.render(("color",))  # warm-up: first-use allocations
        ms: dict[str, list[float]] = {lvl: [] for lvl in levels}
        stages: dict[str, dict[str, list[float]]] = {lvl: {} for lvl in levels}
        for _ in range(frames):
            for lvl, r in rs.items():
                f = r.render(("color",))
                ms[lvl].append(_frame_ms(f))
                for k, v in f.timings.items():
                    stages[lvl].setdefault(k, []).append(v)
        for lvl, r in rs.items():
            g = r.render(("steps", "depth"))
            hit = g.aovs["depth"] >= 0
            samples = (g.aovs["steps"] + N_NORMAL * hit) * _mesh_objects_per_pixel(r)
            rows.append(
                {
                    "level": lvl,
                    "objects": n,
                    "ms": float(np.median(ms[lvl])),
                    "samples_per_pixel": float(samples.mean()),
                    "samples_upper_bound": r.world is not None,
                    "stages": {k: float(np.median(v)) for k, v in stages[lvl].items()},
                }
            )
            print(
                f"N={n:3d} {lvl:9s} {rows[-1]['ms']:9.1f} ms {rows[-1]['samples_per_pixel']:8.1f} samples/px",
                flush=True,
            )
    p = dev.profile
    return {
        "device": f"{p.name} ({p.platform})",
        "width": width,
        "height": height,
        "frames": frames,
        "rows": rows,
    }


def _plot(result: dict, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for lvl in LEVELS:
        pts = [(r["objects"], r["ms"]) for r in result["rows"] if r["level"] == lvl]
        if not pts:
            continue
        ax.plot(*zip(*pts, strict=True), marker="o", label=lvl)
    ax.set_xlabel("objects")
    ax.set_ylabel("ms per frame")
    ax.set_yscale("log")
    ax.set_title(f"{result['device']}, {result['width']}x{result['height']}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.ladder", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 5, 20 at 160x90, 2 rounds")
    ap.add_argument("--json", default="perf/ladder.json", help="output JSON (a PNG is written beside it)")
    ap.add_argument("--frames", type=int, help="timed rounds (default 3 quick, 7 otherwise)")
    ap.add_argument("--objects", help="comma-separated N (default: the sweep's)")
    ap.add_argument("--levels", help=f"comma-separated subset of {', '.join(LEVELS)} (default: all)")
    a = ap.parse_args(argv)
    if a.quick:
        ns, w, h, frames = (5, 20), 160, 90, 2
    else:
        ns, w, h, frames = (5, 10, 15, 20, 40, 60, 100), 640, 360, 7
    if a.objects:
        ns = tuple(int(v) for v in a.objects.split(","))
    levels = tuple(a.levels.split(",")) if a.levels else LEVELS
    bad = [v for v in levels if v not in LEVELS]
    if bad:
        ap.error(f"--levels {bad[0]}: unknown level; expected one of: {', '.join(LEVELS)}")
    result = run(ns, w, h, a.frames or frames, levels)
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)
    _plot(result, out.with_suffix(".png"))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
