"""The ``thickness`` stage: SSS thickness along the view ray, for materials with sss (kernels/thickness.cl).

Output is (H, W) uchar, 255 * min(thickness / max_thickness, 1); shade scales it back with the material's
``sss_scale.y`` (which the renderer sets to ``max_thickness``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.stages.common import KernelStage, f4, size_args, view_args

READS = ("depth", "id")
WRITES = ("thickness",)


@dataclass(frozen=True)
class ThicknessParams:
    """max_thickness in scene units (saturates there); max_steps of the inner march; offset: start past the
    hit, in pixel footprints at the hit's distance."""

    max_thickness: float = 4.0
    max_steps: int = 32
    offset: float = 1.0
    cull: bool = True  # per-packet object lists (lossless: kernels/thickness.cl)


class Thickness(KernelStage):
    name = "thickness"

    def __init__(self, context: cl.Context, features: FeatureSet, generated: dict[str, str]):
        super().__init__(context, features, generated=generated)

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        p: ThicknessParams,
        gb: dict,
        obj_sss: cl.Buffer,
        obj_bias: cl.Buffer,
        obox: cl.Buffer,
        obj_inst: cl.Buffer,
        out: cl.Buffer,
        scene_args: list,
        wait_for=None,
    ) -> cl.Event:
        """``gb``: depth and id; ``obj_sss``: (n_objects,) uchar, 1 where the object's material has sss;
        ``obox``: (n_objects, 2) float4 camera-relative bounds (light_cull.bounds_table); ``obj_inst``:
        (n_objects,) int32 mesh instance record per object, -1 for analytic ones."""
        args = (
            *size_args(cam.width, cam.height),
            *view_args(cam),
            f4([p.max_thickness, p.offset * cam.footprint, 0.0, 0.0]),
            np.int32(p.max_steps),
            gb["depth"],
            gb["id"],
            obj_sss,
            obj_bias,
            obox,
            obj_inst,
            np.int32(p.cull),
            out,
            *scene_args,
        )
        return self.launch(prof, queue, args, cam.width, cam.height, wait_for=wait_for)
