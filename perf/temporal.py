"""Temporal stages: TAA and motion-blur cost against the whole frame, flicker with and without TAA, and the
cost of moving 1, 5 and 20 objects per frame, in one run.

    python -m perf.temporal [--quick] [--json PATH]

- ``cost``: scenes/room.toml (``--quick``: a small analytic scene) at 320x180 (``--quick``: 160x90), TAA and
  motion blur on; per-stage medians over frames from OpenCL event timestamps (``Frame.timings``):
  ``velocity``, ``taa`` (resolve and history copy), ``motion_blur`` (tile maxima and gather) and the whole
  frame. The talk: 0.18 ms of about 9 ms on a GTX 980 at 1920x1080.
- ``flicker``: mean absolute frame-to-frame change of the colour (linear, 0..1) on a still camera, over the
  last half of the frames: jittered frames without TAA, the same with TAA, and no jitter (zero by
  construction).
- ``move``: one scene of n objects (n = the largest k) in which k of them (k = 1, 5, 20; ``--quick``: 1, 5)
  move every frame, 64x36. Rows per kind of object: analytic objects (their transforms are literals in the
  generated code: a move regenerates scene.h and rebuilds the programs that include it) and mesh instances
  (a new instance table only: no code is generated, so their rows isolate the world-update cost).

  - ``move[kind]``: the default accel level (no world field): host ms of the move, whole-frame device ms.
  - ``move_world[kind][budget]``: ``accel.level = world`` with ``world.budget`` at its default, unlimited
    (the largest value the setting takes) and 3000 cells (one that binds on this small grid). Per frame
    (medians): host ms of the move (it includes queueing the dirty boxes), device ms of the
    ``world_update`` stage (its ``world_invalidate`` and ``world_update`` enqueues, from ``Frame.timings``
    and the profiler's records), the whole frame's device ms, cells queued before the frame (backlog
    included), cells recomputed in it, and the backlog left after the last timed frame (each k starts from
    an empty queue). Dirty boxes are not merged: overlapping objects recompute shared cells once per box, so
    a frame can recompute more cells than the grid has.

  Each move adds a random 1e-4..1e-3 scene units to its step so that no cache serves an analytic move's
  programs (an animation's poses are new every frame): their host ms include compile times.

Writes JSON (default ``perf/results/temporal.json``) and, where matplotlib is installed, a PNG beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import time
from pathlib import Path

import numpy as np

from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings

REPO = Path(__file__).resolve().parent.parent
DEFAULT_JSON = REPO / "perf" / "results" / "temporal.json"
# Budgets per kind: analytic moves cost a compile each whatever the budget; the binding budget is shown on
# the mesh rows, which isolate the world update.
WORLD_BUDGETS = {"analytic": ("default", "unlimited"), "mesh": ("default", "unlimited", "3000")}
QUICK_BUDGETS = {"analytic": ("default",), "mesh": ("default", "unlimited", "3000")}
DEFAULT_LEVEL = str(Settings.build()["accel.level"])
TETRA = REPO / "tests" / "data" / "scenes" / "assets" / "tetra.obj"


def _small_scene(n: int, mesh: bool = False, res=(160, 90)) -> Scene:
    objs = []
    for i in range(n):
        x, z = (i % 5 - 2) * 1.2, (i // 5 - 2) * 1.2
        o = {"material": "m", "position": [x, 0.0, z], "scale": 0.45}
        if mesh:
            o.update(mesh=str(TETRA), field={"resolution": 24})
        else:
            o["shape"] = {"box": {"size": [1.0, 1.0, 1.0]}} if i % 2 else {"sphere": {"radius": 0.8}}
        objs.append(o)
    objs.append(
        {
            "material": "m",
            "shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": 0.0}},
            "position": [0.0, -0.5, 0.0],
        }
    )
    return Scene.from_dict(
        {
            "camera": {"position": [0.0, 3.0, 7.0], "target": [0.0, 0.0, 0.0], "resolution": list(res)},
            "lights": [{"position": [3.0, 6.0, 4.0]}],
            "materials": {"m": {"color": [0.8, 0.7, 0.6]}},
            "objects": objs,
        }
    )


def cost(scene: Scene, width: int, height: int, frames: int) -> dict:
    s = Settings.build(scene_settings=scene.settings).replace(**{"taa.enabled": 1, "motion_blur.enabled": 1})
    r = Renderer(scene, settings=s, width=width, height=height)
    r.render(("color",))  # warm-up: first-use allocations
    per: dict[str, list[float]] = {}
    for _ in range(frames):
        for k, v in r.render(("color",)).timings.items():
            per.setdefault(k, []).append(v)
    med = {k: statistics.median(v) for k, v in per.items()}
    frame = sum(v for k, v in med.items() if k != "readback")
    post = {k: med.get(k, 0.0) for k in ("velocity", "taa", "motion_blur")}
    return {
        "width": width,
        "height": height,
        "frames": frames,
        "stage_ms": med,
        "frame_ms": frame,
        "post_ms": post,
        "post_fraction": sum(post.values()) / frame if frame else 0.0,
        "device": r.device.profile.name,
    }


def flicker(scene: Scene, width: int, height: int, frames: int) -> dict:
    def run(settings, jittered: bool):
        from hostsched.stages.taa import jitter

        r = Renderer(scene, settings=settings, width=width, height=height)
        out = []
        for k in range(frames):
            j = jitter(k) if jittered else (0.0, 0.0)
            out.append(r.render(("color",), jitter=j).color[..., :3])
        d = [float(np.mean(np.abs(b - a))) for a, b in zip(out, out[1:], strict=False)]
        return float(np.mean(d[len(d) // 2 :]))

    base = Settings.build(scene_settings=scene.settings)
    return {
        "frames": frames,
        "no_taa_jittered": run(base, True),
        "no_taa_still": run(base, False),
        "taa": run(base.replace(**{"taa.enabled": 1}), True),
    }


def _move_objects(r: Renderer, k: int, rng: random.Random) -> float:
    """Move objects 0..k-1 of ``r`` along x by 0.01 (plus a random 1e-4..1e-3, so that no two frames of any
    run generate the same source: neither this process's program cache nor PoCL's on-disk kernel cache can
    serve an analytic move) and apply the move; returns its host ms."""
    step = 0.01 + rng.uniform(1e-4, 1e-3)
    t0 = time.perf_counter()
    for i in range(k):
        o = r.scene.objects[i]
        r.set_transform(i, position=[o.position[0] + step, o.position[1], o.position[2]])
    r._scene_changed()  # the update itself, timed apart from the frame
    return (time.perf_counter() - t0) * 1e3


def _frame_ms(f) -> float:
    return float(sum(v for k, v in f.timings.items() if k != "readback"))


def move(counts: tuple[int, ...], frames: int, rng: random.Random) -> dict:
    """Default accel level: host ms of moving k of n = max(counts) objects, and the frame after it."""
    out = {}
    n = max(counts)
    for kind in ("analytic", "mesh"):
        r = Renderer(_small_scene(n, mesh=kind == "mesh", res=(64, 36)))
        r.render(("color",))
        rows = {}
        for k in counts:
            host, dev = [], []
            for _ in range(frames):
                host.append(_move_objects(r, k, rng))
                dev.append(_frame_ms(r.render(("color",))))
            rows[str(k)] = {"update_ms": statistics.median(host), "frame_ms": statistics.median(dev)}
        out[kind] = rows
    return out


def _world_records(r: Renderer) -> dict[str, float]:
    """ms per enqueue name of the world_update stage in the renderer's last frame."""
    last = r.profiler.frame - 1
    ms: dict[str, float] = {"world_invalidate": 0.0, "world_update": 0.0, "launches": 0.0}
    for rec in r.profiler.records:
        if rec.frame == last and rec.stage == "world_update":
            ms[rec.name] = ms.get(rec.name, 0.0) + rec.ms
            ms["launches"] += 1
    return ms


def move_world(
    counts: tuple[int, ...],
    frames: int,
    rng: random.Random,
    budgets: dict[str, tuple[str, ...]] | None = None,
) -> dict:
    """``accel.level = world``: the world-field update of moving k of n = max(counts) objects per frame.

    ``budgets`` maps each kind (analytic, mesh) to the budget labels it runs (default: WORLD_BUDGETS); see
    the module docstring for the fields."""
    n = max(counts)
    default_budget = int(Settings.build()["world.budget"])
    # 1 << 30: the setting's maximum; 3000: tests/test_motion_world.py's budget, one that binds here
    cells = {"default": default_budget, "unlimited": 1 << 30, "3000": 3000}
    out: dict = {"objects": n, "budgets": cells}
    for kind, labels in (budgets or WORLD_BUDGETS).items():
        out[kind] = {}
        for label in labels:
            budget = cells[label]
            sc = _small_scene(n, mesh=kind == "mesh", res=(64, 36))
            s = Settings.build(scene_settings=sc.settings).replace(
                **{"accel.level": "world", "world.budget": budget}
            )
            r = Renderer(sc, settings=s)
            w = r.world.world
            out["grid"], out["grid_cells"] = list(w.grid.dims), w.grid.n
            r.render(("color",))  # warm-up and the first (unbudgeted) build
            rows = {}
            for k in counts:
                # Drain the previous k's backlog, untimed, so that each row starts from an empty queue (a
                # binding budget leaves one: 1.3 M cells after k = 20 at 3000, about 430 frames of 64x36).
                for _ in range(w.queue.cells() // max(1, budget) + 2):
                    if not len(w.queue):
                        break
                    r.render(("color",))
                cols: dict[str, list[float]] = {}
                for _ in range(frames):
                    host = _move_objects(r, k, rng)
                    queued = w.queue.cells()
                    fr = r.render(("color",))
                    rec = _world_records(r)
                    vals = {
                        "host_ms": host,
                        "world_ms": fr.timings.get("world_update", 0.0),
                        "invalidate_ms": rec["world_invalidate"],
                        "update_ms": rec["world_update"],
                        "launches": rec["launches"],
                        "frame_ms": _frame_ms(fr),
                        "cells_queued": queued,
                        "cells_recomputed": queued - w.queue.cells(),
                    }
                    for key, v in vals.items():
                        cols.setdefault(key, []).append(float(v))
                row = {key: statistics.median(v) for key, v in cols.items()}
                row["backlog_cells"] = w.queue.cells()
                rows[str(k)] = row
            out[kind][label] = rows
    return out


def _plot(data: dict, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(1, 4, figsize=(17, 3.6))
    c = data["cost"]
    names = list(c["stage_ms"])
    ax[0].barh(names, [c["stage_ms"][n] for n in names])
    ax[0].set_xlabel("ms (median)")
    ax[0].set_title(f"stages, {c['width']}x{c['height']}")
    fl = data["flicker"]
    ax[1].bar(["jittered", "TAA"], [fl["no_taa_jittered"], fl["taa"]])
    ax[1].set_title("flicker: mean |frame - previous|")
    for kind, rows in data["move"].items():
        ks = [int(k) for k in rows]
        ax[2].plot(ks, [rows[str(k)]["update_ms"] for k in ks], "o-", label=f"{kind}, {DEFAULT_LEVEL}")
    mw = data["move_world"]
    for kind in WORLD_BUDGETS:
        for label, rows in mw.get(kind, {}).items():
            ks = [int(k) for k in rows]
            style = {"default": "s-", "unlimited": "^:"}.get(label, "v--")
            if label == "default":
                ax[2].plot(ks, [rows[str(k)]["host_ms"] for k in ks], "s--", label=f"{kind}, world")
            ax[3].plot(ks, [rows[str(k)]["world_ms"] for k in ks], style, label=f"{kind}, budget {label}")
    ax[2].set_xlabel("objects moved per frame")
    ax[2].set_ylabel("host ms of the move")
    ax[2].set_yscale("log")
    ax[2].legend(fontsize=7)
    ax[3].set_xlabel("objects moved per frame")
    ax[3].set_ylabel("world_update device ms per frame")
    ax[3].set_yscale("log")
    ax[3].set_title(f"world field {'x'.join(map(str, mw['grid']))}, {mw['objects']} objects")
    ax[3].legend(fontsize=7)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.temporal", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small analytic scene, fewer frames")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON)
    a = ap.parse_args(argv)
    if a.quick:
        scene, (w, h), nf, counts, nm, nw, wb = _small_scene(5), (160, 90), 8, (1, 5), 2, 2, QUICK_BUDGETS
    else:
        scene, (w, h), nf, counts, nm, nw, wb = (
            Scene.load(REPO / "scenes" / "room.toml"),
            (320, 180),
            16,
            (1, 5, 20),
            3,
            5,
            WORLD_BUDGETS,
        )
    rng = random.Random()
    sections = {
        "cost": lambda: cost(scene, w, h, nf),
        "flicker": lambda: flicker(_small_scene(5), 160, 90, 2 * nf),
        "move": lambda: move(counts, nm, rng),
        "move_world": lambda: move_world(counts, nw, rng, wb),
    }
    data: dict = {"wall_s": {}}
    for name, fn in sections.items():
        t0 = time.perf_counter()
        data[name] = fn()
        data["wall_s"][name] = round(time.perf_counter() - t0, 1)
    a.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.json.with_name(a.json.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, a.json)
    c = data["cost"]
    print(
        f"{c['device']}, {c['width']}x{c['height']}: frame {c['frame_ms']:.2f} ms; velocity "
        f"{c['post_ms']['velocity']:.3f}, taa {c['post_ms']['taa']:.3f}, motion blur "
        f"{c['post_ms']['motion_blur']:.3f} ms ({100 * c['post_fraction']:.1f}% of the frame)"
    )
    fl = data["flicker"]
    print(
        f"flicker: jittered {fl['no_taa_jittered']:.4f}, TAA {fl['taa']:.4f}, still {fl['no_taa_still']:.4f}"
    )
    for kind, rows in data["move"].items():
        print(
            f"move {kind} ({DEFAULT_LEVEL}): "
            + ", ".join(f"{k}: {v['update_ms']:.1f} ms" for k, v in rows.items())
        )
    mw = data["move_world"]
    print(f"move, accel.level world: grid {mw['grid']} ({mw['grid_cells']} cells), {mw['objects']} objects")
    print("  kind      budget     k  host ms  world ms  frame ms  queued  recomputed  backlog")
    for kind in WORLD_BUDGETS:
        for label, rows in mw.get(kind, {}).items():
            for k, v in rows.items():
                print(
                    f"  {kind:9s} {label:9s} {k:>3s} {v['host_ms']:8.1f} {v['world_ms']:9.2f}"
                    f" {v['frame_ms']:9.2f}"
                    f" {v['cells_queued']:7.0f} {v['cells_recomputed']:11.0f} {v['backlog_cells']:8d}"
                )
    png = a.json.with_suffix(".png")
    print(f"wrote {a.json}" + (f" and {png}" if _plot(data, png) else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
