"""Acceleration levels (``accel.level``, ``clsdf render --accel``): what the renderer runs for a frame.

- ``naive``: one kernel does the whole frame per pixel over all objects (kernels/naive.cl), the talk's single
  shader and the baseline every other level is measured against;
- ``deferred``: the deferred stages (trace, the effects at their resolutions, shade) over all objects;
- ``culled``: ``deferred`` with per-8x8-tile object lists (hostsched/stages/tile_cull.py) that ``trace`` walks
  in place of the whole scene; lossless.

The levels are cumulative, as in the talk's chart; later levels (undersampled, world, tight) come with the
world field.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from hostsched.stages.tile_cull import TileCull, bounds_table, cull_margin

from . import codegen

LEVELS = ("naive", "deferred", "culled")


def object_boxes(scene, fields: dict | None, cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Oriented bounding boxes of every object, camera-relative.

    Analytic objects: their shape's local bounds (codegen.shape_bounds) under the object transform; mesh
    objects: their field's grid under the instance transform (``world = R (scale * local) + position``).
    Unbounded objects (planes, infinite repetition) or mesh objects without a field get infinite halves.

    Returns
    -------
    centers : (n, 3) float64; axes : (n, 3, 3) float64 (``axes[i, k]`` a unit axis); halves : (n, 3) float64
    """
    n = len(scene.objects)
    centers, axes, halves = np.zeros((n, 3)), np.zeros((n, 3, 3)), np.full((n, 3), np.inf)
    for i, o in enumerate(scene.objects):
        if o.shape is not None:
            lo, hi = codegen.shape_bounds(o.shape)
        elif fields is not None and i in fields:
            lo, hi = (np.asarray(v, np.float64) for v in fields[i].bounds)
        else:
            continue
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            continue
        r = codegen.rotation_matrix(o.rotation)
        s = float(o.scale)
        centers[i] = r @ (s * 0.5 * (lo + hi)) + np.asarray(o.position, np.float64) - cam
        axes[i] = r.T  # rows: the world directions of the local axes
        halves[i] = s * 0.5 * np.maximum(hi - lo, 0.0)
    return centers, axes, halves


class Culling:
    """The tile_cull stage of one renderer: bounds and the object-to-instance map uploaded once."""

    def __init__(self, renderer, tile_max: int):
        self.r = renderer
        ctx = renderer.device.context
        sc = renderer.scene
        fields = getattr(renderer, "fields", None)
        self.bounds_host = bounds_table(*object_boxes(sc, fields, renderer.cam_origin))
        inst = np.full(max(1, len(sc.objects)), -1, np.int32)
        k = 0
        for i, o in enumerate(sc.objects):  # instance records are appended in object order (render.py)
            if o.mesh is not None:
                inst[i] = k
                k += 1
        mf = cl.mem_flags
        self.bounds = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=self.bounds_host)
        self.obj_inst = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=inst)
        # A list never holds more than every object: no larger stride is ever needed (and 8-bit IDs fit).
        self.stage = TileCull(ctx, renderer.features, max(1, min(int(tile_max), len(sc.objects))))

    def add_passes(self, g, w: int, h: int) -> tuple[str, ...]:
        """Declare the tile lists and the pass that writes them; returns what trace must read."""
        for name, (dt, shape) in self.stage.shapes(w, h).items():
            g.resource(name, dt, shape)
        g.add_pass("tile_cull", reads=("scene",), writes=("tile_count", "tile_ids"), run=self._run)
        return ("tile_count", "tile_ids")

    def _run(self, ctx) -> cl.Event:
        r = self.r
        tp = r.trace_params()
        margin = cull_margin(r._cam, tp.hit_epsilon, tp.normal_epsilon)
        return self.stage.enqueue(
            r.profiler,
            ctx.queue,
            r._cam,
            margin,
            self.bounds,
            len(r.scene.objects),
            {k: ctx.buffer(k) for k in ("tile_count", "tile_ids")},
            wait_for=ctx.wait_for,
        )

    def trace_args(self, ctx) -> list:
        """The TILE_PARAMS arguments of trace.cl."""
        return [
            ctx.buffer("tile_count"),
            ctx.buffer("tile_ids"),
            np.int32(self.stage.tile_max),
            self.obj_inst,
        ]
