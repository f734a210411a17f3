"""The ``tile_cull`` stage: per 8x8 tile, the objects whose bounds meet its frustum (kernels/tile_cull.cl).

Outputs, for ``tiles = ceil(H / 8) x ceil(W / 8)`` tiles in row-major order:

- ``tile_count`` : (tiles,) uint16, the number of listed objects, or :data:`TILE_OVERFLOW` when more than
  ``tile_max`` meet the tile (the tracer then walks all objects: culling never changes the image);
- ``tile_ids`` : (tiles, tile_max) uint8 or uint16 (``features.id_bits``), ascending entries: object IDs, or
  with ``tile_cull.split`` the entries of clsdf/codegen.py ``GeneratedScene.entries`` (an object, or one part of
  a plain union), whose bounds the caller passes in their order.

Bounds are camera-relative oriented boxes with their bounding spheres (:func:`bounds_table`); an unbounded
object (a plane) is in every list.
"""

from __future__ import annotations

import math

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.stages.common import KernelStage, size_args, view_args

TILE = 8
TILE_OVERFLOW = 0xFFFF
BOUNDS_DTYPE = np.dtype([("sphere", np.float32, 4), ("center", np.float32, 4), ("axis", np.float32, (3, 4))])


def tiles_of(width: int, height: int) -> tuple[int, int]:
    """(tiles_w, tiles_h) for an image, border tiles included."""
    return (width + TILE - 1) // TILE, (height + TILE - 1) // TILE


def bounds_table(centers: np.ndarray, axes: np.ndarray, halves: np.ndarray) -> np.ndarray:
    """Oriented boxes to the kernel's table.

    Parameters
    ----------
    centers : (n, 3) float64, box centres, camera-relative
    axes : (n, 3, 3) float64, ``axes[i, k]`` is box i's k-th unit axis
    halves : (n, 3) float64, half extents along the axes; any non-finite value marks an unbounded object

    Returns
    -------
    (max(n, 1),) BOUNDS_DTYPE; the sphere is the box's circumsphere (radius -1 when unbounded).
    """
    n = len(centers)
    out = np.zeros(max(n, 1), BOUNDS_DTYPE)
    if n == 0:
        return out
    # Whole arrays at once (a loop over objects cost 1.6 s at 20,000 objects: perf/instancing.py).
    h = np.asarray(halves, np.float64).reshape(n, 3)
    c = np.asarray(centers, np.float64).reshape(n, 3)
    ok = np.all(np.isfinite(h), 1) & np.all(np.isfinite(c), 1)
    out["sphere"][~ok] = [0.0, 0.0, 0.0, -1.0]
    h, c = h[ok], c[ok]
    # float32 rounding of the centre must not shrink the sphere: pad by a few ulps of the magnitudes.
    slack = 4e-7 * (np.abs(c).max(1, initial=0.0) + np.abs(h).max(1, initial=0.0))  # per box
    sphere = np.empty((len(c), 4))
    sphere[:, :3] = c
    sphere[:, 3] = np.sqrt((h * h).sum(1)) + slack
    out["sphere"][ok] = sphere
    center = np.zeros((len(c), 4))
    center[:, :3] = c
    out["center"][ok] = center
    axis = np.empty((len(c), 3, 4))
    axis[:, :, :3] = np.asarray(axes, np.float64).reshape(n, 3, 3)[ok]
    axis[:, :, 3] = h + slack[:, None]
    out["axis"][ok] = axis
    return out


def cull_margin(cam: CameraFrame, hit_epsilon: float, normal_epsilon: float) -> float:
    """Frustum widening in pixels such that no object left out of a list can change a traced G-buffer value.

    A hit needs d < hit_epsilon footprints at its point p. A normal sample lies h = normal_epsilon footprints
    from p, where the hit's object is at most hit_epsilon + h away (distances are 1-Lipschitz), so an object
    that is nearest there lies within hit_epsilon + 2 h of the ray: the sum. The larger of the two, used
    before, gave 1.0 footprint at hit_epsilon 0.5 and normal_epsilon 0.25 where the sum gives 1.5, and one
    grazing pixel of tests/stages/test_tile_cull.py's moved union then hit where the unculled ray missed.
    Half a pixel more covers the ray's offset from the pixel's edge. A footprint is the centre pixel's angle;
    away from the centre one pixel subtends less, by up to 1 / (1 + |right|^2 + |up|^2) at the image corner,
    so the margin is scaled by the inverse.
    """
    r2 = float(np.dot(cam.right[:3], cam.right[:3]) + np.dot(cam.up[:3], cam.up[:3]))
    need = hit_epsilon + 2.0 * normal_epsilon + 0.5
    return math.ceil(2.0 * need * (1.0 + r2)) / 2.0


class TileCull(KernelStage):
    name = "tile_cull"

    def __init__(self, context: cl.Context, features: FeatureSet, tile_max: int):
        hi = 255 if features.id_bits == 8 else 65534  # the count is uint16, TILE_OVERFLOW reserved
        if not 1 <= tile_max <= hi:
            raise ValueError(f"tile_cull.max = {tile_max}; expected 1 to {hi}")
        super().__init__(context, features, local=(8, 1))
        self.tile_max = int(tile_max)
        self.id_dtype = np.dtype(np.uint8 if features.id_bits == 8 else np.uint16)

    def shapes(self, width: int, height: int) -> dict[str, tuple[str, tuple[int, ...]]]:
        """Buffer dtypes and shapes for the frame graph."""
        tw, th = tiles_of(width, height)
        return {
            "tile_count": ("uint16", (th * tw,)),
            "tile_ids": (self.id_dtype.name, (th * tw, self.tile_max)),
        }

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        margin: float,
        bounds: cl.Buffer,
        n_objects: int,
        out: dict,
        wait_for=None,
    ) -> cl.Event:
        args = (
            *size_args(cam.width, cam.height),
            *view_args(cam),
            np.float32(margin),
            bounds,
            np.int32(n_objects),
            np.int32(self.tile_max),
            out["tile_count"],
            out["tile_ids"],
        )
        tw, th = tiles_of(cam.width, cam.height)  # one work-item per 8x8 tile
        return self.launch(prof, queue, args, tw, th, tile=(1, 1), wait_for=wait_for)
