"""Speed versus accuracy: every lossy setting swept one at a time, and the presets, on two scenes.

    ./run python -m perf.tradeoff [--quick] [--json PATH] [--frames N] [--size WxH] [--only KNOB,...]
                                  [--workers N | --scheduler tcp://HOST:PORT]

Scenes: ``scenes/room.toml`` (the talk's room, which the presets were looked at on) and
``clsdf.scenegen.family(10)`` (ten meshes in the hall: not tuned for). Each point renders the scene with one
setting changed from the defaults (or a preset), times it (median over frames of the summed stage times, from
OpenCL events) and measures it against the exact G-buffer (:mod:`clsdf.reference`) and the ``reference``
preset's image (float fields at twice the resolution). The Pareto front of time against each error metric is
marked in the JSON (``pareto[metric]``: labels of the non-dominated points) and, if matplotlib is installed
(the ``perf`` extra), drawn in a plot beside it.

The world-field resolution is swept at ``accel.level = world`` (the default level, ``culled``, has no world
field); mesh-field resolution and precision by re-baking the scene's fields (:func:`scene_with_fields`).
``CANDIDATES`` are the combinations the presets were chosen among: measured beside the presets, so a chosen
preset is seen on (or off) the same front. ``--only`` restricts the run to some knobs (``preset``,
``candidate``, ``field`` and ``world.resolution`` name those groups).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import time
from pathlib import Path

import numpy as np

from clsdf import metrics
from clsdf.atomic import write_bytes
from clsdf.measure import Refs, mesh_cell, references, srgb
from clsdf.reference import object_distance, scene_with_fields
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.scenegen import family
from clsdf.settings import PRESETS, Settings
from hostsched.device import shared_device

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "perf" / "results"

SWEEPS: dict[str, list] = {
    "trace.max_steps": [32, 64, 128, 250, 500],
    "trace.hit_epsilon": [0.1, 0.25, 0.5, 1.0, 2.0],
    "trace.mesh_epsilon": [0.05, 0.1, 0.2, 0.5],
    "trace.refine": [0, 1, 2, 4, 6],
    "trace.check_angle": [0.0, 45.0, 65.0, 75.0],
    "trace.relax": [1.0, 1.2, 1.4, 1.6],
    "shadow.divisor": [1, 2, 4],
    "shadow.max_steps": [16, 32, 64, 128],
    "ao.divisor": [1, 2, 4],
    "ao.taps": [2, 4, 8],
    "ao.dirs": [3, 5, 9],
    "trace.normal": ["central", "forward", "tetra"],
    "trace.normal_epsilon": [0.125, 0.25, 0.5, 1.0],
    "trace.fallback_epsilon": [0.0, 2.0, 8.0],
    "sss.max_steps": [8, 16, 32, 64],
    "upsample.method": ["nearest", "bilinear", "bilateral"],
}
# World-field resolution (cells along the scene's longest side), measured with the world field on.
WORLD_RESOLUTIONS = (16, 32, 64, 128)
# Measured beside the presets: the first-cut fast preset, and the front's points that beat balanced on error at
# about its cost (hit_epsilon 0.1 with bilinear upsampling; not made the default: a 0.02 plate in a mesh field
# vanishes at 0.1, tests/test_extremes.py::test_thin_mesh) and fast with a finer hit test.
CANDIDATES: dict[str, dict[str, object]] = {
    "old fast": {
        "trace.max_steps": 96,
        "trace.hit_epsilon": 1.0,
        "trace.normal": "tetra",
        "trace.relax": 1.2,
        "shadow.divisor": 4,
        "shadow.max_steps": 32,
        "ao.taps": 3,
        "ao.dirs": 3,
        "upsample.method": "bilateral",
    },
    "balanced+eps0.1+bilinear": {"trace.hit_epsilon": 0.1, "upsample.method": "bilinear"},
    "fast+eps0.25": {**PRESETS["fast"], "trace.hit_epsilon": 0.25},
    # Hit refinement (issue 15): fast with less of it, balanced without it.
    "fast+refine0": {**PRESETS["fast"], "trace.refine": 0},
    "fast+refine2": {**PRESETS["fast"], "trace.refine": 2},
    "balanced+refine0": {"trace.refine": 0},
    # fast with the tetrahedron's normals (its estimator until forward differences replaced it, 2026-12-22).
    "fast+tetra": {**PRESETS["fast"], "trace.normal": "tetra"},
}
QUICK: dict[str, list] = {k: [v[0], v[-1]] for k, v in SWEEPS.items()}
FIELD_SCALES = (0.5, 1.0, 1.5)
PLOT_METRICS = ("depth_px_p99", "normal_deg_p99", "silhouette", "flip")


AOVS = ("color", "depth", "normal", "id", "steps")


def id_wrong(
    ids: np.ndarray, depth: np.ndarray, refs: Refs, scene: Scene, renderer: Renderer, tol_px: float = 1.0
) -> float:
    """Tie-aware ID error: the fraction of pixels hit in both frames whose rendered object is not at the exact
    hit point (its surface farther than ``tol_px`` pixel footprints from it).

    ``id_mismatch`` also counts ties: where two objects' surfaces coincide (the room's floor on the hall's
    floor, the pillars' ends on the hall) either ID is right, and the reference's pick is arbitrary; there
    it is most of the count even for the ``reference`` preset. ``ids, depth : (H, W)`` the rendered ID and
    depth AOVs.
    """
    from clsdf.codegen import rotation_matrix
    from clsdf.mesh import load_mesh

    g = refs.geometry
    both = metrics.hits(g.depth) & metrics.hits(depth)
    ids = np.asarray(ids).astype(np.int64)
    mm = both & (ids != g.id)
    if not mm.any():
        return 0.0
    cam = renderer.camera()
    t = g.depth[mm]
    pts = np.asarray(cam.position, np.float64) + cam.rays()[mm] * t[:, None]
    tol = tol_px * cam.footprint * t
    wrong = np.ones(len(t), bool)
    got = ids[mm]
    for k in np.unique(got):
        sel = got == k
        if not 0 <= k < len(scene.objects):
            continue
        obj = scene.objects[k]
        if obj.shape is not None:
            d = np.abs(object_distance(obj, pts[sel]))
        else:
            r, sc = rotation_matrix(obj.rotation), float(obj.scale)
            local = (pts[sel] - np.asarray(obj.position, np.float64)) @ r / sc
            _, dist, _ = load_mesh(obj.mesh.path).nearest.on_surface(local)
            d = np.asarray(dist) * sc
        wrong[sel] = d > tol[sel]
    return float(np.count_nonzero(wrong) / max(1, int(both.sum())))


def measure_paired(
    scene: Scene, settings: Settings, width: int, height: int, refs: Refs, dev, frames: int, base: Renderer
) -> dict:
    """:func:`clsdf.measure.measure`, with each timed frame followed by a frame of ``base`` (the defaults)
    so that load from other processes hits both alike: ``x_default`` is the median of the per-pair ratios.

    Returns measure's dict (``ms``, ``stages``, the metrics, ``steps``) plus ``x_default``, ``base_ms``,
    ``id_wrong`` and ``steps_total`` (the steps AOV summed: primary-ray work, load-free).
    """
    r = Renderer(scene, device=dev, settings=settings, width=width, height=height)
    r.render(AOVS)  # warm-up: first-use costs are not the setting's
    r.profiler.reset()
    totals, base_totals = [], []
    for _ in range(max(1, frames)):
        f = r.render(AOVS)
        totals.append(sum(f.timings.values()))
        base_totals.append(sum(base.render(("color",)).timings.values()))
    out: dict = {
        "ms": statistics.median(totals),
        "base_ms": statistics.median(base_totals),
        "x_default": statistics.median(a / b for a, b in zip(totals, base_totals, strict=True)),
        "stages": r.profiler.stage_medians(),
    }
    out.update(metrics.geometry_metrics(f.aovs, refs.geometry.aovs(), refs.footprint, mesh_cell(r)))
    out.update(metrics.image_metrics(srgb(f.color), refs.image))
    out["id_wrong"] = id_wrong(f.aovs["id"], f.aovs["depth"], refs, scene, r)
    out["steps"] = metrics.step_histogram(f.aovs["steps"], 16, int(r.settings["trace.max_steps"]))
    out["steps_total"] = int(np.asarray(f.aovs["steps"], np.int64).sum())
    return out


def pareto(points: list[dict], metric: str) -> list[str]:
    """Labels of the points no other point beats on both time and ``metric`` (lower is better for both,
    except ``psnr``). Time is ``x_default``, the same-run ratio to the defaults: on a shared machine the
    absolute ms of points measured minutes apart do not compare."""
    sign = -1.0 if metric == "psnr" else 1.0
    pts = [(p["x_default"], sign * p[metric], p["label"]) for p in points if p.get(metric) == p.get(metric)]
    front = []
    for ms, e, lab in pts:
        if not any((m2 <= ms and e2 <= e) and (m2 < ms or e2 < e) for m2, e2, _ in pts):
            front.append(lab)
    return front


def _wanted(only: set[str] | None, group: str) -> bool:
    return only is None or group in only


def run_scene(
    name: str,
    scene: Scene,
    width: int,
    height: int,
    sweeps: dict,
    frames: int,
    dev,
    only: set[str] | None = None,
    world_resolutions: tuple[int, ...] = WORLD_RESOLUTIONS,
    client=None,
) -> dict:
    """Measure every point of the study on one scene.

    Returns ``{"width", "height", "points": [measurement + label, knob, value], "pareto": {metric: labels}}``;
    each measurement is :func:`clsdf.measure.measure`'s dict (``ms``, the metrics, ``steps``).
    """
    base = Settings.build(scene_settings=scene.settings)
    t0 = time.time()
    refs = references(scene, base, width, height, dev)
    print(f"{name}: references in {time.time() - t0:.1f} s")
    points = []
    base_r = Renderer(scene, device=dev, settings=base, width=width, height=height)
    base_r.render(("color",))

    pending: list = []  # with a Dask client: measured on its workers after the loop (clsdf/dist/sweep.py)

    def point(label: str, sc: Scene, settings: Settings, knob: str | None, value) -> None:
        if client is not None:
            from clsdf.dist.sweep import PointSpec

            pending.append(PointSpec(label, sc, settings, knob, value))
            return
        m = measure_paired(sc, settings, width, height, refs, dev, frames, base_r)
        m.update(label=label, knob=knob, value=value)
        points.append(m)
        show(m)

    def show(m: dict) -> None:
        label = m["label"]
        print(
            f"  {label:30s} {m['ms']:7.1f} ms x{m['x_default']:5.2f}  steps {m['steps']['mean']:5.2f}  "
            f"depth p99 {m['depth_px_p99']:7.3f} px  normal p99 {m.get('normal_deg_p99', float('nan')):6.2f}  "
            f"id {m['id_mismatch']:.4f} wrong {m['id_wrong']:.4f}  sil {m['silhouette']:.4f}  "
            f"psnr {m['psnr']:5.2f}  flip {m['flip']:.4f}",
            flush=True,
        )

    if _wanted(only, "preset"):
        for p in PRESETS:
            point(f"preset {p}", scene, Settings({**dict(base), **PRESETS[p]}), "preset", p)
    if _wanted(only, "candidate"):
        for c, vals in CANDIDATES.items():
            point(f"candidate {c}", scene, Settings({**dict(base), **vals}), "candidate", c)
    for k, vals in sweeps.items():
        if _wanted(only, k):
            for v in vals:
                point(f"{k}={v}", scene, base.replace(**{k: v}), k, v)
    if _wanted(only, "world.resolution"):
        for v in world_resolutions:
            s = base.replace(**{"accel.level": "world", "world.resolution": v})
            point(f"world.resolution={v}", scene, s, "world.resolution", v)
    if _wanted(only, "field") and any(o.mesh is not None for o in scene.objects):
        for s in FIELD_SCALES:
            point(f"field x{s}", scene_with_fields(scene, s), base, "field.resolution_scale", s)
        point("field float", scene_with_fields(scene, 1.0, "float"), base, "field.precision", "float")
    if pending:
        from clsdf.dist.sweep import map_points

        key = f"{name}-{width}x{height}"
        for m in map_points(client, measure_paired, key, scene, base, width, height, frames, refs, pending):
            points.append(m)
            show(m)
    return {
        "width": width,
        "height": height,
        "points": points,
        "pareto": {m: pareto(points, m) for m in (*PLOT_METRICS, "psnr", "id_mismatch", "id_wrong")},
    }


def plot(result: dict, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    scenes = list(result["scenes"])
    fig, axes = plt.subplots(
        len(scenes), len(PLOT_METRICS), figsize=(4 * len(PLOT_METRICS), 3.5 * len(scenes)), squeeze=False
    )
    for r, sname in enumerate(scenes):
        sres = result["scenes"][sname]
        for c, metric in enumerate(PLOT_METRICS):
            ax = axes[r][c]
            front = set(sres["pareto"][metric])
            for p in sres["points"]:
                on = p["label"] in front
                ax.scatter(p["x_default"], p[metric], c="C3" if on else "C0", s=24 if on else 10)
                if on:
                    ax.annotate(p["label"], (p["x_default"], p[metric]), fontsize=6)
            ax.set_xlabel("frame time / defaults' (same run)")
            ax.set_ylabel(metric)
            ax.set_title(f"{sname}: {metric}", fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
    return True


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 320x180") from None
    if not (1 <= w <= 8192 and 1 <= h <= 8192):
        raise argparse.ArgumentTypeError(f"--size {text!r}: expected 1 to 8192 pixels each way")
    return w, h


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.tradeoff", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="two values per setting, small frames")
    ap.add_argument("--json", type=Path, default=RESULTS / "tradeoff.json")
    ap.add_argument("--frames", type=int, default=None, help="timed frames per point (default 5, quick 2)")
    ap.add_argument("--size", type=_size, default=None, help="frame size WxH (default 320x180, quick 160x90)")
    ap.add_argument(
        "--only",
        default=None,
        help="comma-separated knobs or groups to measure (preset, candidate, field, world.resolution, or a "
        "setting key such as trace.max_steps); default: all",
    )
    ap.add_argument(
        "--scenes", default="room,family10", help="comma-separated: room, family10 (default both)"
    )
    w_ = ap.add_mutually_exclusive_group()
    w_.add_argument("--workers", type=int, default=None, help="measure on a local Dask cluster of N workers")
    w_.add_argument("--scheduler", default=None, help="measure on the Dask cluster at tcp://HOST:PORT")
    args = ap.parse_args(argv)
    quick = args.quick
    w, h = args.size or ((160, 90) if quick else (320, 180))
    frames = args.frames or (2 if quick else 5)
    groups = {"preset", "candidate", "field", "world.resolution", *SWEEPS}
    only = None if args.only is None else {x.strip() for x in args.only.split(",") if x.strip()}
    if only is not None and only - groups:
        ap.error(
            f"--only: unknown {', '.join(sorted(only - groups))}; expected one of: {', '.join(sorted(groups))}"
        )
    makers = {
        "room": lambda: Scene.load(ROOT / "scenes" / "room.toml"),
        "family10": lambda: family(10, width=w, height=h),
    }
    names = [x.strip() for x in args.scenes.split(",") if x.strip()]
    if not names or set(names) - set(makers):
        ap.error(f"--scenes {args.scenes!r}: expected a comma-separated list of: {', '.join(makers)}")
    dev = shared_device()
    result = {
        "device": dev.profile.name,
        "packet": dev.profile.packet,
        "frames": frames,
        "presets": PRESETS,
        "candidates": CANDIDATES,
        "scenes": {},
    }
    sweeps = QUICK if quick else SWEEPS
    with contextlib.ExitStack() as stack:
        client = None
        if args.workers is not None or args.scheduler is not None:
            from clsdf.dist.cluster import open_client

            client = stack.enter_context(open_client(args.workers, args.scheduler))
        for name in names:
            result["scenes"][name] = run_scene(
                name, makers[name](), w, h, sweeps, frames, dev, only, client=client
            )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    write_bytes(args.json, json.dumps(result, indent=1).encode())
    print(f"wrote {args.json}")
    png = args.json.with_suffix(".png")
    if plot(result, png):
        print(f"wrote {png}")
    else:
        print("no plot: matplotlib is not installed (pip install 'clsdf[perf]')")
    for name, sres in result["scenes"].items():
        for metric, front in sres["pareto"].items():
            print(f"{name} Pareto front, ms vs {metric}: {', '.join(front)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
