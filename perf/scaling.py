"""Object-count scaling of the primary trace (issue 6): fullscreen vs culled vs per-box dispatch.

    python -m perf.scaling [--quick] [--json PATH] [--frames N] [--unique]

Renders the G-buffer only (depth, normal, ID, steps: sphere tracing, no effects, no shading) of
``clsdf.scenegen.family(n, unique=...)`` (the room's hall, floor and pillars with n mesh objects) at
``accel.level`` deferred (``fullscreen``), ``culled`` (8x8 tile lists) and ``perbox`` (one launch over the
(object, tile) work list: ``perbox``; one launch per object: ``perbox_object``), interleaved mode by mode in
each round. ``ms`` is the median over the rounds of the device time of the frame's passes (OpenCL event
times; tile_cull is counted in ``culled``; the environment pass, seed, boxes and resolve in ``perbox``),
after a warm-up frame per renderer.

``--quick``: N = 20, 60, 100 at 160x90, 3 rounds; otherwise N = 20, 40, 60, 80, 100, 200 at 320x180, 5 rounds.

JSON (default ``perf/scaling.json``): the device, the size, rows ``{mode, objects, unique, ms}``,
``crossing``, the N from which per-box beats fullscreen (interpolated linearly between the two rows around
the sign change; the first N if it wins there already; null if it never does in the range), and
``crossing_culled``, the same against culled; a PNG beside it where matplotlib is installed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

MODES = {
    "fullscreen": {"accel.level": "deferred"},
    "culled": {"accel.level": "culled"},
    "perbox": {"accel.level": "perbox", "trace_box.dispatch": "list"},
    "perbox_object": {"accel.level": "perbox", "trace_box.dispatch": "object"},
}
GBUF = ("depth", "normal", "id", "steps")


def _frame_ms(f) -> float:
    return float(sum(v for k, v in f.timings.items() if k != "readback"))


def crossing(rows: list[dict], a: str = "fullscreen", b: str = "perbox") -> float | None:
    """The object count where mode ``b`` becomes faster than ``a`` (interpolated), or None."""
    ms = {(r["mode"], r["objects"]): r["ms"] for r in rows}
    ns = sorted({r["objects"] for r in rows if (a, r["objects"]) in ms and (b, r["objects"]) in ms})
    diff = [ms[(b, n)] - ms[(a, n)] for n in ns]
    if diff and diff[0] <= 0:
        return float(ns[0])
    for i in range(1, len(ns)):
        if diff[i] <= 0 < diff[i - 1]:
            return float(ns[i - 1] + (ns[i] - ns[i - 1]) * diff[i - 1] / (diff[i - 1] - diff[i]))
    return None


def run(ns: tuple[int, ...], width: int, height: int, frames: int, unique: bool) -> dict:
    from clsdf import scenegen
    from clsdf.render import Renderer
    from clsdf.settings import Settings
    from hostsched.device import shared_device

    dev = shared_device()
    rows = []
    for n in ns:
        sc = scenegen.family(n, unique=unique, width=width, height=height)
        rs = {m: Renderer(sc, device=dev, settings=Settings.build(overrides=o)) for m, o in MODES.items()}
        for r in rs.values():
            r.render(GBUF)  # warm-up: first-use allocations
        ms: dict[str, list[float]] = {m: [] for m in MODES}
        for _ in range(frames):
            for m, r in rs.items():
                ms[m].append(_frame_ms(r.render(GBUF)))
        for m in MODES:
            rows.append({"mode": m, "objects": n, "unique": bool(unique), "ms": float(np.median(ms[m]))})
            print(f"N={n:4d} {m:14s} {rows[-1]['ms']:9.2f} ms", flush=True)
    p = dev.profile
    return {
        "device": f"{p.name} ({p.platform})",
        "width": width,
        "height": height,
        "frames": frames,
        "rows": rows,
        "crossing": crossing(rows),
        "crossing_culled": crossing(rows, "culled"),
    }


def _plot(result: dict, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    for m in MODES:
        pts = [(r["objects"], r["ms"]) for r in result["rows"] if r["mode"] == m]
        ax.plot(*zip(*pts, strict=True), marker="o", label=m)
    ax.set_xlabel("objects")
    ax.set_ylabel("ms, primary trace")
    ax.set_title(f"{result['device']}, {result['width']}x{result['height']}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.scaling", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 20, 60, 100 at 160x90, 3 rounds")
    ap.add_argument("--json", default="perf/scaling.json", help="output JSON (a PNG is written beside it)")
    ap.add_argument("--frames", type=int, help="timed rounds (default 3 quick, 5 otherwise)")
    ap.add_argument("--unique", action="store_true", help="a field per object (default: instances)")
    a = ap.parse_args(argv)
    if a.quick:
        ns, w, h, frames = (20, 60, 100), 160, 90, 3
    else:
        ns, w, h, frames = (20, 40, 60, 80, 100, 200), 320, 180, 5
    result = run(ns, w, h, a.frames or frames, a.unique)
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(out)
    _plot(result, out.with_suffix(".png"))
    print(
        f"per-box faster than fullscreen from N = {result['crossing']}, than culled from N = "
        f"{result['crossing_culled']}"
    )
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
