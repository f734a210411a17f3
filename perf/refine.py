"""Hit refinement (issue 15): its cost and its accuracy, same run, interleaved.

    ./run python -m perf.refine [SCENE] [--size 320x180] [--rounds 9] [--refine 0 4] [--packet 0 1]
                                [--preset P ...] [--hit-epsilon E ...] [--mesh-epsilon E ...]
                                [--set key=value ...] [--json PATH] [--no-error]

For each packet form (``trace.packet``: 0 the device's, 1 the GPU form), preset (``--preset``: none by
default, the defaults) and ``trace.refine`` value, one renderer; frames are rendered in interleaved rounds
(in an order drawn afresh every round: perf.round_order) and the medians of the trace stage and of the whole
frame are printed with their ratio to the first refine value's, with the depth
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
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    sc = Scene.load(a.scene)
    variants: list[tuple[str, Renderer]] = []
    for pk in a.packet:
        for pr in a.preset:
            for he, me in [(he, me) for he in a.hit_epsilon for me in a.mesh_epsilon]:
                for rf in a.refine:
                    sets = [f"trace.packet={pk}", *a.sets] + ([] if rf == "none" else [f"trace.refine={rf}"])
                    if he != "default":
                        sets.append(f"trace.hit_epsilon={he}")
                    if me != "default":
                        sets.append(f"trace.mesh_epsilon={me}")
                    st = Settings.build(preset=pr, scene_settings=sc.settings, overrides=sets)
                    r = Renderer(sc, device=None, settings=st, width=w, height=h)
                    r.render()  # warm-up: builds, fields, first-frame work
                    label = (
                        f"packet={pk} "
                        + (f"preset={pr} " if pr else "")
                        + (f"eps={he} " if he != "default" else "")
                        + (f"mesh_eps={me} " if me != "default" else "")
                        + f"refine={rf}"
                    )
                    variants.append((label, r))
    times: dict[str, dict[str, list[float]]] = {n: {"trace": [], "frame": []} for n, _ in variants}
    for k in range(a.rounds):
        for name, r in round_order(variants, k):
            f = r.render()
            times[name]["trace"].append(sum(v for s, v in f.timings.items() if s.startswith("trace")))
            times[name]["frame"].append(sum(f.timings.values()))
    ref = None if a.no_error else reference_frame(variants[0][1])
    rows = []
    base: dict[int, dict[str, float]] = {}
    for name, r in variants:
        pk = int(name.split()[0].split("=")[1])
        med = {s: statistics.median(v) for s, v in times[name].items()}
        base.setdefault(pk, med)
        row = {"variant": name, **{f"{s}_ms": m for s, m in med.items()}}
        row.update({f"{s}_ratio": med[s] / base[pk][s] for s in med})
        if ref is not None:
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
        print(
            f"{name:36s} trace {med['trace']:7.2f} ms ({row['trace_ratio']:.3f}x)"
            f"  frame {med['frame']:7.2f} ms ({row['frame_ratio']:.3f}x){extra}"
        )
    dev = variants[0][1].device
    out = {
        "scene": a.scene,
        "size": [w, h],
        "rounds": a.rounds,
        "device": getattr(dev, "name", str(dev)),
        "rev": _rev(),
        "pythonpath": os.environ.get("PYTHONPATH", ""),
        "rows": rows,
    }
    write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
