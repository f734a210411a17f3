"""The ``shade`` stage: Blinn-Phong, sky, attenuation and the deferred factors (kernels/shade.cl)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.stages.common import KernelStage, f4, size_args, view_args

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


class Shade(KernelStage):
    name = "shade"

    def __init__(self, context: cl.Context, features: FeatureSet):
        # One pixel per work-item on GPUs (PW 1, shade.cl); on packet devices the packet form alone
        # (shade_packet.cl, one TILE_W x TILE_H tile per work-item): PoCL does not vectorize the one-pixel
        # kernel across work-items (its loop over the lights), and Intel's vectorizer masks each of its
        # branches. Room 640x360: perf/README.md, "Shading and upsampling in packets".
        if features.pw > 1:
            super().__init__(context, features, source="shade_packet", kernels=("shade_packet",))
        else:
            super().__init__(context, features, pw=1)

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
        args = (
            *size_args(cam.width, cam.height),
            *view_args(cam),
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
        return self.launch(prof, queue, args, cam.width, cam.height, wait_for=wait_for)
