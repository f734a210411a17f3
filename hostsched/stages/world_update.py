"""The ``world_update`` stage: recompute boxes of world-field cells (kernels/world_update.cl).

The world field itself (grid, buffers, the dirty queue and the per-frame budget) is managed by
:class:`hostsched.world.World`; this module only builds the program and enqueues its two kernels over one
box of cells: ``update`` (recompute) and ``invalidate`` (distance 0 and an ambiguous ID until recomputed).
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from hostsched.features import FeatureSet
from hostsched.stages.common import KernelStage, pad

READS = ("scene",)
WRITES = ("world",)
LOCAL = 64


def _i4(v) -> np.ndarray:
    a = np.zeros(4, np.int32)
    a[:3] = np.asarray(v, np.int64)[:3]
    return a


class WorldUpdate(KernelStage):
    name = "world_update"

    def __init__(self, context: cl.Context, features: FeatureSet, generated: dict[str, str]):
        super().__init__(context, features, kernels=("world_update", "world_invalidate"), generated=generated)
        self.k_update, self.k_invalidate = self.kernels["world_update"], self.kernels["world_invalidate"]

    def update(
        self,
        prof,
        queue: cl.CommandQueue,
        grid: np.ndarray,
        dims,
        box,
        band: float,
        offset: float,
        obox: cl.Buffer,
        obj_inst: cl.Buffer,
        wdist: cl.Buffer,
        wid: cl.Buffer,
        scene_args: list,
        wait_for=None,
    ) -> cl.Event:
        """Recompute the cells ``box = ((x0, y0, z0), (nx, ny, nz))``.

        grid : (4,) float32, camera-relative corner of cell (0, 0, 0) and the cell size
        dims : (nx, ny, nz) of the whole grid; band and offset in scene units
        """
        start, size = box
        n = int(np.prod(size))
        pw = self.features.pw
        self.k_update.set_args(
            grid,
            _i4(dims),
            _i4(start),
            _i4(size),
            np.float32(band),
            np.float32(offset),
            obox,
            obj_inst,
            wdist,
            wid,
            *scene_args,
        )
        gs = pad((n + pw - 1) // pw, LOCAL)
        return prof.kernel(
            queue,
            self.k_update,
            (gs,),
            (LOCAL,),
            name="world_update",
            stage="world_update",
            wait_for=wait_for,
        )

    def invalidate(
        self, prof, queue: cl.CommandQueue, dims, box, wdist: cl.Buffer, wid: cl.Buffer, wait_for=None
    ) -> cl.Event:
        start, size = box
        n = int(np.prod(size))
        self.k_invalidate.set_args(_i4(dims), _i4(start), _i4(size), wdist, wid)
        return prof.kernel(
            queue,
            self.k_invalidate,
            (pad(n, LOCAL),),
            (LOCAL,),
            name="world_invalidate",
            stage="world_update",
            wait_for=wait_for,
        )
