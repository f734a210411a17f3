"""The ``shadow`` stage: the visible fraction of each sphere light at 1/divisor resolution (kernels/shadow.cl).

One launch per shadowing light writes that light's plane of an (n_lights, lh, lw) uchar buffer (255 lit). The
penumbra follows each light's radius and distance (kernels/include/penumbra.h); a light of radius 0 casts a
hard shadow. Parameters are run-time arguments: changing a radius, steps or offsets never rebuilds the program.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.stages.common import KernelStage, f4, size_args, view_args
from hostsched.stages.light_cull import cells, cull_options

READS = ("depth", "normal", "id", "shadow_lists")
WRITES = ("shadow_lo",)
DIVISORS = (1, 2, 4)
# Step clamp per unit distance to the light (shadow.cl): lossless light culling, and the largest angular radius
# (radians, 14 degrees) whose whole penumbra the march sees. 0.25 is what the penumbra parameter k = 8 of before
# gave (2 / k), so the cull lists are those of before.
MARGIN = 0.25
# The least angular radius of a light (radians): what a light of radius 0 gets, a hard shadow. Its edge is
# 2e-4 D wide on a surface D behind the blocker (0.7 px at 3840x2160 and 60 degrees where D is the camera's
# distance), and a wall of thickness w still hides the light from a ray that crosses it up to 5,000 w away
# (x >= -w / (2 a s), penumbra.h).
LEAST_ANGLE = 1e-4


@dataclass(frozen=True)
class ShadowParams:
    """divisor: 1, 2 or 4; max_steps per shadow ray; offset: start offset along the normal in pixel
    footprints at the hit's distance. The penumbra is each light's own (its radius)."""

    divisor: int = 2
    max_steps: int = 64
    offset: float = 1.0

    @property
    def margin(self) -> float:
        """Step clamp per unit distance to the light (shadow.cl, :data:`MARGIN`)."""
        return MARGIN

    @property
    def least_angle(self) -> float:
        """The least angular radius of a light (radians, :data:`LEAST_ANGLE`): a hard shadow's."""
        return LEAST_ANGLE


def low_size(width: int, height: int, divisor: int) -> tuple[int, int]:
    """(lw, lh): the resolution of a stage at ``divisor`` (rounded up, so every pixel has a sample)."""
    return (width + divisor - 1) // divisor, (height + divisor - 1) // divisor


class Shadow(KernelStage):
    name = "shadow"

    def __init__(self, context: cl.Context, features: FeatureSet, generated: dict[str, str]):
        super().__init__(context, features, generated=generated, options=cull_options())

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
        """Enqueue light ``plane`` into ``out``: ``light_pos`` its camera-relative position and radius, (4,)
        floats (a (3,) position is a light of radius 0).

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
        args = (
            *size_args(cam.width, cam.height),
            np.int32(lw),
            np.int32(lh),
            np.int32(p.divisor),
            *view_args(cam),
            f4([p.least_angle, p.offset * cam.footprint, p.margin, 0.0]),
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
        return self.launch(prof, queue, args, lw, lh, name=f"shadow[{plane}]", wait_for=wait_for)
