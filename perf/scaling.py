"""Object-count scaling (issue 6): fullscreen vs culled vs per-box dispatch vs hybrid, instanced and unique.

    python -m perf.scaling [--quick] [--json PATH] [--frames N] [--size WxH] [--objects 20,100]
                           [--unique-objects 20,60] [--modes culled,perbox]

Renders ``clsdf.scenegen.family(n, unique=...)`` (the room's hall, floor and pillars with n mesh objects on a
grid, kinds cycling dragon, teapot, man, mannequin) at each mode, full frame with every effect at the default
settings (half fields, shadow and AO at their divisors), interleaved mode by mode in each round after a
warm-up frame per renderer. Modes are the trace path (``accel.level``): ``fullscreen`` (deferred: every
object at every step), ``culled`` (8x8 tile lists), ``perbox`` (one launch over the (object, tile) work
list), ``perbox_object`` (one launch per object; not run unless asked), ``hybrid`` (per box with the world
field, where the renderer has it). Two sweeps in one run: instanced (``unique`` false: four fields, one per
kind, n transforms) and unique (one field per object: the generator's resolution 48 + i // 4 makes every
(kind, resolution) pair distinct). ``fullscreen`` is skipped above ``FULLSCREEN_MAX`` objects: it takes
seconds per frame there.

Each frame's OpenCL event times give two figures: ``ms``, the sphere tracing (``TRACE_STAGES``: tile_cull,
trace, trace_box, world_update; the environment pass, seed, boxes and resolve of per box) and ``frame_ms``,
every stage but readback; both are medians over the rounds.

``--quick``: instanced N = 20, 100, 500 and unique N = 20, 60 at 160x90, 2 rounds (about a minute once the
unique fields are in the field cache; baking them first takes longer). Otherwise instanced N = 20, 40, 60,
80, 100, 200, 500, 1000 and unique N = 20, 60, 120, 255 at 320x180, 3 rounds.

JSON (default ``perf/results/scaling.json``): the device, the size, rows ``{mode, objects, unique, ms,
frame_ms, stages}``, and ``crossings``: for each sweep, pass (``ms``, ``frame_ms``) and pair of modes, the N
from which the second stays faster than the first (interpolated linearly between the two rows around the
last sign change; the first N if it wins at every N; null if it loses at the largest N); a PNG beside it
where matplotlib is installed. ``--plot-only`` recomputes the crossings of an existing JSON, redraws the PNG
and reprints the tables.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from perf import round_order

MODES = {
    "fullscreen": {"accel.level": "deferred"},
    "culled": {"accel.level": "culled"},
    "perbox": {"accel.level": "perbox", "trace_box.dispatch": "list"},
    "perbox_object": {"accel.level": "perbox", "trace_box.dispatch": "object"},
    "hybrid": {"accel.level": "hybrid"},
}
DEFAULT_MODES = ("fullscreen", "culled", "perbox", "hybrid")
TRACE_STAGES = ("world_update", "tile_cull", "trace", "trace_box")
FULLSCREEN_MAX = 100  # deferred above this takes seconds a frame at 320x180 on PoCL
PAIRS = (("fullscreen", "perbox"), ("culled", "perbox"), ("culled", "hybrid"), ("perbox", "hybrid"))


def _ms(timings: dict) -> tuple[float, float]:
    """(sphere-tracing ms, frame ms) of one frame's stage timings, readback left out."""
    trace = sum(v for k, v in timings.items() if k in TRACE_STAGES)
    return float(trace), float(sum(v for k, v in timings.items() if k != "readback"))


def crossing(rows: list[dict], a: str, b: str, key: str = "ms") -> float | None:
    """The object count from which mode ``b`` stays faster than mode ``a`` on ``key``, or None.

    Interpolated linearly between the two rows around the last sign change (a noisy win at small N that is
    lost again later does not count); the first N if ``b`` wins at every N; None if ``b`` loses at the
    largest N. Only the N that both modes ran count; ``rows`` is one sweep (instanced or unique)."""
    ms = {(r["mode"], r["objects"]): r[key] for r in rows}
    ns = sorted({r["objects"] for r in rows if (a, r["objects"]) in ms and (b, r["objects"]) in ms})
    diff = [ms[(b, n)] - ms[(a, n)] for n in ns]
    if not diff or diff[-1] > 0:
        return None
    i = len(diff) - 1
    while i > 0 and diff[i - 1] <= 0:
        i -= 1
    if i == 0:
        return float(ns[0])
    return float(ns[i - 1] + (ns[i] - ns[i - 1]) * diff[i - 1] / (diff[i - 1] - diff[i]))


def crossings(rows: list[dict], modes: tuple[str, ...]) -> dict:
    """``{"instanced"|"unique": {"ms"|"frame_ms": {"a<b": N or None}}}`` for the PAIRS both in ``modes``."""
    out: dict = {}
    for name, uniq in (("instanced", False), ("unique", True)):
        sweep = [r for r in rows if r["unique"] == uniq]
        if not sweep:
            continue
        out[name] = {
            key: {f"{a}<{b}": crossing(sweep, a, b, key) for a, b in PAIRS if a in modes and b in modes}
            for key in ("ms", "frame_ms")
        }
    return out


def sweep(dev, ns: tuple[int, ...], unique: bool, size: tuple[int, int], frames: int, modes) -> list[dict]:
    """Rows of one sweep: every mode at each N, interleaved within each round."""
    from clsdf import scenegen
    from clsdf.render import Renderer
    from clsdf.settings import Settings

    rows = []
    for n in ns:
        t0 = time.perf_counter()
        sc = scenegen.family(n, unique=unique, width=size[0], height=size[1])
        run_modes = [m for m in modes if m != "fullscreen" or n <= FULLSCREEN_MAX]
        rs = {m: Renderer(sc, device=dev, settings=Settings.build(overrides=MODES[m])) for m in run_modes}
        for r in rs.values():
            r.render(("color",))  # warm-up: first-use allocations, the world field's first build
        t1 = time.perf_counter()
        times: dict[str, list[tuple[float, float]]] = {m: [] for m in rs}
        stages: dict[str, dict[str, list[float]]] = {m: {} for m in rs}
        for k in range(frames):
            for m, r in round_order(rs.items(), k):
                f = r.render(("color",))
                times[m].append(_ms(f.timings))
                for k, v in f.timings.items():
                    stages[m].setdefault(k, []).append(float(v))
        print(
            f"{'unique' if unique else 'instanced':9s} N={n:4d} set-up and warm-up {t1 - t0:.1f} s, "
            f"{frames} rounds {time.perf_counter() - t1:.1f} s",
            flush=True,
        )
        for m in rs:
            t = np.array(times[m])
            rows.append(
                {
                    "mode": m,
                    "objects": n,
                    "unique": bool(unique),
                    "ms": float(np.median(t[:, 0])),
                    "frame_ms": float(np.median(t[:, 1])),
                    "stages": {k: float(np.median(v)) for k, v in stages[m].items() if k != "readback"},
                }
            )
            print(
                f"{'unique' if unique else 'instanced':9s} N={n:4d} {m:14s} trace {rows[-1]['ms']:9.2f} ms"
                f"  frame {rows[-1]['frame_ms']:9.2f} ms",
                flush=True,
            )
        del rs
        gc.collect()  # release the renderers' buffers before the next N's
    return rows


def run(
    ns: tuple[int, ...],
    unique_ns: tuple[int, ...],
    width: int,
    height: int,
    frames: int,
    modes: tuple[str, ...] = DEFAULT_MODES,
) -> dict:
    """Both sweeps in one process; the JSON document (module docstring)."""
    from hostsched.device import shared_device

    dev = shared_device()
    rows = sweep(dev, ns, False, (width, height), frames, modes)
    rows += sweep(dev, unique_ns, True, (width, height), frames, modes)
    p = dev.profile
    return {
        "device": f"{p.name} ({p.platform})",
        "width": width,
        "height": height,
        "frames": frames,
        "fullscreen_max": FULLSCREEN_MAX,
        "trace_stages": list(TRACE_STAGES),
        "rows": rows,
        "crossings": crossings(rows, modes),
    }


def markdown(result: dict) -> str:
    """One table per sweep: a row per N, trace ms / frame ms per mode."""
    modes = list(dict.fromkeys(r["mode"] for r in result["rows"]))
    lines = []
    for name, uniq in (("instanced", False), ("unique", True)):
        sweep_rows = {(r["mode"], r["objects"]): r for r in result["rows"] if r["unique"] == uniq}
        if not sweep_rows:
            continue
        lines += [
            f"{name}: ms, sphere tracing / full frame",
            "| N | " + " | ".join(modes) + " |",
            "| --- " * (len(modes) + 1) + "|",
        ]
        for n in sorted({n for _, n in sweep_rows}):
            cells = [
                f"{sweep_rows[(m, n)]['ms']:.1f} / {sweep_rows[(m, n)]['frame_ms']:.1f}"
                if (m, n) in sweep_rows
                else "–"
                for m in modes
            ]
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _plot(result: dict, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, axs = plt.subplots(2, 2, figsize=(10, 7), squeeze=False)
    for j, (name, uniq) in enumerate((("instanced", False), ("unique", True))):
        for i, (key, what) in enumerate((("ms", "sphere tracing"), ("frame_ms", "full frame"))):
            ax = axs[i][j]
            for m in MODES:
                pts = sorted(
                    (r["objects"], r[key]) for r in result["rows"] if r["mode"] == m and r["unique"] == uniq
                )
                if pts:
                    ax.plot(*zip(*pts, strict=True), marker="o", label=m)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ns = sorted({r["objects"] for r in result["rows"] if r["unique"] == uniq})
            ax.set_xticks(ns, [str(n) for n in ns])  # the N run, not log decades
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel(f"objects ({name})")
            ax.set_ylabel(f"ms, {what}")
            ax.legend(fontsize=7)
    fig.suptitle(f"{result['device']}, {result['width']}x{result['height']}, {result['frames']} rounds")
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    plt.close(fig)


def _ints(ap: argparse.ArgumentParser, flag: str, text: str) -> tuple[int, ...]:
    try:
        ns = tuple(int(v) for v in text.split(",") if v)
    except ValueError:
        ap.error(f"{flag} {text}: expected comma-separated object counts, e.g. 20,60")
    if any(n < 1 for n in ns):
        ap.error(f"{flag} {text}: expected counts of at least 1")
    return ns


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.scaling", description=__doc__.split("\n")[0])
    ap.add_argument(
        "--quick", action="store_true", help="N = 20, 100, 500 and unique 20, 60 at 160x90, 2 rounds"
    )
    ap.add_argument("--json", default="perf/results/scaling.json", help="output JSON (a PNG beside it)")
    ap.add_argument("--frames", type=int, help="timed rounds (default 2 quick, 3 otherwise)")
    ap.add_argument("--size", help="WxH (default 160x90 quick, 320x180 otherwise)")
    ap.add_argument("--objects", help="instanced sweep's N, comma-separated (empty: none)")
    ap.add_argument("--unique-objects", help="unique sweep's N, comma-separated (at most 255; empty: none)")
    ap.add_argument(
        "--modes", help=f"comma-separated subset of {', '.join(MODES)} (default: {','.join(DEFAULT_MODES)})"
    )
    ap.add_argument("--plot-only", action="store_true", help="redo crossings, plot and tables of --json")
    a = ap.parse_args(argv)
    out = Path(a.json)
    if a.plot_only:
        try:
            result = json.loads(out.read_text())
        except (OSError, ValueError) as e:
            ap.error(f"--plot-only: cannot read {out}: {e}")
        modes = tuple(dict.fromkeys(r["mode"] for r in result["rows"]))
        result["crossings"] = crossings(result["rows"], modes)
        _write(result, out)
        _report(result, out)
        return 0
    if a.quick:
        ns, uns, (w, h), frames = (20, 100, 500), (20, 60), (160, 90), 2
    else:
        ns, uns, (w, h), frames = (20, 40, 60, 80, 100, 200, 500, 1000), (20, 60, 120, 255), (320, 180), 3
    if a.objects is not None:
        ns = _ints(ap, "--objects", a.objects)
    if a.unique_objects is not None:
        uns = _ints(ap, "--unique-objects", a.unique_objects)
    if a.size:
        try:
            w, h = (int(v) for v in a.size.lower().split("x"))
        except ValueError:
            ap.error(f"--size {a.size}: expected WxH, e.g. 320x180")
    from clsdf import accel

    known = tuple(m for m in MODES if MODES[m]["accel.level"] in accel.LEVELS)
    modes = tuple(a.modes.split(",")) if a.modes else tuple(m for m in DEFAULT_MODES if m in known)
    bad = [m for m in modes if m not in known]
    if bad:
        ap.error(f"--modes {bad[0]}: unknown mode; expected one of: {', '.join(known)}")
    result = run(ns, uns, w, h, a.frames or frames, modes)
    _write(result, out)
    _report(result, out)
    return 0


def _write(result: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)


def _report(result: dict, out: Path) -> None:
    """The PNG beside ``out``, the tables and the crossings on stdout."""
    _plot(result, out.with_suffix(".png"))
    print(markdown(result))
    for sweep_name, by_key in result["crossings"].items():
        for key, pairs in by_key.items():
            print(f"{sweep_name} {key}: " + ", ".join(f"{p} from N = {v}" for p, v in pairs.items()))
    print(f"wrote {out}")


if __name__ == "__main__":
    sys.exit(main())
