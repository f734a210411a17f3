"""Hit refinement (issue 15): its cost and its accuracy, same run, interleaved.

    ./run python -m perf.refine [SCENE] [--size 320x180] [--rounds 9] [--refine 0 4] [--packet 0 1]
                                [--preset P ...] [--hit-epsilon E ...] [--mesh-epsilon E ...]
                                [--set key=value ...] [--json PATH] [--no-error]

For each packet form (``trace.packet``: 0 the device's, 1 the GPU form), preset (``--preset``: none by
default, the defaults) and band (``--hit-epsilon``, ``--mesh-epsilon``), ``--instances`` renderers (3 by
default), each of which renders every ``trace.refine`` value: the setting is a kernel argument, so one renderer
switches it between frames. Two renderers' unpaired medians differed by up to 9 % in one run (the room at
640x360 on PoCL, 54.8 against 60.1 ms, 2026-12-25), more than the refinement's cost. That was the host's drift,
not the renderers (with each frame divided by its round's median, four renderers of one setting agreed within
0.7 %: perf/README.md, "Session 21"); pairing each frame with one of the same renderer and round takes the
drift out. Frames are rendered in interleaved rounds (in
an order drawn afresh every round: perf.round_order). Printed: the medians of the trace stage and of the whole
frame, and the median of each frame's ratio to the first refine value's frame of the same renderer and round
(its IQR beside it; per renderer in the JSON), with the depth
error against the exact G-buffer (clsdf/reference.py) in pixel footprints (p50, p99, over pixels where both
hit), the share of pixels whose hit/miss differs, and the mesh hits within a field cell of the exact depth,
over all and split at the exact G-buffer's outlines (clsdf.measure.outline_pixels). The JSON goes to
``perf/results/refine.json``.

The same script measures the shared march step against an older tree: run it with ``PYTHONPATH`` set to the
other tree's root and ``--refine 0`` (a tree without the setting takes ``--refine none``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np

from clsdf.reference import reference_frame
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings
from perf import round_order, write_json

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "perf" / "results"


def _rev() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=REPO
        )
        return out.stdout.strip()
    except OSError:
        return "?"


def mesh_within_cell(r: Renderer, depth: np.ndarray, ref) -> dict[str, float | None]:
    """The share of pixels whose exact hit is a mesh object that hit within one of its field's cells of the
    exact depth (clsdf.measure.mesh_hit_cells): ``mesh_within_cell`` over all of them, ``_inner`` and
    ``_outline`` away from and on the exact G-buffer's outlines (clsdf.measure.mesh_hit_split), and
    ``mesh_outline_share``, the outlines' part of those pixels; None without mesh objects in view."""
    from clsdf.measure import mesh_hit_split

    inner, edge = mesh_hit_split(r, depth, ref)
    n = inner.size + edge.size

    def share(e: np.ndarray) -> float | None:
        return float(np.mean(e <= 1.0)) if e.size else None

    return {
        "mesh_within_cell": share(np.concatenate([inner, edge])) if n else None,
        "mesh_within_cell_inner": share(inner),
        "mesh_within_cell_outline": share(edge),
        "mesh_outline_share": edge.size / n if n else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.refine", description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default=str(REPO / "scenes" / "room.toml"))
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--refine", nargs="+", default=["0", "4"], help="trace.refine values ('none': unset)")
    ap.add_argument("--preset", nargs="+", default=[None], help="presets (default: none, the defaults)")
    ap.add_argument("--packet", nargs="+", type=int, default=[0, 1], help="trace.packet values")
    ap.add_argument(
        "--hit-epsilon", nargs="+", default=["default"], help="trace.hit_epsilon values ('default': unset)"
    )
    ap.add_argument(
        "--mesh-epsilon", nargs="+", default=["default"], help="trace.mesh_epsilon values ('default': unset)"
    )
    ap.add_argument("--set", dest="sets", action="append", default=[], help="more settings, key=value")
    ap.add_argument("--json", default=str(RESULTS / "refine.json"))
    ap.add_argument("--no-error", action="store_true", help="skip the exact G-buffer (timing only)")
    ap.add_argument(
        "--instances",
        type=int,
        default=3,
        help="renderers per group, each rendering every refine value (default 3; see the module's doc)",
    )
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    sc = Scene.load(a.scene)
    # (label, group, settings): the refine values of one group share its renderers (see the module's doc).
    variants: list[tuple[str, str, Settings]] = []
    for pk in a.packet:
        for pr in a.preset:
            for he, me in [(he, me) for he in a.hit_epsilon for me in a.mesh_epsilon]:
                group = (
                    f"packet={pk} "
                    + (f"preset={pr} " if pr else "")
                    + (f"eps={he} " if he != "default" else "")
                    + (f"mesh_eps={me} " if me != "default" else "")
                )
                for rf in a.refine:
                    sets = [f"trace.packet={pk}", *a.sets] + ([] if rf == "none" else [f"trace.refine={rf}"])
                    if he != "default":
                        sets.append(f"trace.hit_epsilon={he}")
                    if me != "default":
                        sets.append(f"trace.mesh_epsilon={me}")
                    st = Settings.build(preset=pr, scene_settings=sc.settings, overrides=sets)
                    variants.append((group + f"refine={rf}", group, st))
    groups = list(dict.fromkeys(g for _, g, _ in variants))
    renderers: dict[str, list[Renderer]] = {}
    for g in groups:
        st = next(st for _, gg, st in variants if gg == g)
        renderers[g] = []
        for _ in range(a.instances):
            r = Renderer(sc, device=None, settings=st, width=w, height=h)
            r.render()  # warm-up: builds, fields, first-frame work
            renderers[g].append(r)
    # One timed frame: the instance's renderer with the variant's settings (trace.refine is a kernel argument).
    jobs = [(name, i, st) for name, g, st in variants for i in range(a.instances)]
    group_of = {name: g for name, g, _ in variants}
    times: dict[tuple[str, int], dict[str, list[float]]] = {
        (n, i): {"trace": [], "frame": []} for n, i, _ in jobs
    }
    for k in range(a.rounds):
        for name, i, st in round_order(jobs, k):
            r = renderers[group_of[name]][i]
            r.settings = st
            f = r.render()
            times[name, i]["trace"].append(sum(v for s, v in f.timings.items() if s.startswith("trace")))
            times[name, i]["frame"].append(sum(f.timings.values()))
    base_of = {g: next(n for n, gg, _ in variants if gg == g) for g in groups}
    ref = None
    if not a.no_error:
        r0 = renderers[groups[0]][0]
        r0.settings = variants[0][2]
        ref = reference_frame(r0)
    rows = []
    for name, g, st in variants:
        b = base_of[g]
        # Paired ratios: each frame against the base variant's frame of the same instance and round.
        ratio = {
            s: [
                [x / y for x, y in zip(times[name, i][s], times[b, i][s], strict=True)]
                for i in range(a.instances)
            ]
            for s in ("trace", "frame")
        }
        med = {s: statistics.median(v for i in range(a.instances) for v in times[name, i][s]) for s in ratio}
        row = {"variant": name, **{f"{s}_ms": m for s, m in med.items()}}
        for s, per in ratio.items():
            q = np.percentile([v for vs in per for v in vs], [25, 50, 75])
            row[f"{s}_ratio"] = float(q[1])
            row[f"{s}_ratio_iqr"] = [float(q[0]), float(q[2])]
            row[f"{s}_ratio_by_instance"] = [statistics.median(vs) for vs in per]
        if ref is not None:
            r = renderers[g][0]
            r.settings = st
            d = r.render(("depth",)).aovs["depth"].astype(np.float64)
            both = (d >= 0) & (ref.depth >= 0)
            e = np.abs(d[both] - ref.depth[both]) / ref.depth[both] / r.camera().footprint
            row["depth_px_p50"] = float(np.median(e))
            row["depth_px_p99"] = float(np.percentile(e, 99))
            row["hit_mismatch"] = float(np.mean((d >= 0) != (ref.depth >= 0)))
            row.update(mesh_within_cell(r, d, ref))
        rows.append(row)
        extra = (
            f"  depth px p50 {row['depth_px_p50']:.3f} p99 {row['depth_px_p99']:.3f}"
            f"  hit/miss differs {100 * row['hit_mismatch']:.2f} %"
            + (
                f"  mesh hits within a cell {100 * row['mesh_within_cell']:.2f} %"
                f" (away from outlines {100 * (row['mesh_within_cell_inner'] or 0):.2f} %,"
                f" at outlines {100 * (row['mesh_within_cell_outline'] or 0):.2f} %,"
                f" which are {100 * row['mesh_outline_share']:.1f} % of them)"
                if row["mesh_within_cell"] is not None
                else ""
            )
            if ref is not None
            else ""
        )
        fi = row["frame_ratio_iqr"]
        print(
            f"{name:36s} trace {med['trace']:7.2f} ms ({row['trace_ratio']:.3f}x)"
            f"  frame {med['frame']:7.2f} ms ({row['frame_ratio']:.3f}x, IQR {fi[0]:.3f}-{fi[1]:.3f}){extra}"
        )
    dev = renderers[groups[0]][0].device
    out = {
        "scene": a.scene,
        "size": [w, h],
        "rounds": a.rounds,
        "instances": a.instances,
        "device": getattr(dev, "name", str(dev)),
        "rev": _rev(),
        "pythonpath": os.environ.get("PYTHONPATH", ""),
        "rows": rows,
    }
    write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
