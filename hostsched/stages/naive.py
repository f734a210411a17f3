"""The ``naive`` stage: the whole frame per pixel in one kernel (kernels/naive.cl), the ladder's baseline.

It writes what ``trace`` and ``shade`` write together (depth, normal, id, steps and colour), with every effect
at full resolution over every object; parameters are those of the deferred stages, passed as their own
dataclasses (None where the effect is off), so the two paths run the same math.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.stages.ao import AOParams, directions
from hostsched.stages.common import KernelStage, f4, size_args, view_args
from hostsched.stages.shade import ShadeParams
from hostsched.stages.shadow import ShadowParams
from hostsched.stages.thickness import ThicknessParams
from hostsched.stages.trace import TraceParams

READS = ("scene",)
WRITES = ("depth", "normal", "id", "steps", "color")
MAX_LIGHTS = 8  # naive.cl NAIVE_MAX_LIGHTS: shadow factors per light are kept per lane until shading


@dataclass(frozen=True)
class NaiveParams:
    trace: TraceParams
    shade: ShadeParams
    shadow: ShadowParams | None = None
    ao: AOParams | None = None
    thickness: ThicknessParams | None = None


class Naive(KernelStage):
    name = "naive"

    def __init__(self, context: cl.Context, features: FeatureSet, generated: dict[str, str]):
        super().__init__(context, features, generated=generated)
        self._dirs: dict[tuple[int, float], cl.Buffer] = {}

    def _dir_buffer(self, n: int, angle: float) -> cl.Buffer:
        key = (n, angle)
        if key not in self._dirs:
            mf = cl.mem_flags
            self._dirs[key] = cl.Buffer(
                self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=directions(n, angle)
            )
        return self._dirs[key]

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        p: NaiveParams,
        tables: dict,
        obj_sss: cl.Buffer,
        obj_bias: cl.Buffer,
        out: dict,
        scene_args: list,
        wait_for=None,
    ) -> cl.Event:
        """``tables``: materials, obj_material, lights (buffers) and n_lights, as for shade."""
        if tables["n_lights"] > MAX_LIGHTS and p.shadow is not None:
            raise ValueError(f"naive: {tables['n_lights']} shadowing lights; at most {MAX_LIGHTS}")
        fp = cam.footprint
        tp, sh = p.trace, p.shade
        sw = p.shadow or ShadowParams()
        ao = p.ao or AOParams(taps=1, dirs=1)
        th = p.thickness or ThicknessParams()
        args = (
            *size_args(cam.width, cam.height), *view_args(cam),
            f4([tp.hit_epsilon * fp, tp.fallback_epsilon * fp, tp.far, tp.relax]), np.float32(tp.mesh_band * fp),
            f4([tp.normal_epsilon * fp, tp.normal_min, 0.0, 0.0]), np.int32(tp.max_steps), np.int32(tp.refine_arg),
            f4([sw.least_angle, sw.offset * fp, sw.margin, 0.0]), np.int32(sw.max_steps if p.shadow else 0),
            f4([ao.radius, ao.offset * fp, ao.strength, 0.0]), np.int32(ao.taps),
            self._dir_buffer(ao.dirs, ao.angle), np.int32(ao.dirs),
            f4([th.max_thickness, th.offset * fp, 0.0, 0.0]), np.int32(th.max_steps),
            f4([sh.ambient, sh.attenuation, sh.exposure, 0.0]), f4(sh.zenith), f4(sh.horizon), f4(sh.ground),
            tables["obj_material"], tables["materials"], tables["lights"], np.int32(tables["n_lights"]),
            obj_sss, obj_bias, out["depth"], out["normal"], out["id"], out["steps"], out["color"],
            *scene_args,
        )  # fmt: skip
        return self.launch(prof, queue, args, cam.width, cam.height, wait_for=wait_for)
