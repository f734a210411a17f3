"""The world field: a coarse conservative distance grid over the scene, updated incrementally.

Settings (clsdf/settings.py): ``world.resolution`` (cells along the grid's longest side), ``world.band``
(cells: values are clamped to it, and a move dirties the object's old and new bounds dilated by it),
``world.switch_cells`` (the tracer steps on the world field alone while a sample is at least this many cells),
``world.budget`` (cells recomputed per frame; the first build ignores it).

Data, owned here and kept across frames (not in the frame graph's pool):

- ``wdist`` : (nz, ny, nx) half, a lower bound of the scene distance at every point of each cell, clamped to
  the band (kernels/world_update.cl says how);
- ``wid`` : (nz, ny, nx) uint8, the one object within the band of a cell (0-253), 254 none, 255 ambiguous.

Exactness: a cell's value depends only on the current poses (and the anchor: world_update works in scene
space, relative to the renderer's anchor, not to the camera), and it can change only within band of an
object's old or new bounds, so recomputing the queued boxes reproduces a full rebuild bit for bit. Safety: a
queued box is invalidated (distance 0, below any switch distance) in the frame it is queued, so until
recomputed the tracer evaluates the scene there. A camera move changes nothing here but the grid corner the
tracer is given (:meth:`World.trace_args`); a new anchor re-queues the whole grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.features import FeatureSet
from hostsched.stages.world_update import WorldUpdate

ID_NONE = 254
ID_AMBIGUOUS = 255
UNBOUNDED = 1e30  # float32-safe stand-in for an infinite box (planes, infinite repetition)
Box = tuple[tuple[int, int, int], tuple[int, int, int]]  # (start xyz, size xyz) in cells


@dataclass(frozen=True)
class WorldGrid:
    """origin : world position of the corner of cell (0, 0, 0); cell : edge length; dims : (nx, ny, nz)."""

    origin: tuple[float, float, float]
    cell: float
    dims: tuple[int, int, int]

    @staticmethod
    def over(lo, hi, resolution: int, pad_cells: int = 1) -> WorldGrid:
        """A grid of cubic cells over the box ``[lo, hi]`` ((3,) float64), ``resolution`` cells along its
        longest side, padded by ``pad_cells`` on every side."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        cell = float(np.max(hi - lo)) / max(1, int(resolution))
        cell = cell if cell > 0 else 1.0
        dims = np.maximum(1, np.ceil((hi - lo) / cell).astype(int)) + 2 * pad_cells
        origin = lo - pad_cells * cell
        return WorldGrid(tuple(float(v) for v in origin), cell, tuple(int(v) for v in dims))

    @property
    def n(self) -> int:
        return int(np.prod(self.dims))

    def box_of(self, lo, hi, dilate: float) -> Box | None:
        """Cells whose centres lie within ``[lo - dilate, hi + dilate]``, widened by one cell against float
        rounding (recomputing a cell more is harmless), clipped to the grid; None when empty."""
        o = np.asarray(self.origin)
        lo = np.maximum(np.asarray(lo, np.float64) - dilate, o - self.cell)
        hi = np.minimum(np.asarray(hi, np.float64) + dilate, o + (np.asarray(self.dims) + 1) * self.cell)
        a = np.maximum(np.ceil((lo - o) / self.cell - 0.5).astype(int) - 1, 0)
        b = np.minimum(np.floor((hi - o) / self.cell - 0.5).astype(int) + 1, np.asarray(self.dims) - 1)
        if np.any(b < a):
            return None
        return tuple(int(v) for v in a), tuple(int(v) for v in b - a + 1)

    def whole(self) -> Box:
        return (0, 0, 0), self.dims

    def sample(self, dist: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Numpy twin of world_field.h: ``dist`` (nz, ny, nx), world points ``p`` (n, 3) -> (n,) float64,
        -1 outside the grid."""
        g = (np.asarray(p, np.float64) - np.asarray(self.origin)) / self.cell
        inside = np.all((g >= 0) & (g < np.asarray(self.dims)), axis=1)
        i = np.clip(np.floor(g).astype(int), 0, np.asarray(self.dims) - 1)
        return np.where(inside, dist[i[:, 2], i[:, 1], i[:, 0]].astype(np.float64), -1.0)


def object_table(lo: np.ndarray, hi: np.ndarray, cam: np.ndarray) -> np.ndarray:
    """world_update.cl's ``obox``: (3 max(n, 1), 4) float32 from world AABBs ``lo, hi`` (n, 3) float64.

    Boxes are rounded outwards and spheres up, so float32 never shrinks a bound; a non-finite box becomes
    the whole space (always evaluated, sphere radius UNBOUNDED)."""
    n = len(lo)
    t = np.zeros((max(n, 1), 3, 4), np.float32)
    for i in range(n):
        a, b = np.asarray(lo[i], np.float64) - cam, np.asarray(hi[i], np.float64) - cam
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            t[i, 0] = [-UNBOUNDED] * 3 + [UNBOUNDED]
            t[i, 1, :3] = UNBOUNDED
            continue
        c = 0.5 * (a + b)
        r = 0.5 * float(np.linalg.norm(b - a)) + 4e-7 * (np.abs(a).max() + np.abs(b).max()) + 1e-30
        t[i, 0, :3] = np.nextafter(a.astype(np.float32), np.float32(-np.inf))
        t[i, 0, 3] = np.nextafter(np.float32(r), np.float32(np.inf))
        t[i, 1, :3] = np.nextafter(b.astype(np.float32), np.float32(np.inf))
        t[i, 2, :3] = c
    return t.reshape(-1, 4)


class DirtyQueue:
    """Cells waiting to be recomputed, as a mask over the grid, drained in z order within a per-frame budget.

    A mask, not a list of boxes: overlapping moves (20 objects moving at once dirty boxes that overlap) would
    otherwise recompute the same cells once per box (perf/temporal: 4.7x the grid per frame at 20 moving
    objects), and under a binding budget the backlog could grow without bound; here a frame recomputes each
    dirty cell once and the backlog never exceeds the grid. Cells are handed out as boxes: per z slice, the
    rectangle bounding its dirty cells (recomputing a clean cell inside it is harmless: it gets the value it
    has), consecutive slices with the same rectangle merged into one box.
    """

    def __init__(self, dims: tuple[int, int, int]) -> None:
        nx, ny, nz = (int(v) for v in dims)
        self.dims = (nx, ny, nz)
        self.mask = np.zeros((nz, ny, nx), bool)
        self._rects: dict[int, tuple[int, int, int, int]] = {}  # z -> (x0, y0, x1, y1), inclusive

    def __len__(self) -> int:
        """Dirty cells (0 when drained)."""
        return int(np.count_nonzero(self.mask))

    def push(self, box: Box | None) -> None:
        if box is None:
            return
        (x, y, z), (nx, ny, nz) = box
        self.mask[z : z + nz, y : y + ny, x : x + nx] = True
        for zz in range(z, z + nz):
            r = self._rects.get(zz)
            x1, y1 = x + nx - 1, y + ny - 1
            self._rects[zz] = (
                (x, y, x1, y1) if r is None else (min(r[0], x), min(r[1], y), max(r[2], x1), max(r[3], y1))
            )

    def cells(self) -> int:
        return len(self)

    def take(self, budget: int | None) -> list[Box]:
        """Boxes with at most ``budget`` cells in all (None: everything), z slice by z slice; a slice's
        rectangle too big for what is left is taken row by row. At least one row is taken per call, even
        above the budget, so the queue always drains."""
        out: list[Box] = []
        left = budget
        for z in sorted(self._rects):
            if left is not None and left <= 0:
                break
            x0, y0, x1, y1 = self._rects[z]
            w, h = x1 - x0 + 1, y1 - y0 + 1
            if left is None or w * h <= left:
                rows = h
            else:
                rows = left // w
                if rows < 1:
                    if out:
                        break
                    rows = 1
            out.append(((x0, y0, z), (w, rows, 1)))
            self.mask[z, y0 : y0 + rows, x0 : x1 + 1] = False
            if rows == h:
                del self._rects[z]
            else:
                self._rects[z] = (x0, y0 + rows, x1, y1)
            if left is not None:
                left -= w * rows
        return _merge_slices(out)


def _merge_slices(boxes: list[Box]) -> list[Box]:
    """Consecutive one-slice boxes with the same rectangle as one box (fewer launches)."""
    out: list[Box] = []
    for b in boxes:
        if out:
            (x, y, z), (nx, ny, nz) = out[-1]
            (bx, by, bz), (bnx, bny, bnz) = b
            if (bx, by, bnx, bny) == (x, y, nx, ny) and bz == z + nz:
                out[-1] = ((x, y, z), (nx, ny, nz + bnz))
                continue
        out.append(b)
    return out


class World:
    """The world field of one scene: device buffers, the dirty queue, and the per-frame update.

    Parameters
    ----------
    context, features, generated : as for every stage (the scene's build keys and generated code)
    grid : the grid, fixed for the World's life (objects may leave it: outside, the tracer is exact)
    obj_inst : (n,) int32, instance record of each mesh object, -1 for analytic ones
    band_cells, switch_cells : clamp/dilation and tracer switch distance, in cells
    budget : cells recomputed per frame after the first build
    """

    def __init__(
        self,
        context: cl.Context,
        features: FeatureSet,
        generated: dict[str, str],
        grid: WorldGrid,
        obj_inst: np.ndarray,
        band_cells: float = 8.0,
        switch_cells: float = 2.0,
        budget: int = 1 << 18,
    ):
        self.ctx, self.features, self.grid = context, features, grid
        self.band = float(band_cells) * grid.cell
        self.switch = float(switch_cells) * grid.cell
        # Float noise of the kernel's anchor-relative centres and of the tracer's camera-relative cell lookup.
        self.offset = 1e-3 * grid.cell
        self.budget = int(budget)
        self.stage = WorldUpdate(context, features, generated)
        self.generated = generated
        mf = cl.mem_flags
        self.wdist = cl.Buffer(context, mf.READ_WRITE, 2 * grid.n)
        self.wid = cl.Buffer(context, mf.READ_WRITE, grid.n)
        inst = np.asarray(obj_inst, np.int32).reshape(-1)
        self.obj_inst = cl.Buffer(
            context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=inst if inst.size else np.full(1, -1, np.int32)
        )
        self.queue = DirtyQueue(grid.dims)
        self._fresh: list[Box] = []  # queued since the last frame: invalidated at its start
        self._lo = self._hi = self._poses = self._cam = None
        self._first = True
        self.obox: cl.Buffer | None = None

    # -- what changed --------------------------------------------------------------------------------------
    def sync(
        self,
        lo: np.ndarray,
        hi: np.ndarray,
        poses: np.ndarray,
        anchor: np.ndarray,
        generated: dict[str, str] | None = None,
    ) -> None:
        """The scene as it is now: world AABBs ``lo, hi`` (n, 3) float64, ``poses`` (n, k) float64 (anything
        that changes when an object moves: position, rotation, scale), the anchor (3,) float64 (the origin of the
        generated literals and of the instances: scene space).
        Queues what changed; a new ``generated`` rebuilds the program (analytic poses that have never moved are literals in it)."""
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        poses, cam = np.asarray(poses, np.float64), np.asarray(anchor, np.float64)
        if generated is not None and generated != self.generated:
            self.generated = generated
            self.stage = WorldUpdate(self.ctx, self.features, generated)
        if (
            self._poses is None
            or self._cam is None
            or not np.array_equal(cam, self._cam)
            or poses.shape != self._poses.shape
        ):
            self._enqueue(self.grid.whole())
        else:
            dil = self.band + 0.8660254 * self.grid.cell
            for i in np.flatnonzero(np.any(poses != self._poses, axis=1)):
                a = np.minimum(lo[i], self._lo[i])
                b = np.maximum(hi[i], self._hi[i])
                if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
                    self._enqueue(self.grid.whole())  # an unbounded object reaches every cell
                    break
                self._enqueue(self.grid.box_of(a, b, dil))
        self._lo, self._hi, self._poses, self._cam = lo, hi, poses, cam
        tab = object_table(lo, hi, cam)
        self.obox = cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=tab)

    def _enqueue(self, box: Box | None) -> None:
        if box is not None:
            self.queue.push(box)
            self._fresh.append(box)

    # -- per frame -------------------------------------------------------------------------------------------
    def grid_rel(self, origin: np.ndarray | None = None) -> np.ndarray:
        """(4,) float32: corner of cell (0, 0, 0) relative to ``origin`` (default the anchor) and the cell size."""
        o = np.asarray(self.grid.origin, np.float64) - (self._cam if origin is None else origin)
        return np.array([*o, self.grid.cell], np.float32)

    def frame(self, prof, queue: cl.CommandQueue, scene_args: list, wait_for=None, budget: int | None = -1):
        """Invalidate the boxes queued since the last frame, then recompute queued cells within the budget
        (``-1``: the World's budget, unlimited for the first build; None: everything). Returns the last event,
        or None when there was nothing to do."""
        ev = None
        waits = wait_for
        for box in self._fresh:
            ev = self.stage.invalidate(prof, queue, self.grid.dims, box, self.wdist, self.wid, wait_for=waits)
            waits = [ev]
        self._fresh = []
        if budget == -1:
            budget = None if self._first else self.budget
        self._first = False
        g = self.grid_rel()
        for box in self.queue.take(budget):
            ev = self.stage.update(
                prof,
                queue,
                g,
                self.grid.dims,
                box,
                self.band,
                self.offset,
                self.obox,
                self.obj_inst,
                self.wdist,
                self.wid,
                scene_args,
                wait_for=waits,
            )
            waits = [ev]
        return ev

    def trace_args(self, camera: np.ndarray | None = None) -> list:
        """WORLD_PARAMS of trace.cl (world_field.h); ``camera`` (3,) float64 is where the tracer's rays start
        (default the anchor): the tracer works in camera space."""
        d = np.zeros(4, np.int32)
        d[:3] = self.grid.dims
        return [self.wdist, self.grid_rel(camera), d, np.float32(self.switch)]

    def read(self, queue: cl.CommandQueue) -> tuple[np.ndarray, np.ndarray]:
        """(nz, ny, nx) float32 distances and uint8 IDs, read back (blocking)."""
        nx, ny, nz = self.grid.dims
        dist = np.empty((nz, ny, nx), np.float16)
        ids = np.empty((nz, ny, nx), np.uint8)
        cl.enqueue_copy(queue, dist, self.wdist)
        cl.enqueue_copy(queue, ids, self.wid)
        queue.finish()
        return dist.astype(np.float32), ids
