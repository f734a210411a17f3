"""The optimization ladder (issue 5): ms per frame at each acceleration level against the number of objects.

    python -m perf.ladder [--quick] [--json PATH] [--frames N] [--objects 5,20] [--levels naive,tight]
                          [--size WxH] [--stages-n N] [--device SPEC ...] [--plot-only]

Renders ``clsdf.scenegen.family(n)`` (the room with n mesh objects) at each level of ``accel.level`` on the
talk's chart (naive, deferred, culled, undersampled, world, tight), and the per-box levels outside the chart
where the renderer has them (``perbox``: deferred's full-resolution effects and float32 fields with the trace
as per-box dispatch; ``hybrid``: per-box with the world field and tight's settings), full frame with every
effect the scene has, interleaved level by level in each round so that all levels see the same machine state. As in the talk,
the levels below ``undersampled`` run shadows and AO at full resolution (divisor 1), and the levels below
``tight`` use float32 mesh fields; ``tight`` is ``world`` with half fields (octahedral normals and 8-bit
factors and IDs are the only storage the renderer has, at every level), so tight against world is the
half-field measurement. ``naive`` and ``deferred`` sample every mesh field at every step, as the talk's
shader; from ``culled`` up mesh unions skip the fields whose box bound cannot beat the running minimum
(``accel.bound_skip``), and the row ``naive_skip`` (naive with that skip) shows that acceleration alone. Reports the median over the rounds of the frame's device time (sum of the OpenCL
event times of its stages, readback excluded), after a warm-up frame per renderer, and the per-stage medians.
``--quick``: N = 5, 20 at 160x90, 2 rounds (about a minute); otherwise N = 5, 10, 15, 20, 40, 60, 100 at
640x360 (``--objects`` and ``--levels`` take subsets, ``--size`` another image size). ``--device`` (repeatable,
or comma-separated; default: the renderer's own choice) runs every level on each device named, in the same
interleaved rounds, as rows ``IMPL/level`` (``pocl/tight``, ``intel/tight``); a level that a device cannot
build is a row with ``skipped`` (the build error's first line) and no times.

``samples_per_pixel`` counts the primary trace's field samples only (marching steps plus normal samples,
times the mesh objects evaluated: all of them, or the tile's list when culled); the effects' samples are not
counted yet. With the world field a step in empty space is one world-field read, but the steps AOV does not
say which steps those were, so the world levels' count is an upper bound (``samples_upper_bound``); so is the
per-box levels', whose steps AOV sums every box's steps (one object each) and the environment pass's.
JSON (default ``perf/results/ladder.json``): the device name and rows ``{level, objects, ms, samples_per_pixel,
samples_upper_bound, stages}``. Where matplotlib is installed, two PNGs beside it: ms against N per level
(``<stem>.png``) and, at one N (``--stages-n``, default 20 or else the largest N run), one bar per level
stacked by stage (``<stem>_stages.png``, readback left out as in ``ms``); the same per-stage figures are
printed as a Markdown table. ``--plot-only`` redraws both and reprints the table from an existing JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from perf import round_order

CHART = ("naive", "deferred", "culled", "undersampled", "world", "tight")  # the talk's chart
# Rows outside the chart that are a level with other settings: naive with the mesh-union bound skip
# (accel.bound_skip, on from culled up), to show what that one acceleration does on its own.
VARIANTS = {"naive_skip": {"accel.level": "naive", "accel.bound_skip": "on"}}
LEVELS = CHART + ("perbox", "hybrid", "naive_skip")  # the default runs those of these the renderer has
# shadow and AO at divisor 1, as the talk's first rows
FULL_RES_EFFECTS = ("naive", "deferred", "culled", "perbox", "naive_skip")
FLOAT_FIELDS = ("naive", "deferred", "culled", "undersampled", "world", "perbox", "naive_skip")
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


def run(
    ns: tuple[int, ...],
    width: int,
    height: int,
    frames: int,
    levels: tuple[str, ...] = LEVELS,
    devices: list[str | None] | None = None,
) -> dict:
    from clsdf import scenegen
    from clsdf.reference import scene_with_fields
    from clsdf.render import Renderer
    from clsdf.settings import Settings
    from hostsched.program import BuildError
    from perf.trace_bench import _device_tags, _first_line, git_state

    tags = _device_tags(devices or [None])
    rows = []
    seen: dict[str, dict] = {}
    for n in ns:
        sc = scenegen.family(n, width=width, height=height)
        sc_float = scene_with_fields(sc, precision="float")
        rs = {}
        for spec, tag in tags:
            for lvl in levels:
                over: dict[str, object] = dict(VARIANTS.get(lvl, {"accel.level": lvl}))
                if lvl in FULL_RES_EFFECTS:
                    over.update({"shadow.divisor": 1, "ao.divisor": 1})
                s = Settings.build(overrides=over)
                try:
                    r = Renderer(sc_float if lvl in FLOAT_FIELDS else sc, device=spec, settings=s)
                    r.render(("color",))  # warm-up: builds, first-use allocations
                except BuildError as e:
                    rows.append({"level": tag + lvl, "objects": n, "skipped": _first_line(e)})
                    print(f"N={n:3d} {tag + lvl:9s} skipped: {_first_line(e)}", flush=True)
                    continue
                rs[tag + lvl] = r
                p = r.device.profile
                seen[tag.rstrip("/") or p.impl] = {"spec": spec, "name": p.name, "platform": p.platform}
        ms: dict[str, list[float]] = {k: [] for k in rs}
        stages: dict[str, dict[str, list[float]]] = {k: {} for k in rs}
        for k in range(frames):
            for key, r in round_order(rs.items(), k):
                f = r.render(("color",))
                ms[key].append(_frame_ms(f))
                for k, v in f.timings.items():
                    stages[key].setdefault(k, []).append(v)
        for key, r in rs.items():
            g = r.render(("steps", "depth"))
            hit = g.aovs["depth"] >= 0
            samples = g.aovs["steps"] + N_NORMAL * hit
            if r.perbox is None:  # per box, the steps AOV already counts every box's steps (one object each)
                samples = samples * _mesh_objects_per_pixel(r)
            rows.append(
                {
                    "level": key,
                    "objects": n,
                    "ms": float(np.median(ms[key])),
                    "samples_per_pixel": float(samples.mean()),
                    # per box, the steps AOV holds the environment pass's (analytic) steps too; with the
                    # bound skip, the skipped instances are counted but not sampled
                    "samples_upper_bound": bool(
                        r.world is not None or r.perbox is not None or r.features.bound_skip
                    ),
                    "stages": {k: float(np.median(v)) for k, v in stages[key].items()},
                }
            )
            print(
                f"N={n:3d} {key:9s} {rows[-1]['ms']:9.1f} ms {rows[-1]['samples_per_pixel']:8.1f} samples/px",
                flush=True,
            )
    return {
        "device": "; ".join(f"{d['name']} ({d['platform']})" for d in seen.values()),
        "devices": seen,
        "width": width,
        "height": height,
        "frames": frames,
        "command": " ".join(["python -m perf.ladder", *sys.argv[1:]]),
        "commit": git_state(),
        "rows": rows,
    }


def timed(result: dict) -> list[dict]:
    """The rows that ran (not those skipped because their device could not build them)."""
    return [r for r in result["rows"] if "skipped" not in r]


def speedups(result: dict) -> list[str]:
    """naive ms / level ms at each N, and each level's growth from its smallest N (ms ratio against N ratio:
    1 is linear), one line per level."""
    ms = {(r["level"], r["objects"]): r["ms"] for r in timed(result)}
    ns = sorted({n for _, n in ms})
    lines = []
    for lvl in dict.fromkeys(r["level"] for r in timed(result)):
        naive = lvl.rpartition("/")[0] + ("/" if "/" in lvl else "") + "naive"  # the same device's naive
        have = [n for n in ns if (lvl, n) in ms]
        x = [f"N={n}: {ms[(naive, n)] / ms[(lvl, n)]:.1f}x" for n in have if (naive, n) in ms]
        n0 = have[0]
        g = [f"{ms[(lvl, n)] / ms[(lvl, n0)]:.2f}/{n / n0:.0f}" for n in have[1:]]
        grow = f"; ms/ms(N={n0}) against N/{n0}: {' '.join(g)}" if g else ""
        lines.append(f"{lvl:12s} vs naive {' '.join(x) or '-'}{grow}")
    return lines


def _plot(result: dict, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for lvl in dict.fromkeys(r["level"] for r in timed(result)):
        pts = [(r["objects"], r["ms"]) for r in timed(result) if r["level"] == lvl]
        dash = lvl.rpartition("/")[2] not in CHART
        ax.plot(*zip(*pts, strict=True), marker="o", label=lvl, linestyle="--" if dash else "-")
    ax.set_xlabel("objects")
    ax.set_ylabel("ms per frame")
    ax.set_yscale("log")
    ax.set_title(f"{result['device']}, {result['width']}x{result['height']}")
    ax.legend()
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


STAGE_ORDER = (  # frame order (DESIGN.md section 2), so that the stacks read bottom-up as the frame runs
    "naive",
    "world_update",
    "tile_cull",
    "trace",
    "trace_box",
    "light_cull",
    "shadow",
    "ao",
    "thickness",
    "upsample",
    "shade",
    "velocity",
    "taa",
    "motion_blur",
)


def stage_table(result: dict, n: int) -> tuple[list[str], list[str], list[list[float]]]:
    """Per-stage median ms at N = n: (levels, stages, ms) with ``ms[i][j]`` level i, stage j (0 where the
    level has no such stage); stages in frame order, readback left out, as in the rows' ``ms``."""
    rows = [r for r in timed(result) if r["objects"] == n]
    levels = [r["level"] for r in rows]
    seen = {k for r in rows for k in r["stages"] if k != "readback"}
    stages = [s for s in STAGE_ORDER if s in seen] + sorted(seen - set(STAGE_ORDER))
    return levels, stages, [[float(r["stages"].get(s, 0.0)) for s in stages] for r in rows]


def stages_n(result: dict, wanted: int | None) -> int:
    """The N of the stacked plot: ``wanted`` if run, else 20 if run, else the largest N run."""
    ns = sorted({r["objects"] for r in result["rows"]})
    if wanted is not None:
        if wanted not in ns:
            raise ValueError(
                f"--stages-n {wanted}: not in the JSON's N; expected one of: {', '.join(map(str, ns))}"
            )
        return wanted
    return 20 if 20 in ns else ns[-1]


def markdown_stages(result: dict, n: int) -> str:
    """The stage table at N = n as Markdown: one row per level, one column per stage, then the sum of the
    stage medians (the bar's height) and the row's ``ms`` (the median of the frames' sums)."""
    levels, stages, ms = stage_table(result, n)
    frame = {r["level"]: r["ms"] for r in timed(result) if r["objects"] == n}
    head = "| level | " + " | ".join(stages) + " | sum | frame ms |"
    lines = [head, "| --- " * (len(stages) + 3) + "|"]
    for lvl, vals in zip(levels, ms, strict=True):
        cells = " | ".join(("–" if not v else f"{v:.2f}" if v < 1 else f"{v:.1f}") for v in vals)
        lines.append(f"| {lvl} | {cells} | {sum(vals):.1f} | {frame[lvl]:.1f} |")
    return "\n".join(lines)


def _plot_stages(result: dict, n: int, path: Path) -> bool:
    """One bar per level at N = n, stacked by stage; False where matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    levels, stages, ms = stage_table(result, n)
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    x = np.arange(len(levels))
    bottom = np.zeros(len(levels))
    cmap = plt.get_cmap("tab20")
    for j, st in enumerate(stages):
        v = np.array([row[j] for row in ms])
        ax.bar(x, v, bottom=bottom, label=st, color=cmap(j % 20), width=0.7)
        bottom += v
    for i, tot in enumerate(bottom):
        ax.text(i, tot, f"{tot:.0f}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, levels)
    ax.set_ylim(0, 1.08 * max(float(bottom.max()), 1e-9))  # room for the totals above the bars
    ax.set_ylabel("ms per frame (median per stage)")
    ax.set_title(
        f"N = {n}, {result['width']}x{result['height']}, {result['frames']} rounds\n{result['device']}"
    )
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return True


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.ladder", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 5, 20 at 160x90, 2 rounds")
    ap.add_argument(
        "--json", default="perf/results/ladder.json", help="output JSON (a PNG is written beside it)"
    )
    ap.add_argument("--frames", type=int, help="timed rounds (default 3 quick, 7 otherwise)")
    ap.add_argument("--objects", help="comma-separated N (default: the sweep's)")
    ap.add_argument(
        "--levels", help=f"comma-separated subset of {', '.join(LEVELS)} (default: all the renderer has)"
    )
    ap.add_argument("--size", help="WxH (default 160x90 quick, 640x360 otherwise)")
    ap.add_argument("--stages-n", type=int, help="N of the per-stage bars (default 20, else the largest N)")
    ap.add_argument(
        "--device",
        action="append",
        default=None,
        metavar="SPEC",
        help="device(s) to run every level on, e.g. --device pocl --device intel (default: automatic)",
    )
    ap.add_argument("--plot-only", action="store_true", help="redraw the plots of an existing --json, no run")
    a = ap.parse_args(argv)
    out = Path(a.json)
    if a.plot_only:
        try:
            result = json.loads(out.read_text())
        except (OSError, ValueError) as e:
            ap.error(f"--plot-only: cannot read {out}: {e}")
        _report(ap, result, out, a.stages_n)
        return 0
    if a.quick:
        ns, w, h, frames = (5, 20), 160, 90, 2
    else:
        ns, w, h, frames = (5, 10, 15, 20, 40, 60, 100), 640, 360, 7
    if a.objects:
        ns = tuple(int(v) for v in a.objects.split(","))
    if a.size:
        try:
            w, h = (int(v) for v in a.size.lower().split("x"))
        except ValueError:
            ap.error(f"--size {a.size}: expected WxH, e.g. 320x180")
        if not (1 <= w <= 16384 and 1 <= h <= 16384):
            ap.error(f"--size {a.size}: expected 1 to 16384 pixels on each side")
    from clsdf import accel

    known = tuple(
        v for v in LEVELS if v in accel.LEVELS or VARIANTS.get(v, {}).get("accel.level") in accel.LEVELS
    )
    levels = tuple(a.levels.split(",")) if a.levels else known
    bad = [v for v in levels if v not in known]
    if bad:
        ap.error(f"--levels {bad[0]}: unknown level; expected one of: {', '.join(known)}")
    if a.stages_n is not None and a.stages_n not in ns:
        ap.error(f"--stages-n {a.stages_n}: not among the N run; expected one of: {', '.join(map(str, ns))}")
    from hostsched.device import DeviceError, shared_device

    devices = [d.strip() for spec in a.device for d in spec.split(",") if d.strip()] if a.device else [None]
    for d in devices:
        try:
            shared_device(d)
        except DeviceError as e:
            ap.error(str(e))
    result = run(ns, w, h, a.frames or frames, levels, devices)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)
    print(f"wrote {out}")
    _report(ap, result, out, a.stages_n)
    return 0


def _report(ap: argparse.ArgumentParser, result: dict, out: Path, wanted: int | None) -> None:
    """Both plots beside ``out`` and the stage table on stdout."""
    try:
        n = stages_n(result, wanted)
    except ValueError as e:
        ap.error(str(e))
    for line in speedups(result):
        print(line)
    print(f"per-stage ms at N = {n}, {result['width']}x{result['height']}, {result['device']}:")
    print(markdown_stages(result, n))
    _plot(result, out.with_suffix(".png"))
    png = out.with_name(out.stem + "_stages.png")
    if _plot_stages(result, n, png):
        print(f"wrote {out.with_suffix('.png')} and {png}")


if __name__ == "__main__":
    sys.exit(main())
