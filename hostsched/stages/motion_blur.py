"""The ``motion_blur`` stage: motion blur from the velocity buffer (kernels/motion_blur.cl).

``shutter`` is the exposure in frames (0.5: a 180-degree shutter), centred on the frame; ``samples`` time
samples per pixel; ``tile`` the tile size in pixels of the velocity maxima, which also caps a blur at
``2 * tile`` pixels.

Frame-graph resources (:meth:`MotionBlur.add_passes`): ``mb_tiles`` (ceil(H / tile), ceil(W / tile), 2)
float32, transient.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.features import FeatureSet
from hostsched.graph import FrameGraph
from hostsched.stages.common import KernelStage, f4, size_args


@dataclass(frozen=True)
class MotionBlurParams:
    shutter: float = 0.5
    samples: int = 16
    tile: int = 16


class MotionBlur(KernelStage):
    name = "motion_blur"

    def __init__(
        self, context: cl.Context, features: FeatureSet, params: MotionBlurParams = MotionBlurParams()
    ):
        if not (params.samples >= 1 and params.tile >= 1 and params.shutter >= 0.0):
            raise ValueError(f"motion blur parameters {params}: samples and tile must be >= 1, shutter >= 0")
        self.params = params
        super().__init__(context, features, kernels=("motion_blur", "mb_tile_max"), pw=1, clsdf_builtins=0)
        self.k_tiles, self.k_blur = self.kernels["mb_tile_max"], self.kernel

    def tiles(self, width: int, height: int) -> tuple[int, int]:
        """(tiles across, tiles down)."""
        t = self.params.tile
        return (width + t - 1) // t, (height + t - 1) // t

    def add_passes(self, g: FrameGraph, width: int, height: int, color_in: str, color_out: str, prof) -> None:
        """Declare ``mb_tiles`` and the ``motion_blur`` pass (``color_in``, ``velocity``, ``depth`` and
        ``color_out`` are the caller's)."""
        tw, th = self.tiles(width, height)
        g.resource("mb_tiles", "float32", (th, tw, 2))

        def tiles(ctx) -> cl.Event:
            return self.enqueue_tiles(
                prof,
                ctx.queue,
                width,
                height,
                ctx.buffer("velocity"),
                ctx.buffer("mb_tiles"),
                wait_for=ctx.wait_for,
            )

        def blur(ctx) -> cl.Event:
            return self.enqueue_blur(
                prof,
                ctx.queue,
                width,
                height,
                ctx.buffer(color_in),
                ctx.buffer("velocity"),
                ctx.buffer("depth"),
                ctx.buffer("mb_tiles"),
                ctx.buffer(color_out),
                wait_for=ctx.wait_for,
            )

        g.add_pass("mb_tiles", reads=("velocity",), writes=("mb_tiles",), run=tiles)
        g.add_pass(
            "motion_blur", reads=(color_in, "velocity", "depth", "mb_tiles"), writes=(color_out,), run=blur
        )

    def enqueue_tiles(
        self, prof, queue, width: int, height: int, vel: cl.Buffer, tiles: cl.Buffer, wait_for=None
    ) -> cl.Event:
        tw, th = self.tiles(width, height)
        args = (*size_args(width, height), np.int32(self.params.tile), vel, tiles, np.int32(tw), np.int32(th))
        return self.launch(
            prof, queue, args, tw, th, kernel=self.k_tiles, name="mb_tile_max", wait_for=wait_for
        )

    def enqueue_blur(
        self,
        prof,
        queue,
        width: int,
        height: int,
        color: cl.Buffer,
        vel: cl.Buffer,
        depth: cl.Buffer,
        tiles: cl.Buffer,
        out: cl.Buffer,
        wait_for=None,
    ) -> cl.Event:
        """color, out: (H, W, 4) float32; vel: (H, W, 2) float32; depth: (H, W) float32; tiles: mb_tiles."""
        p = self.params
        tw, th = self.tiles(width, height)
        args = (
            *size_args(width, height),
            f4([p.shutter, p.samples, p.tile, 0.0]),
            color,
            vel,
            depth,
            tiles,
            np.int32(tw),
            np.int32(th),
            out,
        )
        return self.launch(prof, queue, args, width, height, wait_for=wait_for)
