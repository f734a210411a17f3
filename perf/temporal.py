"""Temporal stages: TAA and motion-blur cost against the whole frame, flicker with and without TAA, and the
cost of moving 1, 5 and 20 objects per frame, in one run.

    python -m perf.temporal [--quick] [--json PATH]

- ``cost``: scenes/room.toml (``--quick``: a small analytic scene) at 320x180 (``--quick``: 160x90), TAA and
  motion blur on; per-stage medians over frames from OpenCL event timestamps (``Frame.timings``): ``velocity``,
  ``taa`` (resolve and history copy), ``motion_blur`` (tile maxima and gather) and the whole frame. The talk:
  0.18 ms of about 9 ms on a GTX 980 at 1920x1080.
- ``flicker``: mean absolute frame-to-frame change of the colour (linear, 0..1) on a still camera, over the
  last half of the frames: jittered frames without TAA, the same with TAA, and no jitter (zero by construction).
- ``move``: host and device milliseconds per frame to move k objects (k = 1, 5, 20) every frame: analytic
  objects (their transforms are literals in the generated code: regenerate scene.h and rebuild the programs
  that include it) and mesh instances (a new instance table only). There is no world field yet (the
  acceleration issue): this is the update cost the renderer has today, not the world-field update budget.

Writes JSON (default ``perf/results/temporal.json``) and, where matplotlib is installed, a PNG beside it.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings

REPO = Path(__file__).resolve().parent.parent
DEFAULT_JSON = REPO / "perf" / "results" / "temporal.json"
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


def move(counts: tuple[int, ...], frames: int) -> dict:
    out = {}
    for kind in ("analytic", "mesh"):
        rows = {}
        for k in counts:
            sc = _small_scene(k, mesh=kind == "mesh", res=(64, 36))
            r = Renderer(sc)
            r.render(("color",))
            host, dev = [], []
            for f in range(frames):
                t0 = time.perf_counter()
                for i in range(k):
                    o = sc.objects[i]
                    r.set_transform(
                        i, position=[o.position[0] + 0.01 * (f + 1), o.position[1], o.position[2]]
                    )
                r._scene_changed()  # the update itself, timed apart from the frame
                host.append((time.perf_counter() - t0) * 1e3)
                dev.append(sum(r.render(("color",)).timings.values()))
            rows[str(k)] = {"update_ms": statistics.median(host), "frame_ms": statistics.median(dev)}
        out[kind] = rows
    return out


def _plot(data: dict, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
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
        ax[2].plot(ks, [rows[str(k)]["update_ms"] for k in ks], "o-", label=kind)
    ax[2].set_xlabel("objects moved per frame")
    ax[2].set_ylabel("update ms")
    ax[2].set_yscale("log")
    ax[2].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return True


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.temporal", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small analytic scene, fewer frames")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON)
    a = ap.parse_args(argv)
    if a.quick:
        scene, (w, h), nf, counts, nm = _small_scene(5), (160, 90), 8, (1, 5), 2
    else:
        scene, (w, h), nf, counts, nm = (
            Scene.load(REPO / "scenes" / "room.toml"),
            (320, 180),
            16,
            (1, 5, 20),
            3,
        )
    data = {
        "cost": cost(scene, w, h, nf),
        "flicker": flicker(_small_scene(5), 160, 90, 2 * nf),
        "move": move(counts, nm),
    }
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(data, indent=2))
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
        print(f"move {kind}: " + ", ".join(f"{k}: {v['update_ms']:.1f} ms" for k, v in rows.items()))
    png = a.json.with_suffix(".png")
    print(f"wrote {a.json}" + (f" and {png}" if _plot(data, png) else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
