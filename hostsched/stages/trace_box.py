"""The ``trace_box`` stage: per-box dispatch, the compute form of rasterized sphere tracing (trace_box.cl).

A frame runs, in order on one queue:

1. the environment pass: ``trace.cl`` built with TILE_CULL over a constant list, the environment objects
   (analytic objects that are unbounded, hold the camera, or cover most of the screen: :func:`environment`),
   which writes the whole G-buffer;
2. ``box_seed``: a packed (depth, ID) key per pixel from that G-buffer;
3. ``trace_box`` over the work list (:func:`work_list`: every other object's 8x8 tiles, objects front to
   back), one launch (``dispatch="list"``) or one per object over its own tiles (``dispatch="object"``);
4. ``box_resolve``: depth, ID and normal of the box object that won each pixel.

The result is the fullscreen ``trace`` G-buffer up to what per-object tracing changes (tests/stages/
test_trace_box.py): depth within the hit band, the same IDs but for ties, and normals of the winning object
alone (the union's gradient differs within a normal step of a contact between objects).

Boxes are the objects' oriented bounding boxes, camera-relative (BOUNDS_DTYPE of tile_cull.py), widened here
by the hit tolerance at their far side: a fullscreen hit may lie up to ``hit_epsilon`` footprints times ``t``
outside the surface, so also outside the tight box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.stages.common import KernelStage, f4, pad, size_args, view_args
from hostsched.stages.tile_cull import TILE, tiles_of
from hostsched.stages.trace import Trace, TraceParams

DISPATCHES = ("list", "object")
KEY_FAR64 = np.uint64(0xFFFFFFFFFFFFFFFF)
KEY_FAR32 = np.uint32(0xFFFFFFFF)


@dataclass(frozen=True)
class WorkList:
    """The frame's per-box work.

    items : (m, 2) int32, (object, tile) with tile = ty * tiles_w + tx, grouped by object, front to back
    ranges : (object, first item, item count) per object with work, in the same order
    """

    items: np.ndarray
    ranges: tuple[tuple[int, int, int], ...]


def widen(bounds: np.ndarray, hit_tol: float) -> np.ndarray:
    """Boxes grown by the hit band at their far side: ``hit_tol`` (hit epsilon times footprint, per unit t).

    Parameters
    ----------
    bounds : (n,) BOUNDS_DTYPE, camera-relative; a negative sphere radius marks an unbounded object
    hit_tol : float, the hit test's ``d < hit_tol * t``

    Returns
    -------
    (n,) BOUNDS_DTYPE, a copy; an unbounded entry becomes an axis-aligned box of half extent 1e30 (its
    slabs give t from 0 to infinity; the kernel clips t to the far plane).
    """
    out = bounds.copy()
    for b in out:
        if b["sphere"][3] < 0:
            b["center"] = 0.0
            b["axis"] = np.hstack([np.eye(3), np.full((3, 1), 1e30)])
            continue
        far = float(np.linalg.norm(b["center"][:3])) + float(b["sphere"][3])
        grow = hit_tol * far * 1.01 + 1e-6 * far  # 1%, and float32 ulps of t, so rounding never shrinks it
        b["axis"][:, 3] += grow
        b["sphere"][3] += grow * np.sqrt(3.0)
    return out


def _box_arrays(bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """centers (n, 3), axes (n, 3, 3), halves (n, 3) float64 and a bounded mask (n,) bool."""
    c = bounds["center"][:, :3].astype(np.float64)
    a = bounds["axis"][:, :, :3].astype(np.float64)
    h = bounds["axis"][:, :, 3].astype(np.float64)
    return c, a, h, bounds["sphere"][:, 3] >= 0


def box_distance(bounds: np.ndarray) -> np.ndarray:
    """(n,) float64 distance from the camera (the origin) to each box, 0 inside, inf when unbounded."""
    c, a, h, ok = _box_arrays(bounds)
    local = np.einsum("nkj,nj->nk", a, -c)
    q = np.maximum(np.abs(local) - h, 0.0)
    return np.where(ok, np.linalg.norm(q, axis=1), np.inf)


def screen_rects(cam: CameraFrame, bounds: np.ndarray) -> np.ndarray:
    """Pixel rectangles that hold every ray meeting each box, clipped to the image.

    Returns
    -------
    (n, 4) int64 x0, y0, x1, y1 (inclusive); x1 < x0 for a box no ray meets. A box that reaches behind the
    camera plane gets the whole image (its projection is unbounded); unbounded objects too.
    """
    c, a, h, ok = _box_arrays(bounds)
    n = len(bounds)
    r, u, f = (np.asarray(v[:3], np.float64) for v in (cam.right, cam.up, cam.fwd))
    rn, un = np.linalg.norm(r), np.linalg.norm(u)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64)
    corners = c[:, None, :] + np.einsum("mk,nk,nkj->nmj", signs, h, a)  # (n, 8, 3)
    z = corners @ f
    out = np.empty((n, 4), np.int64)
    out[:] = (0, 0, cam.width - 1, cam.height - 1)
    behind = np.all(z <= 0.0, axis=1)
    front = np.all(z > 1e-6 * np.maximum(np.abs(corners).max(axis=(1, 2)), 1e-30)[:, None], axis=1) & ok
    zf = np.where(front[:, None], z, 1.0)
    sx = (corners @ r) / (rn * rn) / zf  # screen coordinates in [-1, 1] at the image edges
    sy = (corners @ u) / (un * un) / zf
    px = (sx + 1.0) * 0.5 * cam.width - 0.5 - cam.jitter[0]  # the pixel whose ray goes through the point
    py = (1.0 - sy) * 0.5 * cam.height - 0.5 - cam.jitter[1]
    # One pixel more on each side: rays are at pixel centres, the box may reach between two of them.
    x0, x1 = np.floor(px.min(1)) - 1, np.ceil(px.max(1)) + 1
    y0, y1 = np.floor(py.min(1)) - 1, np.ceil(py.max(1)) + 1
    fr = front
    out[fr, 0] = np.clip(x0[fr], 0, cam.width - 1)
    out[fr, 2] = np.clip(x1[fr], -1, cam.width - 1)
    out[fr, 1] = np.clip(y0[fr], 0, cam.height - 1)
    out[fr, 3] = np.clip(y1[fr], -1, cam.height - 1)
    off = fr & ((x1 < 0) | (y1 < 0) | (x0 > cam.width - 1) | (y0 > cam.height - 1))
    out[(behind & ok) | off] = (0, 0, -1, -1)
    return out


def environment(
    cam: CameraFrame, bounds: np.ndarray, analytic: np.ndarray, fraction: float = 0.5
) -> np.ndarray:
    """(n,) bool: the objects of the environment pass.

    Analytic objects (``analytic``, (n,) bool) that are unbounded, hold the camera, or whose rectangle covers
    at least ``fraction`` of the image: walls and floors, which per-box dispatch would trace over most pixels
    anyway, and which hide boxes behind them from the first box on.
    """
    rects = screen_rects(cam, bounds)
    area = np.maximum(rects[:, 2] - rects[:, 0] + 1, 0) * np.maximum(rects[:, 3] - rects[:, 1] + 1, 0)
    big = area >= fraction * cam.width * cam.height
    inside = box_distance(bounds) == 0.0
    unbounded = bounds["sphere"][:, 3] < 0
    return np.asarray(analytic, bool) & (unbounded | inside | big)


def work_list(cam: CameraFrame, bounds: np.ndarray, env: np.ndarray) -> WorkList:
    """The (object, tile) pairs of every non-environment object, objects sorted front to back.

    Parameters
    ----------
    cam : the frame's camera; bounds : (n,) BOUNDS_DTYPE, widened (:func:`widen`); env : (n,) bool
    """
    rects = screen_rects(cam, bounds)
    dist = box_distance(bounds)
    tw, _ = tiles_of(cam.width, cam.height)
    order = np.argsort(dist, kind="stable")
    chunks, ranges, k = [], [], 0
    for o in order:
        x0, y0, x1, y1 = rects[o]
        if env[o] or x1 < x0 or y1 < y0:
            continue
        tx = np.arange(x0 // TILE, x1 // TILE + 1)
        ty = np.arange(y0 // TILE, y1 // TILE + 1)
        tiles = (ty[:, None] * tw + tx[None, :]).ravel()
        chunks.append(np.stack([np.full(tiles.size, o), tiles], 1))
        ranges.append((int(o), k, int(tiles.size)))
        k += tiles.size
    items = np.concatenate(chunks).astype(np.int32) if chunks else np.zeros((0, 2), np.int32)
    return WorkList(items, tuple(ranges))


class TraceBox(KernelStage):
    """Programs and per-size buffers of per-box tracing.

    Parameters
    ----------
    context, features : as every stage (the environment trace is built with ``tile_cull=1``)
    generated : the generated headers (scene.h)
    key64 : 64-bit keys (the device has cl_khr_int64_extended_atomics), else the 32-bit packing
    """

    name = "trace_box"

    def __init__(
        self,
        context: cl.Context,
        features: FeatureSet,
        generated: dict[str, str],
        key64: bool,
        start_tile: int = 0,
    ):
        self.key64 = bool(key64)
        super().__init__(
            context,
            features,
            kernels=("trace_box", "box_seed", "box_resolve"),
            generated=generated,
            box_key64=int(self.key64),
        )
        self.k_seed, self.k_trace, self.k_resolve = (
            self.kernels[k] for k in ("box_seed", "trace_box", "box_resolve")
        )
        # The environment pass is trace.cl over the environment objects alone, without the world field; with
        # start_tile, after the start pass over the whole scene (a start free of every object is free of these).
        self.env_trace = Trace(context, features.with_(tile_cull=1, world_field=0), generated, start_tile)
        # One work-group per 8x8 tile of an item: its packets share the object and the keys' cache lines.
        self.per_item = (TILE // self.tile[0]) * (TILE // self.tile[1])
        self._size: tuple[int, int] | None = None
        self._env_key: tuple | None = None

    def key_dtype(self) -> np.dtype:
        return np.dtype(np.uint64 if self.key64 else np.uint32)

    def _buffers(self, w: int, h: int, env_ids: np.ndarray) -> None:
        mf = cl.mem_flags
        if self._size != (w, h):
            self._size = (w, h)
            self.key = cl.Buffer(self.context, mf.READ_WRITE, w * h * self.key_dtype().itemsize)
            self.box_steps = cl.Buffer(self.context, mf.READ_WRITE, w * h * 4)
            self._env_key = None
        ek = (w, h, tuple(env_ids.tolist()))
        if self._env_key != ek:  # the environment list of every tile: the same objects everywhere
            self._env_key = ek
            tw, th = tiles_of(w, h)
            n = len(env_ids)
            idt = np.uint8 if self.features.id_bits == 8 else np.uint16
            ids = np.tile(np.asarray(env_ids, idt), (tw * th, 1)).reshape(tw * th, max(n, 0))
            if n == 0:
                ids = np.zeros((tw * th, 1), idt)
            self.env_max = max(n, 1)
            counts = np.full(tw * th, n, np.uint16)
            self.env_count = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=counts)
            self.env_ids = cl.Buffer(
                self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(ids)
            )

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        p: TraceParams,
        bounds: np.ndarray,
        env: np.ndarray,
        obj_inst: cl.Buffer,
        out: dict,
        scene_args: list,
        dispatch: str = "list",
        wait_for=None,
        world_args: list | tuple = (),
    ) -> cl.Event:
        """Enqueue the four passes; returns the resolve's event. ``world_args``: the world field's
        WORLD_PARAMS (hostsched/world.py ``World.trace_args``) in a WORLD_FIELD build (accel hybrid).

        Parameters
        ----------
        bounds : (n,) BOUNDS_DTYPE, tight camera-relative boxes (widened here); env : (n,) bool
        obj_inst : (n,) int32 buffer, the instance record of each mesh object, -1 for analytic ones
        out : depth (H, W) float32, normal (H, W) uint32, id (H, W) uint8/16, steps (H, W) uint16 buffers
        dispatch : "list" (one launch over the whole work list) or "object" (one launch per object)
        """
        if dispatch not in DISPATCHES:
            raise ValueError(f"trace_box dispatch '{dispatch}'; expected one of: {', '.join(DISPATCHES)}")
        w, hgt = cam.width, cam.height
        fp = cam.footprint
        env_ids = np.flatnonzero(env)
        self._buffers(w, hgt, env_ids)
        env_lists = [self.env_count, self.env_ids, np.int32(self.env_max), obj_inst, np.int32(len(env))]
        ev = self.env_trace.enqueue(
            prof,
            queue,
            cam,
            p,
            out,
            # TILE_PARAMS: every tile lists the environment; entries are the objects (no split at perbox).
            [*scene_args, *env_lists],
            wait_for=wait_for,
            start_scene_args=scene_args,
        )
        seed = (*size_args(w, hgt), out["depth"], out["id"], self.key, self.box_steps)
        ev = self.launch(prof, queue, seed, w, hgt, kernel=self.k_seed, name="box_seed", wait_for=[ev])

        wide = widen(bounds, p.hit_epsilon * fp)
        wl = work_list(cam, wide, env)
        if len(wl.items):
            mf = cl.mem_flags
            boxes = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=wide)
            items = cl.Buffer(
                self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(wl.items)
            )
            tp = f4([p.hit_epsilon * fp, p.fallback_epsilon * fp, p.far, p.relax])
            ranges = ((0, 0, len(wl.items)),) if dispatch == "list" else wl.ranges
            for _, first, count in ranges:
                self.k_trace.set_args(
                    *size_args(w, hgt),
                    *view_args(cam),
                    tp,
                    np.float32(p.mesh_band * fp),
                    np.int32(p.max_steps),
                    np.int32(p.refine_arg),
                    boxes,
                    items,
                    np.int32(first),
                    np.int32(count),
                    obj_inst,
                    self.key,
                    self.box_steps,
                    *scene_args,
                    *world_args,
                )
                ev = prof.kernel(
                    queue,
                    self.k_trace,
                    (pad(count * self.per_item, self.per_item),),
                    (self.per_item,),
                    name="trace_box",
                    stage="trace_box",
                    wait_for=[ev],
                )
        resolve = (
            *size_args(w, hgt),
            *view_args(cam),
            f4([p.normal_epsilon * fp, p.normal_min, 0.0, 0.0]),
            self.key,
            self.box_steps,
            obj_inst,
            out["depth"],
            out["normal"],
            out["id"],
            out["steps"],
            *scene_args,
        )
        return self.launch(
            prof, queue, resolve, w, hgt, kernel=self.k_resolve, name="box_resolve", wait_for=[ev]
        )
