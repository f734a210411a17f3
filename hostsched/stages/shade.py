"""The ``shade`` stage: Blinn-Phong, sky, attenuation and the deferred factors (kernels/shade.cl)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.program import CACHE, build

from .common import f4, grid2d, local_for

READS = ("depth", "normal", "id")
WRITES = ("color",)

MATERIAL_DTYPE = np.dtype(
    [
        ("albedo_ks", np.float32, 4),
        ("spec_sss", np.float32, 4),
        ("sss_color_power", np.float32, 4),
        ("sss_scale", np.float32, 4),
    ]
)
LIGHT_DTYPE = np.dtype([("pos_radius", np.float32, 4), ("color_shadow", np.float32, 4)])


@dataclass(frozen=True)
class ShadeParams:
    ambient: float = 0.2
    attenuation: float = 0.0005
    exposure: float = 1.0
    zenith: tuple = (0.35, 0.5, 0.8)
    horizon: tuple = (0.75, 0.8, 0.9)
    ground: tuple = (0.3, 0.28, 0.25)


class Shade:
    name = "shade"

    def __init__(self, context: cl.Context, features: FeatureSet):
        # Shading is one pixel per work-item everywhere: it has no loop for packets to help.
        self.features = features.with_(pw=1)
        self.program = build(context, "shade", self.features.options())
        self.kernel = CACHE.kernel(self.program, "shade")
        self.local = local_for(context, 1)

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        p: ShadeParams,
        gb: dict,
        tables: dict,
        factors: dict,
        out: cl.Buffer,
        wait_for=None,
    ) -> cl.Event:
        self.kernel.set_args(
            np.int32(cam.width),
            np.int32(cam.height),
            cam.right,
            cam.up,
            cam.fwd,
            f4([cam.jitter[0], cam.jitter[1], 0.0, 0.0]),
            f4([p.ambient, p.attenuation, p.exposure, 0.0]),
            f4(p.zenith),
            f4(p.horizon),
            f4(p.ground),
            gb["depth"],
            gb["normal"],
            gb["id"],
            tables["obj_material"],
            tables["materials"],
            tables["lights"],
            np.int32(tables["n_lights"]),
            factors["shadow"],
            factors["ao"],
            factors["thickness"],
            out,
        )
        gsize = grid2d(cam.width, cam.height, (1, 1), self.local)
        return prof.kernel(
            queue, self.kernel, gsize, self.local, name="shade", stage="shade", wait_for=wait_for
        )
