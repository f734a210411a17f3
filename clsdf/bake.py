"""Baking a triangle mesh into a signed distance field on the OpenCL device.

``bake(mesh, resolution=64)`` returns a :class:`Field`: distances at the nodes of a uniform grid bound tightly
around the mesh, negative inside. How it is computed (kernels/bake.cl):

- **Distance**: exact point-triangle distances, accelerated by a bounding-volume hierarchy: a complete
  binary tree of median splits (about 4 triangles per leaf), traversed depth first, nearer child first,
  pruned by the best distance so far. Every point gets the exact distance to its nearest triangle (up to
  float32 rounding); nothing is propagated or approximated, so there is no error bound to trust beyond
  rounding. Packets of PW neighbouring nodes share one traversal (PoCL only vectorizes explicit packets).
- **Sign**: the generalized winding number w (Jacobson et al. 2013): inside where w > 1/2. It is right for
  open seams, small holes, several shells and inconsistent winding of a few faces, where ray parity and
  pseudo normals fail. Far triangles are summed as dipoles per tree node (Barnes-Hut, Barill et al. 2018,
  first order, beta = 1.5: measured error below 0.05); nodes whose approximate w lies within
  ``REFINE_BAND`` of 1/2 are recomputed at beta = 4 (error below 0.005), and those still within
  ``EXACT_BAND`` with every triangle summed exactly, so the approximation never decides a sign on its own.
- **Storage**: float32, or half: rounded toward zero after shrinking each magnitude by a float32 rounding
  bound, so a stored distance is never larger than the true one.

Coordinates are made relative to the mesh's bounding-box centre in float64 before the float32 device sees
them, so a mesh far from the origin loses no precision. Grid: ``resolution`` is the number of nodes along the
longest side of the field's box, border included; or ``cell`` gives the node spacing. ``border`` cells of
margin surround the mesh's bounding box on every side (gradients and the outside term of field.h need them).
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import pyopencl as cl

from clsdf.errors import UserError
from clsdf.mesh import check_mesh
from clsdf.thin import WHOLE_SHELL, lost_nodes, thicken

BAKE_VERSION = 1  # bump when baked values change, so cached fields go stale
LEAF = 4  # target triangles per tree leaf (4 measured faster than 8 or 16 on the dragon at PW 16)
BETA = 1.5  # Barnes-Hut opening distance in node radii (first-order dipoles; see REFINE_BAND)
# Sign refinement. Measured worst errors of w against the exact sum (mannequin, dragon; 64^3 nodes): 0.04 at
# beta 1.5, 0.004 at beta 4. Bands are several times those, so no approximation decides a sign on its own.
REFINE_BAND = 0.25  # |w - 1/2| below this after BETA: recompute with BETA_FINE
BETA_FINE = 4.0
EXACT_BAND = 0.02  # |w - 1/2| below this after BETA_FINE: recompute with every triangle exact
PRECISIONS = ("half", "float")
# float32 rounding of a distance: a few ulps of the mesh's extent (coordinates are centred, so at most that)
_F32_SLACK = 8 * 2.0**-24


@dataclass(frozen=True, eq=False)
class Field:
    """A baked signed distance field.

    Attributes
    ----------
    values : (nz, ny, nx) float32
        Signed distance at each node, x fastest; negative inside. For ``precision == 'half'`` every value is
        exactly representable as a half (already rounded toward zero).
    origin : (3,) float64
        Position of node (0, 0, 0) in mesh coordinates.
    cell : float
        Node spacing in mesh units.
    precision : {'half', 'float'}
    mesh_hash : str
        Content hash of the mesh (:func:`mesh_hash`).
    settings : dict
        The bake settings that produced it (resolution or cell, border, precision, version).
    info : dict
        Facts about the bake that are not part of its identity (triangles, seconds, refined points, ...).
    """

    values: np.ndarray
    origin: np.ndarray
    cell: float
    precision: str
    mesh_hash: str
    settings: dict
    info: dict = field(default_factory=dict)

    storage = "dense"  # clsdf.bricks.BrickField: "bricks"

    def grid(self):
        """The atlas form (:class:`hostsched.atlas.Grid`)."""
        from hostsched.atlas import Grid

        return Grid(self.values, self.origin, self.cell, margin=float(self.info.get("margin", 0.0)))

    @property
    def dims(self) -> tuple[int, int, int]:
        """Node counts ``(nx, ny, nz)``."""
        nz, ny, nx = self.values.shape
        return nx, ny, nz

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)``, each (3,) float64: the positions of the first and the last node."""
        lo = np.asarray(self.origin, dtype=np.float64)
        return lo, lo + self.cell * (np.array(self.dims, dtype=np.float64) - 1)

    @property
    def nbytes(self) -> int:
        """Bytes the field occupies on the device in its precision."""
        return self.values.size * (2 if self.precision == "half" else 4)

    @cached_property
    def whole(self) -> bool:
        """Whether every part of the mesh shows as a zero crossing of the field: the bake lost no part
        (:func:`clsdf.thin.lost_nodes`, in ``info``; counted here for a cache entry of before it) or put a
        shell of at least :data:`clsdf.thin.WHOLE_SHELL` cells around the lost ones (``field.thin``). Such a
        field takes hits in trace.mesh_epsilon's narrower band (kernels/include/march.h)."""
        return float(self.settings.get("thin", 0.0)) >= WHOLE_SHELL or self.lost_nodes == 0

    @cached_property
    def lost_nodes(self) -> int:
        """:func:`clsdf.thin.lost_nodes` of the stored values, or before the shell of a field baked with one (the
        bake's record; counted here for a cache entry of before it)."""
        lost = self.info.get("lost_nodes")
        return lost_nodes(self.values, self.cell) if lost is None else int(lost)


def mesh_hash(vertices: np.ndarray, faces: np.ndarray) -> str:
    """SHA-256 of the geometry (float64 vertices, int64 faces): the same mesh from any file gives one hash."""
    h = hashlib.sha256()
    v = np.ascontiguousarray(vertices, dtype="<f8")
    f = np.ascontiguousarray(faces, dtype="<i8")
    h.update(np.array(v.shape + f.shape, dtype="<i8").tobytes())
    h.update(v.tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


def grid_for(
    lo: np.ndarray, hi: np.ndarray, *, resolution: int | None, cell: float | None, border: int
) -> tuple[np.ndarray, float, tuple[int, int, int]]:
    """The grid around the box [lo, hi]: ``(origin (3,) float64, cell, (nx, ny, nz))``.

    The mesh's box is centred in the grid, with at least ``border`` cells on every side.
    """
    if not isinstance(border, int) or border < 1:
        raise UserError(f"bake: border {border!r} is not valid; expected an integer >= 1 (cells)")
    ext = np.asarray(hi, np.float64) - np.asarray(lo, np.float64)
    if (resolution is None) == (cell is None):
        raise UserError(
            "bake: give exactly one of resolution (nodes along the longest side) or cell (node spacing)"
        )
    if resolution is not None:
        if not isinstance(resolution, int) or resolution < 2 * border + 2:
            raise UserError(
                f"bake: resolution {resolution!r} is too small for border {border}; expected an integer "
                f">= {2 * border + 2} (nodes along the longest side, border included)"
            )
        cell = float(ext.max()) / (resolution - 1 - 2 * border)
    elif not (isinstance(cell, int | float) and math.isfinite(cell) and cell > 0):
        raise UserError(f"bake: cell {cell!r} is not valid; expected a positive number (mesh units)")
    cell = float(cell)
    n = np.ceil(ext / cell - 1e-9).astype(np.int64) + 1 + 2 * border
    n = np.maximum(n, 2 + 2 * border)
    origin = (lo + hi) / 2 - cell * (n - 1) / 2
    return origin, cell, (int(n[0]), int(n[1]), int(n[2]))


def estimate_bytes(dims: tuple[int, int, int], n_tris: int) -> int:
    """Device bytes a bake needs: distance and winding per node, plus the triangles and the tree."""
    nodes = int(np.prod(dims, dtype=np.int64))
    return nodes * 8 + n_tris * 48 + 4 * max(n_tris, LEAF) * 64 // LEAF


def _human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


# ---------------------------------------------------------------------------------------------------- tree


@dataclass(frozen=True)
class Tree:
    """The device form of a mesh (see kernels/bake.cl for the layout).

    Attributes
    ----------
    tris : (n_leaves * leaf * 3, 4) float32, vertices per slot, centred coordinates (padding last, zeros)
    boxes : (n_nodes * 2, 4) float32, node AABBs (lo, hi)
    dips : (n_nodes * 2, 4) float32, (centre, radius), (area vector, triangle count)
    levels : depth D; there are 2^D leaves
    leaf : slots per leaf
    n_tris : number of real triangles
    """

    tris: np.ndarray
    boxes: np.ndarray
    dips: np.ndarray
    levels: int
    leaf: int
    n_tris: int


def _split_order(cen: np.ndarray, levels: int, leaf: int) -> np.ndarray:
    """Slot -> triangle index (-1 for padding) of a balanced median-split tree.

    Each node splits its triangles at the median of their centroids along its longest axis, the left child
    taking ceil(r/2) of its r triangles; padding fills each child's remaining slots, so leaves hold about
    n / 2^levels triangles each and no subtree is a chain of empty nodes.
    """
    n = len(cen)
    slots = leaf << levels
    order = np.full(slots, -1, np.int64)
    order[:n] = np.arange(n)
    # one row per axis; index -1 reads the padding column: +inf for minima, -inf for maxima, so padding
    # drops out of a node's extent without masking (2.2x faster on the man's 35k triangles, same order)
    lo_pad = np.concatenate([cen, np.full((1, 3), np.inf)]).T.copy()
    hi_pad = np.concatenate([cen, np.full((1, 3), -np.inf)]).T.copy()
    for level in range(levels):
        size = slots >> level
        rows = order.reshape(-1, size)
        r = (rows >= 0).sum(axis=1)
        ext = np.stack([hi_pad[k][rows].max(axis=1) - lo_pad[k][rows].min(axis=1) for k in range(3)], axis=1)
        with np.errstate(invalid="ignore"):
            axis = np.nan_to_num(ext, nan=0.0, neginf=0.0).argmax(axis=1)
        key = lo_pad[axis[:, None], rows]  # padding sorts last (+inf)
        rows = np.take_along_axis(rows, np.argsort(key, axis=1, kind="stable"), axis=1)  # real first
        half = size // 2
        r_l = (r + 1) // 2
        i = np.arange(size)[None, :]
        q = i - r[:, None]  # index among the padding
        pad_left = half - r_l[:, None]
        pos = np.where(
            i < r_l[:, None],
            i,
            np.where(
                i < r[:, None],
                half + i - r_l[:, None],
                np.where(q < pad_left, r_l[:, None] + q, half + (r - r_l)[:, None] + q - pad_left),
            ),
        )
        out = np.empty_like(rows)
        np.put_along_axis(out, pos, rows, axis=1)
        order = out.reshape(-1)
    return order


def build_tree(tri: np.ndarray, target_leaf: int = LEAF) -> Tree:
    """Build the tree over triangles ``tri`` : (n, 3, 3) float64 (already centred)."""
    n = len(tri)
    levels = max(0, int(math.floor(math.log2(max(1.0, n / target_leaf)))))
    n_leaves = 1 << levels
    leaf = -(-n // n_leaves)
    cen = tri.mean(axis=1)
    order = _split_order(cen, levels, leaf)
    real = (order >= 0).reshape(n_leaves, leaf)
    t = np.where((order >= 0)[:, None, None], tri[np.maximum(order, 0)], 0.0).reshape(n_leaves, leaf, 3, 3)
    area_vec = 0.5 * np.cross(t[:, :, 1] - t[:, :, 0], t[:, :, 2] - t[:, :, 0])  # padding: zero area
    area = np.linalg.norm(area_vec, axis=2)
    v = t.reshape(n_leaves, leaf * 3, 3)
    vmask = np.repeat(real, 3, axis=1)[..., None]
    box_lo = np.where(vmask, v, np.inf).min(axis=1)
    box_hi = np.where(vmask, v, -np.inf).max(axis=1)
    count = real.sum(axis=1).astype(np.float64)
    asum = area.sum(axis=1)
    cen_slots = t.mean(axis=2)
    mid = np.where(
        count[:, None] > 0,
        (np.where(np.isfinite(box_lo), box_lo, 0) + np.where(np.isfinite(box_hi), box_hi, 0)) / 2,
        0.0,
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        cc = np.where(asum[:, None] > 0, (area[..., None] * cen_slots).sum(axis=1) / asum[:, None], mid)
    rad = np.where(vmask[..., 0], np.linalg.norm(v - cc[:, None, :], axis=2), 0.0).max(axis=1)
    lv = {
        "lo": [box_lo],
        "hi": [box_hi],
        "c": [cc],
        "r": [rad],
        "n": [area_vec.sum(axis=1)],
        "cnt": [count],
        "a": [asum],
    }
    while len(lv["lo"][-1]) > 1:
        blo, bhi, c, r, nv, cnt, a = (lv[k][-1] for k in ("lo", "hi", "c", "r", "n", "cnt", "a"))
        plo, phi = np.minimum(blo[0::2], blo[1::2]), np.maximum(bhi[0::2], bhi[1::2])
        pa = a[0::2] + a[1::2]
        pcnt = cnt[0::2] + cnt[1::2]
        pmid = (c[0::2] + c[1::2]) / 2
        with np.errstate(invalid="ignore", divide="ignore"):
            pc = np.where(
                pa[:, None] > 0, (a[0::2, None] * c[0::2] + a[1::2, None] * c[1::2]) / pa[:, None], pmid
            )
        rl = np.where(cnt[0::2] > 0, np.linalg.norm(c[0::2] - pc, axis=1) + r[0::2], 0.0)
        rr = np.where(cnt[1::2] > 0, np.linalg.norm(c[1::2] - pc, axis=1) + r[1::2], 0.0)
        for k, x in (
            ("lo", plo),
            ("hi", phi),
            ("c", pc),
            ("r", np.maximum(rl, rr)),
            ("n", nv[0::2] + nv[1::2]),
            ("cnt", pcnt),
            ("a", pa),
        ):
            lv[k].append(x)

    def heap(parts):  # root level first: node k has children 2k+1, 2k+2
        return np.concatenate(parts[::-1])

    n_nodes = 2 * n_leaves - 1
    boxes = np.zeros((n_nodes, 2, 4), np.float32)
    boxes[:, 0, :3], boxes[:, 1, :3] = heap(lv["lo"]), heap(lv["hi"])
    boxes[:, 0, 3] = heap(lv["cnt"])  # the kernel visits only a leaf's real triangles (they come first)
    dips = np.zeros((n_nodes, 2, 4), np.float32)
    # the radius grows by float32 rounding's worth, so a node never looks farther than it is
    dips[:, 0, :3], dips[:, 0, 3] = heap(lv["c"]), heap(lv["r"]) * (1 + 1e-5)
    dips[:, 1, :3], dips[:, 1, 3] = heap(lv["n"]), heap(lv["cnt"])
    tris4 = np.zeros((n_leaves * leaf, 3, 4), np.float32)
    tris4[..., :3] = t.reshape(-1, 3, 3)
    return Tree(tris4.reshape(-1, 4), boxes.reshape(-1, 4), dips.reshape(-1, 4), levels, leaf, n)


# ---------------------------------------------------------------------------------------------------- device


def _device(device):
    if device is None:
        from hostsched.device import shared_device

        device = shared_device()
    return device


def _program(device) -> cl.Program:
    from hostsched.program import build

    # The device profile says whether the x86 builtins that avoid PoCL's out-of-line calls fit the packet
    # (hostsched.device.decide); a build that fails says why, with its log.
    opts = [f"-DCLSDF_BUILTINS={device.profile.builtins}", f"-DPW={device.profile.packet}"]
    return build(device.context, "bake", opts)


class _Runner:
    """The tree on the device and the two kernels, for one mesh."""

    def __init__(self, device, tree: Tree):
        from hostsched.program import CACHE

        self.dev = device
        self.tree = tree
        self.pw = device.profile.packet
        prg = _program(device)
        self.k_grid = CACHE.kernel(prg, "bake_grid")
        self.k_points = CACHE.kernel(prg, "bake_points")
        mf = cl.mem_flags
        ctx = device.context
        self.tris = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tree.tris)
        self.boxes = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tree.boxes)
        self.dips = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=tree.dips)
        self.wg = 64 if self.pw == 1 else 4

    def _pad(self, n: int) -> int:
        return -(-n // self.wg) * self.wg

    def grid(self, origin, cell, dims, progress=None) -> tuple[np.ndarray, np.ndarray]:
        nx, ny, nz = dims
        bx, by, bz = {1: (1, 1, 1), 4: (4, 1, 1), 8: (4, 2, 1), 16: (4, 2, 2)}[self.pw]
        nbx, nby, nbz = -(-nx // bx), -(-ny // by), -(-nz // bz)
        q = self.dev.queue
        mf = cl.mem_flags
        n = nx * ny * nz
        d_buf = cl.Buffer(self.dev.context, mf.WRITE_ONLY, 4 * n)
        w_buf = cl.Buffer(self.dev.context, mf.WRITE_ONLY, 4 * n)
        # slabs of z-blocks: about 32 launches for a progress bar, each big enough to fill the device
        per = max(1, -(-nbz // 32)) if n > 2**18 else nbz
        for z0 in range(0, nbz, per):
            cnt = min(per, nbz - z0)
            self.k_grid(
                q,
                (self._pad(nbx * nby * cnt),),
                (self.wg,),
                self.tris,
                np.int32(self.tree.leaf),
                np.int32(self.tree.levels),
                self.boxes,
                self.dips,
                np.float32(BETA),
                *np.asarray(origin, np.float32),
                np.float32(cell),
                np.int32(nx),
                np.int32(ny),
                np.int32(nz),
                np.int32(z0),
                d_buf,
                w_buf,
            )
            if progress is not None:
                q.finish()
                progress(min(nz, (z0 + cnt) * bz) * nx * ny, n)
        d = np.empty(n, np.float32)
        w = np.empty(n, np.float32)
        cl.enqueue_copy(q, d, d_buf)
        cl.enqueue_copy(q, w, w_buf)
        q.finish()
        return d, w

    def points(
        self, pts: np.ndarray, want_dist: bool, beta: float, cap: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distances (0 unless ``want_dist``; at most ``cap`` where given: farther points read ``cap``) and
        winding numbers at ``pts`` (n, 3), or (n, 4) float32 as the kernel reads them."""
        n = len(pts)
        d = np.zeros(max(n, 1), np.float32)
        w = np.zeros(max(n, 1), np.float32)
        if n == 0:
            return d[:0], w[:0]
        if pts.shape[1] == 4 and pts.dtype == np.float32 and pts.flags.c_contiguous:
            p4 = pts  # already the device layout (clsdf.bricks builds it so): no copy
        else:
            p4 = np.zeros((n, 4), np.float32)
            p4[:, :3] = pts
        mf = cl.mem_flags
        ctx, q = self.dev.context, self.dev.queue
        p_buf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=p4)
        d_buf = cl.Buffer(ctx, mf.WRITE_ONLY, 4 * n)
        w_buf = cl.Buffer(ctx, mf.WRITE_ONLY, 4 * n)
        groups = -(-n // self.pw)
        self.k_points(
            q,
            (self._pad(groups),),
            (self.wg,),
            self.tris,
            np.int32(self.tree.leaf),
            np.int32(self.tree.levels),
            self.boxes,
            self.dips,
            np.float32(beta),
            p_buf,
            np.int32(n),
            np.int32(want_dist),
            np.float32(np.finfo(np.float32).max if cap is None else float(cap) ** 2),
            d_buf,
            w_buf,
        )
        cl.enqueue_copy(q, d, d_buf)
        cl.enqueue_copy(q, w, w_buf)
        q.finish()
        return d, w


def _prepare(mesh, source: str):
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    check_mesh(vertices, faces, source)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    centre = (lo + hi) / 2
    tri = (vertices - centre)[faces]
    return vertices, faces, lo, hi, centre, tri


def _refine(runner: _Runner, pts, w: np.ndarray) -> int:
    """Recompute the winding numbers near 1/2 (in place): within REFINE_BAND with beta = BETA_FINE, then
    those still within EXACT_BAND with every triangle summed exactly. Returns how many were recomputed."""
    amb = np.flatnonzero(np.abs(w - 0.5) < REFINE_BAND)
    if len(amb):
        _, w[amb] = runner.points(pts(amb), want_dist=False, beta=BETA_FINE)
        exact = amb[np.abs(w[amb] - 0.5) < EXACT_BAND]
        if len(exact):
            _, w[exact] = runner.points(pts(exact), want_dist=False, beta=0.0)
    return len(amb)


def signed_distance(mesh, points: np.ndarray, *, device=None) -> np.ndarray:
    """Signed distance (negative inside) from ``points`` (n, 3) to ``mesh``, on the device, in float32.

    The same kernels and the same sign rule as :func:`bake`, at arbitrary points: for tests and for callers
    that need a few exact values.

    Returns
    -------
    (n,) float32
    """
    _, _, _, _, centre, tri = _prepare(mesh, "<mesh>")
    runner = _Runner(_device(device), build_tree(tri))
    rel = (np.asarray(points, np.float64).reshape(-1, 3) - centre).astype(np.float32)
    d, w = runner.points(rel, want_dist=True, beta=BETA)
    _refine(runner, lambda idx: rel[idx], w)
    return np.where(w > 0.5, -d, d).astype(np.float32)


def winding_number(mesh, points: np.ndarray, *, device=None, beta: float = BETA) -> np.ndarray:
    """Generalized winding number at ``points`` (n, 3) on the device; ``beta = 0`` sums all triangles exactly.

    Returns
    -------
    (n,) float32
    """
    _, _, _, _, centre, tri = _prepare(mesh, "<mesh>")
    runner = _Runner(_device(device), build_tree(tri))
    rel = (np.asarray(points, np.float64).reshape(-1, 3) - centre).astype(np.float32)
    return runner.points(rel, want_dist=False, beta=beta)[1]


def quantize_half_rtz(values: np.ndarray) -> np.ndarray:
    """Round float32 ``values`` to half toward zero (``vstore_half_rtz``); float32 of the same shape."""
    from hostsched.atlas import half_rtz_bits

    v = np.asarray(values, np.float32)
    return half_rtz_bits(v).view(np.float16).astype(np.float32).reshape(v.shape)


def bake(
    mesh,
    *,
    resolution: int | None = 64,
    cell: float | None = None,
    border: int = 3,
    precision: str = "half",
    thin: float = 0.0,
    device=None,
    progress: Callable[[int, int], None] | None = None,
    source: str = "<mesh>",
) -> Field:
    """Bake ``mesh`` (a ``trimesh.Trimesh``, or any object with ``vertices`` and ``faces``) into a Field.

    Parameters
    ----------
    resolution : nodes along the longest side of the field's box, border included (ignored when ``cell``
        is given)
    cell : node spacing in mesh units
    border : cells of margin around the mesh's bounding box, >= 1
    precision : 'half' (rounded toward zero, never larger than the truth) or 'float'
    thin : a shell of this many cells around the parts the grid lost (:func:`clsdf.thin.thicken`; 0: off)
    device : a ``hostsched.device.Device``; ``shared_device()`` by default
    progress : called as ``progress(done_nodes, total_nodes)`` after each slab
    source : how errors name the mesh (its path)

    Raises
    ------
    UserError : bad mesh, bad settings, or a field too large for the device (with its size)
    """
    if cell is not None:
        resolution = None
    if precision not in PRECISIONS:
        raise UserError(f"bake: precision {precision!r} is unknown; expected one of: {', '.join(PRECISIONS)}")
    t0 = time.perf_counter()
    vertices, faces, lo, hi, centre, tri = _prepare(mesh, source)
    origin, cell_, dims = grid_for(lo, hi, resolution=resolution, cell=cell, border=border)
    dev = _device(device)
    need = estimate_bytes(dims, len(faces))
    nodes = dims[0] * dims[1] * dims[2]
    limit = min(dev.profile.max_alloc * 2, dev.profile.global_mem // 2)
    if 4 * nodes > dev.profile.max_alloc or need > limit or nodes >= 2**31:
        raise UserError(
            f"{source}: a field of {dims[0]}x{dims[1]}x{dims[2]} nodes needs {_human(need)} to bake, more "
            "than "
            f"device '{dev.profile.name}' allows ({_human(min(limit, dev.profile.max_alloc))}); "
            "use a smaller --resolution or a larger --cell"
        )
    runner = _Runner(dev, build_tree(tri))
    rel_origin = origin - centre
    d, w = runner.grid(rel_origin, cell_, dims, progress)
    nx, ny = dims[0], dims[1]

    def node_points(idx):
        i, j, k = idx % nx, (idx // nx) % ny, idx // (nx * ny)
        return (rel_origin + cell_ * np.stack([i, j, k], axis=1)).astype(np.float32)

    refined = _refine(runner, node_points, w)
    values = np.where(w > 0.5, -d, d).astype(np.float32).reshape(dims[2], dims[1], dims[0])
    # before the half rounding, which only moves a value toward zero (a lowered value stays a lower bound)
    lost = lost_nodes(values, cell_) if thin else None  # with a shell: before it
    values, thin_info = thicken(values, cell_, thin)
    if precision == "half":
        ext = float((hi - lo).max())
        shrink = np.float32(_F32_SLACK * ext)
        exact = values
        values = quantize_half_rtz(np.sign(values) * np.maximum(np.abs(values) - shrink, 0))
        # Half resolves nothing below 6e-8 (its smallest subnormal): a mesh that small bakes to zeros, a
        # surface everywhere in its box. Say so rather than render that.
        kept, nonzero = np.count_nonzero(values), np.count_nonzero(exact)
        if kept < 0.5 * nonzero:
            raise UserError(
                f"{source}: precision 'half' rounds {1 - kept / nonzero:.0%} of the field's distances to 0 "
                f"(cell {cell_:.3g} mesh units; half resolves 6e-08); expected precision 'float' for a mesh "
                "this small, or the mesh in larger units"
            )
    if lost is None:  # on the values as stored, as Field.lost_nodes counts a cache entry of before it
        lost = lost_nodes(values, cell_)
    settings = {
        "resolution": resolution,
        "cell": None if cell is None else float(cell),
        "border": border,
        "precision": precision,
        "version": BAKE_VERSION,
    }
    if thin:
        settings["thin"] = float(thin)
    info = {
        "triangles": len(faces),
        "seconds": time.perf_counter() - t0,
        "refined_points": refined,
        "margin": float(min((lo - origin).min(), (origin + cell_ * (np.array(dims) - 1) - hi).min())),
        "device": dev.profile.name,
        "thin_nodes": thin_info["thin_nodes"],
        "lost_nodes": lost,  # clsdf.thin.lost_nodes (before any shell): what decides Field.whole
    }
    return Field(values, origin, cell_, precision, mesh_hash(vertices, faces), settings, info)
