"""The ``shadow`` stage: soft shadows toward each point light at 1/divisor resolution (kernels/shadow.cl).

One launch per shadowing light writes that light's plane of an (n_lights, lh, lw) uchar buffer (255 lit).
Parameters are run-time arguments: changing k, steps or offsets never rebuilds the program.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.program import CACHE, build
from hostsched.stages.common import f4, grid2d, local_for, tile_of
from hostsched.stages.light_cull import cells, cull_options

READS = ("depth", "normal", "id", "shadow_lists")
WRITES = ("shadow_lo",)
DIVISORS = (1, 2, 4)


@dataclass(frozen=True)
class ShadowParams:
    """k: penumbra parameter (larger is harder); divisor: 1, 2 or 4; max_steps per shadow ray;
    offset: start offset along the normal in pixel footprints at the hit's distance."""

    k: float = 8.0
    divisor: int = 2
    max_steps: int = 64
    offset: float = 1.0

    @property
    def margin(self) -> float:
        """Step clamp per unit distance to the light (shadow.cl): 2 / k never darkens a lit point."""
        return 2.0 / self.k


def low_size(width: int, height: int, divisor: int) -> tuple[int, int]:
    """(lw, lh): the resolution of a stage at ``divisor`` (rounded up, so every pixel has a sample)."""
    return (width + divisor - 1) // divisor, (height + divisor - 1) // divisor


class Shadow:
    name = "shadow"

    def __init__(self, context: cl.Context, features: FeatureSet, generated: dict[str, str]):
        self.features = features
        self.program = build(context, "shadow", features.options() + cull_options(), generated)
        self.kernel = CACHE.kernel(self.program, "shadow")
        self.tile = tile_of(features.pw)
        self.local = local_for(context, features.pw)

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        p: ShadowParams,
        light_pos,
        plane: int,
        gb: dict,
        obj_bias: cl.Buffer,
        lists: cl.Buffer | None,
        dummy: cl.Buffer,
        out: cl.Buffer,
        scene_args: list,
        wait_for=None,
        world_args: list | tuple = (),
        objects: tuple[cl.Buffer, cl.Buffer] | None = None,
        packet_lists: bool = False,
    ) -> cl.Event:
        """Enqueue light ``plane`` (camera-relative position ``light_pos``, (3,) floats) into ``out``.

        ``gb`` holds depth, normal, id; ``lists`` every light's cull lists (this one's plane is used), or None
        to use every object; ``world_args`` the world field's WORLD_PARAMS (hostsched/world.py
        ``World.trace_args``) in a WORLD_FIELD build, nothing otherwise; ``objects`` (object bounds,
        instance records) are what a CULL_PACKET build (more than 255 objects) needs; with ``packet_lists`` it
        lists the objects per packet (packet_cull.h).
        """
        if p.divisor not in DIVISORS:
            raise ValueError(f"shadow divisor {p.divisor}; expected one of 1, 2, 4")
        lw, lh = low_size(cam.width, cam.height, p.divisor)
        cw, ch = cells(cam.width, cam.height)
        self.kernel.set_args(
            np.int32(cam.width),
            np.int32(cam.height),
            np.int32(lw),
            np.int32(lh),
            np.int32(p.divisor),
            cam.right,
            cam.up,
            cam.fwd,
            f4([cam.jitter[0], cam.jitter[1], 0.0, 0.0]),
            f4([p.k, p.offset * cam.footprint, p.margin, 0.0]),
            np.int32(p.max_steps),
            f4(light_pos),
            np.int32(plane),
            gb["depth"],
            gb["normal"],
            gb["id"],
            obj_bias,
            lists if lists is not None else dummy,
            np.int32(cw),
            np.int32(ch),
            np.int32(lists is not None or packet_lists),
            *(objects if objects is not None else (dummy, dummy)),
            out,
            *scene_args,
            *world_args,
        )
        gsize = grid2d(lw, lh, self.tile, self.local)
        return prof.kernel(
            queue, self.kernel, gsize, self.local, name=f"shadow[{plane}]", stage="shadow", wait_for=wait_for
        )
