"""``accel.level = perbox`` and ``hybrid``: the renderer's trace pass as per-box dispatch
(hostsched/stages/trace_box.py); ``hybrid`` adds the world field (steps through empty space inside boxes, and
the shadows' open-air steps).

The G-buffer is the fullscreen trace's (up to the differences listed in that module); every later stage is
unchanged. ``trace_box.dispatch`` picks one launch over the whole work list or one launch per object.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from hostsched.stages.tile_cull import bounds_table
from hostsched.stages.trace_box import TraceBox, environment

from .accel import object_boxes, object_instances


class PerBoxLevel:
    """Per-box tracing for one renderer: bounds, the object-to-instance map and the programs, built once."""

    def __init__(self, renderer, dispatch: str = "list", env_fraction: float = 0.5):
        self.r = renderer
        sc = renderer.scene
        self.dispatch = dispatch
        self.env_fraction = env_fraction
        self.bounds = bounds_table(*object_boxes(sc, getattr(renderer, "fields", None), renderer.cam_origin))
        self.analytic = np.array([o.shape is not None for o in sc.objects] or [False], bool)
        inst = object_instances(sc)
        mf = cl.mem_flags
        self.obj_inst = cl.Buffer(renderer.device.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=inst)
        key64 = bool(renderer.device.profile.int64_atomics)
        self.stage = TraceBox(
            renderer.device.context, renderer.features, renderer.generated, key64, renderer.start_tile
        )

    def run(self, ctx) -> cl.Event:
        """The trace pass of the frame graph (reads scene, writes depth, normal, id, steps)."""
        r = self.r
        n = len(r.scene.objects)
        bounds = self.bounds[:n]
        env = environment(r._cam, bounds, self.analytic[:n], self.env_fraction)
        return self.stage.enqueue(
            r.profiler,
            ctx.queue,
            r._cam,
            r._tp,
            bounds,
            env,
            self.obj_inst,
            {k: ctx.buffer(k) for k in ("depth", "normal", "id", "steps")},
            r.scene_args,
            dispatch=self.dispatch,
            wait_for=ctx.wait_for,
            world_args=r.world.trace_args() if r.world is not None else (),
        )
