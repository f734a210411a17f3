"""The ``ao`` stage: ambient occlusion from several directions around the normal (kernels/ao.cl).

Taps are at distances in scene units (``radius``), not the unit-scene constants of shader demos. The tap
directions are a table made once per (dirs, angle): the normal and ``dirs - 1`` directions tilted by ``angle``
degrees at even azimuths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.stages.common import KernelStage, f4, size_args, view_args
from hostsched.stages.light_cull import cells, cull_options
from hostsched.stages.shadow import DIVISORS, low_size

READS = ("depth", "normal", "id", "ao_lists")
WRITES = ("ao_lo",)


@dataclass(frozen=True)
class AOParams:
    """divisor: 1, 2 or 4; taps per direction; dirs: directions (the normal plus dirs - 1 tilted ones);
    radius: farthest tap in scene units; strength: scale of the occlusion; offset: start offset along the
    normal in pixel footprints at the hit's distance; angle: tilt of the side directions, degrees."""

    divisor: int = 4
    taps: int = 4
    dirs: int = 5
    radius: float = 1.0
    strength: float = 1.0
    offset: float = 1.0
    angle: float = 50.0


def directions(n: int, angle_deg: float) -> np.ndarray:
    """(n, 4) float32 tangent-space unit directions: +z (the normal), then n - 1 tilted by ``angle_deg``."""
    a = math.radians(angle_deg)
    d = np.zeros((n, 4), np.float32)
    d[0, 2] = 1.0
    for j in range(1, n):
        phi = 2.0 * math.pi * (j - 1) / (n - 1)
        d[j, :3] = [math.sin(a) * math.cos(phi), math.sin(a) * math.sin(phi), math.cos(a)]
    return d


class AO(KernelStage):
    name = "ao"

    def __init__(self, context: cl.Context, features: FeatureSet, generated: dict[str, str]):
        super().__init__(context, features, generated=generated, options=cull_options())
        self._dirs: dict[tuple[int, float], cl.Buffer] = {}

    def _dir_buffer(self, n: int, angle: float) -> cl.Buffer:
        key = (n, angle)
        buf = self._dirs.get(key)
        if buf is None:
            mf = cl.mem_flags
            buf = self._dirs[key] = cl.Buffer(
                self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=directions(n, angle)
            )
        return buf

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        p: AOParams,
        gb: dict,
        obj_bias: cl.Buffer,
        lists: cl.Buffer | None,
        dummy: cl.Buffer,
        out: cl.Buffer,
        scene_args: list,
        wait_for=None,
        objects: tuple[cl.Buffer, cl.Buffer] | None = None,
        packet_lists: bool = False,
    ) -> cl.Event:
        """Enqueue AO into ``out`` ((lh, lw) uchar); ``lists`` the AO cull lists, or None for every object;
        ``objects`` (object bounds, instance records) are what a CULL_PACKET build (more than 255 objects)
        needs; with ``packet_lists`` it lists the objects per packet (packet_cull.h)."""
        if p.divisor not in DIVISORS:
            raise ValueError(f"ao divisor {p.divisor}; expected one of 1, 2, 4")
        lw, lh = low_size(cam.width, cam.height, p.divisor)
        cw, _ = cells(cam.width, cam.height)
        args = (
            *size_args(cam.width, cam.height),
            np.int32(lw),
            np.int32(lh),
            np.int32(p.divisor),
            *view_args(cam),
            f4([p.radius, p.offset * cam.footprint, p.strength, 0.0]),
            np.int32(p.taps),
            self._dir_buffer(p.dirs, p.angle),
            np.int32(p.dirs),
            gb["depth"],
            gb["normal"],
            gb["id"],
            obj_bias,
            lists if lists is not None else dummy,
            np.int32(cw),
            np.int32(lists is not None or packet_lists),
            *(objects if objects is not None else (dummy, dummy)),
            out,
            *scene_args,
        )
        return self.launch(prof, queue, args, lw, lh, wait_for=wait_for)
