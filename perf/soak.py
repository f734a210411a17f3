"""Soak: many frames in one process with objects moving, holding device and host memory flat (issue 8).

    ./run python -m perf.soak [--quick] [--frames N] [--json PATH]

Two mesh instances of one field orbit over an analytic floor under a light, moved every frame through
``Renderer.set_transform`` (mesh moves rewrite only the instance table; analytic moves would rebuild the
programs, a different test). Every frame renders every AOV at 64x48. Measured after a warm-up of 10 frames
and at the end:

- device memory: ``BufferPool.nbytes()`` (the frame's buffers) and the mesh atlas;
- host memory: resident set size from ``/proc/self/statm`` (Linux), and Python objects (``gc``);
- per-frame wall time (median, max).

The profiler's history (its last 1000 frames, by design) is reset every frame, so the figures are what the
renderer itself holds.

``--quick`` runs 50 frames (what ``tests/test_extremes.py::test_soak_short`` runs). Results go to
``perf/results/soak.json``.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from clsdf.render import Renderer
from clsdf.scene import Scene

REPO = Path(__file__).resolve().parent.parent
WARMUP = 10


def rss_bytes() -> int:
    """Resident set size of this process (0 where /proc is absent)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


def soak_scene(mesh_dir: str) -> Scene:
    """A floor, a sphere and two instances of a box mesh (written to ``mesh_dir``)."""
    import trimesh

    mesh = os.path.join(mesh_dir, "crate.ply")
    trimesh.creation.box(extents=[0.6, 0.6, 0.6]).export(mesh)
    inst = {"mesh": mesh, "field": {"resolution": 16}, "material": "m"}
    return Scene.from_dict(
        {
            "camera": {"position": [0.0, 2.0, 5.0], "target": [0.0, 0.3, 0.0], "resolution": [64, 48]},
            "lights": [{"position": [2.0, 4.0, 3.0]}],
            "materials": {"m": {"color": [0.7, 0.7, 0.7]}},
            "objects": [
                {"shape": {"plane": {"normal": [0, 1, 0], "offset": 0.0}}, "material": "m"},
                {"shape": {"sphere": {"radius": 0.4}}, "position": [0.0, 0.4, 0.0], "material": "m"},
                {**inst, "position": [1.2, 0.3, 0.0]},
                {**inst, "position": [-1.2, 0.3, 0.0]},
            ],
        }
    )


def soak(frames: int, device=None) -> dict:
    """Render ``frames`` frames, moving both mesh instances each frame; memory and time figures."""
    with tempfile.TemporaryDirectory() as tmp:
        r = Renderer(soak_scene(tmp), device=device)
        times, nbytes, rss = [], [], []
        mark = {}
        for i in range(frames):
            a = 2 * math.pi * i / 60.0
            r.set_transform(
                2, position=[1.2 * math.cos(a), 0.3, 1.2 * math.sin(a)], rotation=[0.0, 6.0 * i, 0.0]
            )
            r.set_transform(3, position=[-1.2 * math.cos(a), 0.3 + 0.2 * math.sin(a), -1.2 * math.sin(a)])
            t0 = time.perf_counter()
            f = r.render()
            times.append(1e3 * (time.perf_counter() - t0))
            # The profiler keeps the last 1000 frames' records on purpose (about 16 per frame): a bounded ring
            # that would read as growth here. Forget them, so what is left is what the renderer holds.
            r.profiler.reset()
            if not (np.all(np.isfinite(f.color)) and all(np.all(np.isfinite(v)) for v in f.aovs.values())):
                raise AssertionError(f"frame {i}: NaN or Inf in the output")
            nbytes.append(r.pool.nbytes())
            rss.append(rss_bytes())
            if i == min(WARMUP, frames - 1):
                gc.collect()
                mark = {"rss": rss_bytes(), "objects": len(gc.get_objects()), "frame": i}
        gc.collect()
        end_rss, end_objects = rss_bytes(), len(gc.get_objects())
        ids = np.unique(f.aovs["id"])
        return {
            "frames": frames,
            "size": [r.width, r.height],
            "device": f"{r.device.profile.name} ({r.device.profile.platform})",
            "pool_bytes_first": nbytes[0],
            "pool_bytes_min": min(nbytes),
            "pool_bytes_max": max(nbytes),
            "atlas_bytes": int(r.atlas.nbytes),
            "rss_after_warmup": mark["rss"],
            "rss_end": end_rss,
            "rss_growth": end_rss - mark["rss"],
            "rss_growth_per_frame": (end_rss - mark["rss"]) / max(1, frames - 1 - mark["frame"]),
            # RSS at every tenth of the run, MiB: growth that levels off is the allocator, a line is a leak
            "rss_mib_by_tenth": [
                round(rss[min(frames - 1, (frames * k) // 10)] / 2**20, 2) for k in range(11)
            ],
            "py_objects_after_warmup": mark["objects"],
            "py_objects_end": end_objects,
            "py_objects_growth": end_objects - mark["objects"],
            "ms_median": float(np.median(times[mark["frame"] :])),
            "ms_max": float(np.max(times[mark["frame"] :])),
            "ids_last_frame": [int(x) for x in ids],
        }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.soak", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="50 frames instead of 500")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--json", default=str(REPO / "perf" / "results" / "soak.json"))
    args = ap.parse_args(argv)
    os.environ.setdefault("CLSDF_CACHE", tempfile.mkdtemp(prefix="clsdf-soak-"))  # bakes stay out of ~/.cache
    frames = args.frames or (50 if args.quick else 500)
    res = soak(frames)
    for k, v in res.items():
        print(f"{k:26s} {v}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=2))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
