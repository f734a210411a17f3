"""Speed versus accuracy: every lossy setting swept one at a time, and the presets, on two scenes.

    ./run python -m perf.tradeoff [--quick] [--json PATH] [--frames N]

Scenes: ``scenes/room.toml`` (the talk's room, which the presets were looked at on) and
``clsdf.scenegen.family(10)`` (ten meshes in the hall: not tuned for). Each point renders the scene with one
setting changed from the defaults (or a preset), times it (median over frames of the summed stage times, from
OpenCL events) and measures it against the exact G-buffer (:mod:`clsdf.reference`) and the ``reference``
preset's image (float fields at twice the resolution). The Pareto front of time against each error metric is
marked in the JSON (``pareto[metric]``: labels of the non-dominated points) and, if matplotlib is installed
(the ``perf`` extra), drawn in a plot beside it. The world field has no setting yet, so it is not swept.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from clsdf.atomic import write_bytes
from clsdf.measure_cmd import measure, references
from clsdf.reference import scene_with_fields
from clsdf.scene import Scene
from clsdf.scenegen import family
from clsdf.settings import PRESETS, Settings
from hostsched.device import shared_device

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "perf" / "results"

SWEEPS: dict[str, list] = {
    "trace.max_steps": [32, 64, 128, 250, 500],
    "trace.hit_epsilon": [0.1, 0.25, 0.5, 1.0, 2.0],
    "trace.relax": [1.0, 1.2, 1.4, 1.6],
    "shadow.divisor": [1, 2, 4],
    "shadow.max_steps": [16, 32, 64, 128],
    "ao.divisor": [1, 2, 4],
    "ao.taps": [2, 4, 8],
    "ao.dirs": [3, 5, 9],
}
QUICK: dict[str, list] = {k: [v[0], v[-1]] for k, v in SWEEPS.items()}
FIELD_SCALES = (0.5, 1.0, 1.5)
PLOT_METRICS = ("depth_px_p99", "normal_deg_p99", "silhouette", "flip")


def pareto(points: list[dict], metric: str) -> list[str]:
    """Labels of the points no other point beats on both time and ``metric`` (lower is better for both,
    except ``psnr``)."""
    sign = -1.0 if metric == "psnr" else 1.0
    pts = [(p["ms"], sign * p[metric], p["label"]) for p in points if p.get(metric) == p.get(metric)]
    front = []
    for ms, e, lab in pts:
        if not any((m2 <= ms and e2 <= e) and (m2 < ms or e2 < e) for m2, e2, _ in pts):
            front.append(lab)
    return front


def run_scene(name: str, scene: Scene, width: int, height: int, sweeps: dict, frames: int, dev) -> dict:
    base = Settings.build(scene_settings=scene.settings)
    t0 = time.time()
    refs = references(scene, base, width, height, dev)
    print(f"{name}: references in {time.time() - t0:.1f} s")
    points = []

    def point(label: str, sc: Scene, settings: Settings, knob: str | None, value) -> None:
        m = measure(sc, settings, width, height, refs, dev, frames)
        m.update(label=label, knob=knob, value=value)
        points.append(m)
        print(
            f"  {label:28s} {m['ms']:9.2f} ms  depth p99 {m['depth_px_p99']:8.3f} px  normal p99 "
            f"{m.get('normal_deg_p99', float('nan')):7.2f} deg  sil {m['silhouette']:.4f}  "
            f"psnr {m['psnr']:6.2f}  flip {m['flip']:.4f}"
        )

    for p in PRESETS:
        point(f"preset {p}", scene, Settings({**dict(base), **PRESETS[p]}), "preset", p)
    for k, vals in sweeps.items():
        for v in vals:
            point(f"{k}={v}", scene, base.replace(**{k: v}), k, v)
    if any(o.mesh is not None for o in scene.objects):
        for s in FIELD_SCALES:
            point(f"field x{s}", scene_with_fields(scene, s), base, "field.resolution_scale", s)
        point("field float", scene_with_fields(scene, 1.0, "float"), base, "field.precision", "float")
    return {
        "width": width,
        "height": height,
        "points": points,
        "pareto": {m: pareto(points, m) for m in (*PLOT_METRICS, "psnr", "id_mismatch")},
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
                ax.scatter(p["ms"], p[metric], c="C3" if on else "C0", s=24 if on else 10)
                if on:
                    ax.annotate(p["label"], (p["ms"], p[metric]), fontsize=6)
            ax.set_xlabel("frame ms")
            ax.set_ylabel(metric)
            ax.set_title(f"{sname}: {metric}", fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.tradeoff", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="two values per setting, small frames")
    ap.add_argument("--json", type=Path, default=RESULTS / "tradeoff.json")
    ap.add_argument("--frames", type=int, default=None, help="timed frames per point (default 5, quick 2)")
    args = ap.parse_args(argv)
    quick = args.quick
    w, h = (160, 90) if quick else (320, 180)
    frames = args.frames or (2 if quick else 5)
    dev = shared_device()
    result = {"device": dev.profile.name, "packet": dev.profile.packet, "frames": frames, "scenes": {}}
    scenes = {"room": Scene.load(ROOT / "scenes" / "room.toml"), "family10": family(10, width=w, height=h)}
    for name, sc in scenes.items():
        result["scenes"][name] = run_scene(name, sc, w, h, QUICK if quick else SWEEPS, frames, dev)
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
