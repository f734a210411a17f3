"""Sparse brick fields: a narrow band of 8-bit distances in 8^3-cell bricks, a conservative coarse level elsewhere.

Layout (kernels/include/field.h samples it; hostsched/atlas.py packs it):

- The field's grid is the dense bake's (:func:`clsdf.bake.grid_for`: same origin, cell, nodes). It is cut into
  bricks of ``BRICK_CELLS`` = 8 cells a side; a brick stores its 9^3 nodes, the shared border included, so
  every trilinear sample reads one brick and the brick grid lines up with the power-of-two resolutions (8
  cells as 9^3 = 729 bytes is 1.42 bytes a cell; 7 cells as 8^3 = 512 bytes would be 1.49).
- An indirection entry per brick cell: the brick's index in the shared pool, or -1 (empty), and ``centre``:
  the exact signed distance at the brick's centre (magnitude shrunk by float32 rounding's worth).
- Nodes of a stored brick hold 8-bit codes: value = (code - 127) * step, step = band / 127, quantized
  toward zero (|value| <= |distance|, same sign), so the error is below one step; distances beyond the band
  clamp to +-band, a smaller magnitude again.
- The coarse level is the centre distance: a signed distance is 1-Lipschitz, so with r the distance from p to
  the brick's centre c, d(c) - r <= d(p) <= d(c) + r. The sampler clamps a stored brick's trilinear value to
  that interval, which only moves the value toward the truth (far from the surface it lifts the band's
  clamp). An empty brick holds no point within the band (the bake below), so its value is
  sign(d(c)) max(band - step, |d(c)| - r), never larger in magnitude than the truth: the cone bound alone fell
  to 0 at its corners, and a ray passing one stopped there wherever the hit band was wider than that.

The bake (:func:`bake_bricks`) scales with the surface: a coarse pass computes exact distances and robust
signs at the brick centres only; bricks whose centre lies within the band plus the brick's half diagonal
(the only ones that can hold a point within the band) get their 9^3 nodes computed, and a computed brick
whose nodes all lie beyond band + sqrt(3)/2 cell is dropped again (no point in it is within the band).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from clsdf.errors import UserError

BRICK_CELLS = 8  # cells per brick side
BRICK_NODES = BRICK_CELLS + 1  # nodes per brick side, the shared border included
BRICK_BYTES = BRICK_NODES**3
CODE_ZERO = 127  # code of distance 0; codes 0..254 stand for -band..band
BAND_CELLS = 3.0  # default half width of the band in cells: perf/bricks.py (README, perf/README) measured 2-6
ENTRY_BYTES = 8  # an indirection entry: int32 brick index, float32 centre distance
BRICKS_VERSION = 1  # bump when brick contents change, so cached brick fields go stale
_SHRINK_REL = 2.0**-20  # codes lose this relative magnitude, so float32 decoding never exceeds the distance


@dataclass(frozen=True, eq=False)
class BrickField:
    """A baked sparse brick field.

    Attributes
    ----------
    index : (bz, by, bx) int32, pool index of each brick cell's brick, -1 where empty
    centre : (bz, by, bx) float32, signed distance at each brick's centre (never larger in magnitude)
    codes : (n_bricks, 9, 9, 9) uint8, node codes (z, y, x), value = (code - 127) * band / 127
    origin : (3,) float64, node (0, 0, 0) in mesh coordinates
    cell : node spacing
    dims : (nx, ny, nz) node counts of the field's box (the dense grid's)
    band : half width of the stored band, mesh units
    precision, mesh_hash, settings, info : as :class:`clsdf.bake.Field`
    """

    index: np.ndarray
    centre: np.ndarray
    codes: np.ndarray
    origin: np.ndarray
    cell: float
    dims: tuple[int, int, int]
    band: float
    precision: str
    mesh_hash: str
    settings: dict
    info: dict = field(default_factory=dict)

    storage = "bricks"

    @property
    def step(self) -> float:
        """Quantization step of the codes (mesh units): the error bound of the band's values."""
        return self.band / CODE_ZERO

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)``: the first and the last node of the field's box."""
        lo = np.asarray(self.origin, np.float64)
        return lo, lo + self.cell * (np.array(self.dims, np.float64) - 1)

    @property
    def n_bricks(self) -> int:
        return int(self.codes.shape[0])

    @property
    def brick_dims(self) -> tuple[int, int, int]:
        bz, by, bx = self.index.shape
        return bx, by, bz

    @property
    def nbytes(self) -> int:
        """Device bytes: the bricks' codes plus the indirection entries."""
        return self.codes.size + self.index.size * ENTRY_BYTES

    def grid(self):
        """The atlas form (:class:`hostsched.atlas.BrickGrid`)."""
        from hostsched.atlas import BrickGrid

        return BrickGrid(
            self.index, self.centre, self.codes, self.origin, self.cell, self.dims, self.band, self.margin
        )

    @property
    def margin(self) -> float:
        return float(self.info.get("margin", 0.0))

    @cached_property
    def whole(self) -> bool:
        """As :attr:`clsdf.bake.Field.whole`: no part of the mesh was lost between the nodes (:func:`lost_nodes`,
        recorded by the bake; counted here for a cache entry of before it)."""
        return self.lost_nodes == 0

    @cached_property
    def lost_nodes(self) -> int:
        """:func:`lost_nodes` (the bake's record, or counted for an older entry)."""
        lost = self.info.get("lost_nodes")
        return lost_nodes(self) if lost is None else int(lost)


def brick_dims(dims: tuple[int, int, int]) -> tuple[int, int, int]:
    """Bricks per axis covering ``dims`` nodes (``dims - 1`` cells)."""
    return tuple(max(1, -(-(int(n) - 1) // BRICK_CELLS)) for n in dims)


def _layer(bf: BrickField, k: int) -> np.ndarray:
    """The nodes of brick layer ``k`` (z nodes 8k to 8k + 8), (9, ny, nx) float32: stored bricks decoded, an
    empty one as the band with its centre's sign (it holds no point nearer: what clsdf.thin reads of it)."""
    nx, ny, _ = bf.dims
    idx = bf.index[k]
    by, bx = idx.shape
    if bf.n_bricks:
        v = decode(bf.codes[np.maximum(idx, 0)], bf.band)  # (by, bx, 9, 9, 9): z, y, x within a brick
    else:
        v = np.zeros((by, bx, BRICK_NODES, BRICK_NODES, BRICK_NODES), np.float32)
    empty = np.sign(bf.centre[k]).astype(np.float32) * np.float32(bf.band)
    v = np.where((idx >= 0)[:, :, None, None, None], v, empty[:, :, None, None, None])
    out = np.empty((BRICK_NODES, by * BRICK_CELLS + 1, bx * BRICK_CELLS + 1), np.float32)
    body = v[:, :, :, :BRICK_CELLS, :BRICK_CELLS].transpose(2, 0, 3, 1, 4)
    out[:, :-1, :-1] = body.reshape(BRICK_NODES, by * BRICK_CELLS, bx * BRICK_CELLS)
    out[:, -1, :-1] = v[-1, :, :, BRICK_CELLS, :BRICK_CELLS].transpose(1, 0, 2).reshape(BRICK_NODES, -1)
    out[:, :-1, -1] = v[:, -1, :, :BRICK_CELLS, BRICK_CELLS].transpose(1, 0, 2).reshape(BRICK_NODES, -1)
    out[:, -1, -1] = v[-1, -1, :, BRICK_CELLS, BRICK_CELLS]
    return out[:, :ny, :nx]


def lost_nodes(bf: BrickField) -> int:
    """:func:`clsdf.thin.lost_nodes` of a brick field, one brick layer at a time with the two node layers
    around it that the count looks at (no dense grid: a layer is 9 x ny x nx floats).

    Codes shrink toward zero by up to a step (``band / 127``), so a node reads no deeper than it is and a code
    of zero (within a step of the surface, either side) counts as outside: the count errs toward lost, never
    toward whole (the man at 64 nodes: 19 here, 3 on its dense twin)."""
    from clsdf.thin import REACH, lost_core

    nz = bf.dims[2]
    bz = bf.index.shape[0]
    layers = {}
    n = 0
    for k in range(bz):
        for j in (k - 1, k, k + 1):
            if 0 <= j < bz and j not in layers:
                layers[j] = _layer(bf, j)
        layers.pop(k - 2, None)
        z0 = BRICK_CELLS * k
        lo, hi = max(0, z0 - REACH), min(nz, z0 + BRICK_CELLS + 1 + REACH)
        rows = []
        for z in range(lo, hi):
            j = min(z // BRICK_CELLS, bz - 1)  # node z is node z - 8 j of layer j (the top one: the last's 8)
            rows.append(layers[j][z - BRICK_CELLS * j])
        slab = np.stack(rows)
        slab[slab == 0] = np.float32(bf.step)  # a zero code: outside, as far as the count is concerned
        core = lost_core(slab, float(bf.cell))[0]
        own_hi = min(nz, z0 + BRICK_CELLS + (1 if k == bz - 1 else 0))
        n += int(core[z0 - lo : own_hi - lo].sum())
    return n


def quantize(d: np.ndarray, band: float) -> np.ndarray:
    """Signed distances -> uint8 codes, toward zero (``|decode(code)| <= |d|``, same sign), clamped to the band."""
    step = band / CODE_ZERO
    k = np.floor(np.abs(np.asarray(d, np.float64)) / step * (1 - _SHRINK_REL))
    k = np.minimum(k, CODE_ZERO)
    return (CODE_ZERO + np.sign(d) * k).astype(np.uint8)


def decode(codes: np.ndarray, band: float) -> np.ndarray:
    """uint8 codes -> float32 values, as the device computes them."""
    return (codes.astype(np.int32) - CODE_ZERO).astype(np.float32) * np.float32(band / CODE_ZERO)


def sample(bf: BrickField, p: np.ndarray) -> np.ndarray:
    """float64 twin of field.h's brick sampler at points ``p`` (n, 3) inside the field's box.

    Returns
    -------
    (n,) float64
    """
    lo, hi = bf.bounds
    q = np.clip(np.asarray(p, np.float64), lo, hi)
    g = (q - lo) / bf.cell
    bxyz = np.array(bf.brick_dims)
    b = np.clip(np.floor(g / BRICK_CELLS).astype(np.int64), 0, bxyz - 1)
    loc = g - BRICK_CELLS * b
    i = np.clip(np.floor(loc).astype(np.int64), 0, BRICK_CELLS - 1)
    t = loc - i
    idx = bf.index[b[:, 2], b[:, 1], b[:, 0]]
    dc = bf.centre[b[:, 2], b[:, 1], b[:, 0]].astype(np.float64)
    vals = decode(bf.codes, bf.band).astype(np.float64) if bf.n_bricks else np.zeros((1, 9, 9, 9))
    safe = np.maximum(idx, 0)
    tri = np.zeros(len(q))
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = (t[:, 0] if dx else 1 - t[:, 0]) * (t[:, 1] if dy else 1 - t[:, 1])
                w = w * (t[:, 2] if dz else 1 - t[:, 2])
                tri = tri + w * vals[safe, i[:, 2] + dz, i[:, 1] + dy, i[:, 0] + dx]
    c = lo + bf.cell * (BRICK_CELLS * b + BRICK_CELLS / 2)
    r = np.linalg.norm(q - c, axis=1)
    # An empty brick holds no point within the band: the band (one code step less) or the cone bound.
    empty = np.sign(dc) * np.maximum(float(np.float32(bf.step) * np.float32(CODE_ZERO - 1)), np.abs(dc) - r)
    return np.where(idx >= 0, np.clip(tri, dc - r, dc + r), empty)


def _chunked_points(
    runner, pts: np.ndarray, cap: float | None = None, chunk: int = 1 << 21
) -> tuple[np.ndarray, np.ndarray]:
    from clsdf.bake import BETA, _refine

    d = np.empty(len(pts), np.float32)
    w = np.empty(len(pts), np.float32)
    for s in range(0, len(pts), chunk):
        d[s : s + chunk], w[s : s + chunk] = runner.points(
            pts[s : s + chunk], want_dist=True, beta=BETA, cap=cap
        )
    refined = _refine(runner, lambda idx: pts[idx], w)
    return np.where(w > 0.5, -d, d).astype(np.float32), refined


_PACKET = {1: (1, 1, 1), 4: (4, 1, 1), 8: (4, 2, 1), 16: (4, 2, 2)}  # bake.cl's BX, BY, BZ per PW


def _block_order(pw: int) -> np.ndarray:
    """(512, 3) local (x, y, z) of an 8^3 block in packet order: each PW consecutive nodes form bake.cl's
    grid packet (4x2x2 at PW 16), so they share one tree traversal as the dense bake's do."""
    px, py, pz = _PACKET.get(pw, (1, 1, 1))
    c = BRICK_CELLS
    a = np.arange(c)
    z, y, x = np.meshgrid(a, a, a, indexing="ij")
    x, y, z = x.ravel(), y.ravel(), z.ravel()
    key = (
        (((z // pz) * (c // py) + y // py) * (c // px) + x // px) * (px * py * pz)
        + ((z % pz) * py + y % py) * px
        + x % px
    )
    order = np.argsort(key, kind="stable")
    return np.stack([x[order], y[order], z[order]], axis=1)


def _device_points(nodes: np.ndarray, rel_origin, cell: float) -> np.ndarray:
    """(..., 3) integer node coordinates -> (n, 4) float32 positions, the layout bake.cl reads (float32
    arithmetic, as the dense grid kernel computes its nodes)."""
    n3 = nodes.reshape(-1, 3)
    out = np.zeros((len(n3), 4), np.float32)
    np.multiply(n3, np.float32(cell), out=out[:, :3], casting="unsafe")
    out[:, :3] += np.asarray(rel_origin, np.float32)
    return out


def _brick_nodes(
    runner, rel_origin, cell: float, bidx: np.ndarray, cand: np.ndarray, bdims, cap: float
) -> tuple:
    """Signed distances at the 9^3 nodes of each candidate brick, each node computed once.

    A brick's own 8^3 block (local 0..7) is computed in packet order; a border node (local 8 on some axis)
    comes from the block of the brick it starts (local 0) where that is a candidate, else it is computed
    once among the region's outer border nodes. Distances beyond ``cap`` read ``cap``. Returns ``(values (n, 729) float32, refined, points)``.
    """
    bx, by, bz = bdims
    n_c = len(cand)
    if n_c == 0:
        return np.zeros((0, BRICK_BYTES), np.float32), 0, 0
    slot = np.full(bx * by * bz, -1, np.int64)  # brick cell -> candidate number
    slot[cand] = np.arange(n_c)
    base = BRICK_CELLS * bidx[cand]  # (n_c, 3) node coordinates of each brick's local 0
    order = _block_order(runner.pw)
    bpts = _device_points(
        base[:, None, :].astype(np.int32) + order[None, :, :].astype(np.int32), rel_origin, cell
    )
    # border nodes: local 8 on at least one axis
    n = np.arange(BRICK_NODES)
    lz, ly, lx = np.meshgrid(n, n, n, indexing="ij")
    local = np.stack([lx.ravel(), ly.ravel(), lz.ravel()], axis=1)  # (729, 3) in storage order
    on_border = (local == BRICK_CELLS).any(axis=1)
    bl = local[on_border]  # (217, 3)
    prim = bidx[cand][:, None, :] + (bl == BRICK_CELLS)[None, :, :]  # the brick each border node starts
    inside = (prim < np.array([bx, by, bz])).all(axis=2)
    pc = np.where(inside, (prim[..., 2] * by + prim[..., 1]) * bx + prim[..., 0], 0)
    pslot = np.where(inside, slot[pc], -1)  # (n_c, 217)
    glob = base[:, None, :] + bl[None, :, :]
    nx_all, ny_all = BRICK_CELLS * bx + 1, BRICK_CELLS * by + 1
    gid = (glob[..., 2] * ny_all + glob[..., 1]) * nx_all + glob[..., 0]
    lone = pslot < 0
    uniq, inv = np.unique(gid[lone], return_inverse=True)
    upts = np.stack([uniq % nx_all, (uniq // nx_all) % ny_all, uniq // (nx_all * ny_all)], axis=1)
    upts = _device_points(upts, rel_origin, cell)
    dblock, refined = _chunked_points(runner, bpts, cap)
    dlone, refined_u = _chunked_points(runner, upts, cap)
    dblock = dblock.reshape(n_c, -1)
    refined += refined_u
    # storage order (z, y, x) of the block's packet-ordered nodes
    pos = (order[:, 2] * BRICK_NODES + order[:, 1]) * BRICK_NODES + order[:, 0]
    out = np.empty((n_c, BRICK_BYTES), np.float32)
    out[:, pos] = dblock
    # a border node from its starting brick's block: that block's node at local % 8
    inv_pos = np.empty(BRICK_CELLS**3, np.int64)
    inv_pos[((order[:, 2] * BRICK_CELLS + order[:, 1]) * BRICK_CELLS + order[:, 0])] = np.arange(len(order))
    bl8 = bl % BRICK_CELLS
    src = inv_pos[(bl8[:, 2] * BRICK_CELLS + bl8[:, 1]) * BRICK_CELLS + bl8[:, 0]]  # (217,)
    border_pos = np.flatnonzero(on_border)
    vals = np.empty(pslot.shape, np.float32)
    shared = ~lone
    vals[shared] = dblock[pslot[shared], np.broadcast_to(src, pslot.shape)[shared]]
    vals[lone] = dlone[inv]
    out[:, border_pos] = vals
    return out, refined, len(bpts) + len(upts)


def bake_bricks(
    mesh,
    *,
    resolution: int | None = 64,
    cell: float | None = None,
    border: int = 3,
    band_cells: float = BAND_CELLS,
    precision: str = "half",
    device=None,
    source: str = "<mesh>",
) -> BrickField:
    """Bake ``mesh`` into a :class:`BrickField` on the grid :func:`clsdf.bake.bake` would use.

    Parameters
    ----------
    band_cells : half width of the band of stored bricks, in cells (> 0, at most 6.35: 8-bit codes then
        keep the quantization step below 1/20 cell)
    precision : recorded for the settings (the atlas's half/float choice applies to dense fields only)

    Raises
    ------
    UserError : bad mesh or settings
    """
    from clsdf.bake import (
        _F32_SLACK,
        BAKE_VERSION,
        PRECISIONS,
        _device,
        _prepare,
        _Runner,
        build_tree,
        grid_for,
        mesh_hash,
    )

    if cell is not None:
        resolution = None
    if precision not in PRECISIONS:
        raise UserError(f"bake: precision {precision!r} is unknown; expected one of: {', '.join(PRECISIONS)}")
    if not (isinstance(band_cells, int | float) and 0 < band_cells <= 0.05 * CODE_ZERO):
        raise UserError(
            f"bake: band {band_cells!r} cells is not valid; expected a number in (0, {0.05 * CODE_ZERO:.2f}]"
        )
    t0 = time.perf_counter()
    vertices, faces, lo, hi, centre, tri = _prepare(mesh, source)
    origin, cell_, dims = grid_for(lo, hi, resolution=resolution, cell=cell, border=border)
    dev = _device(device)
    runner = _Runner(dev, build_tree(tri))
    rel_origin = origin - centre
    band = float(band_cells) * cell_
    shrink = _F32_SLACK * float((hi - lo).max())
    bx, by, bz = brick_dims(dims)
    # coarse pass: exact distance and robust sign at every brick centre
    kz, ky, kx = np.meshgrid(np.arange(bz), np.arange(by), np.arange(bx), indexing="ij")
    bidx = np.stack([kx.ravel(), ky.ravel(), kz.ravel()], axis=1)
    cpts = (rel_origin + cell_ * (BRICK_CELLS * bidx + BRICK_CELLS / 2)).astype(np.float32)
    dc, refined = _chunked_points(runner, cpts)
    t_coarse = time.perf_counter() - t0
    half_diag = math.sqrt(3) * BRICK_CELLS / 2 * cell_
    cand = np.flatnonzero(np.abs(dc) <= band + half_diag + shrink)
    # nodes farther than the band (and the keep test's sqrt(3)/2 cell) store the band's clamp: their exact
    # distance is not needed, so the search stops there (the sign still comes from the winding number)
    cap = band + cell_ + 2 * shrink
    dn, refined_n, n_node_pts = _brick_nodes(runner, rel_origin, cell_, bidx, cand, (bx, by, bz), cap)
    keep = np.abs(dn).min(axis=1, initial=np.inf) <= band + math.sqrt(3) / 2 * cell_ + shrink
    kept = cand[keep]
    mag = np.maximum(np.abs(dn[keep]) - shrink, 0.0)
    codes = quantize(np.sign(dn[keep]) * mag, band).reshape(-1, BRICK_NODES, BRICK_NODES, BRICK_NODES)
    index = np.full(bx * by * bz, -1, np.int32)
    index[kept] = np.arange(len(kept), dtype=np.int32)
    dcs = (np.sign(dc) * np.maximum(np.abs(dc) - shrink, 0.0)).astype(np.float32)
    settings = {
        "resolution": resolution,
        "cell": None if cell is None else float(cell),
        "border": border,
        "precision": precision,
        "storage": "bricks",
        "band_cells": float(band_cells),
        "version": BAKE_VERSION,
        "bricks_version": BRICKS_VERSION,
    }
    info = {
        "triangles": len(faces),
        "seconds": time.perf_counter() - t0,
        "coarse_seconds": t_coarse,
        "candidates": int(len(cand)),
        "points": int(len(cpts) + n_node_pts),
        "refined_points": int(refined + refined_n),
        "margin": float(min((lo - origin).min(), (origin + cell_ * (np.array(dims) - 1) - hi).min())),
        "device": dev.profile.name,
    }
    bf = BrickField(
        index.reshape(bz, by, bx),
        dcs.reshape(bz, by, bx),
        codes,
        np.asarray(origin, np.float64),
        cell_,
        dims,
        band,
        precision,
        mesh_hash(vertices, faces),
        settings,
        info,
    )
    info["lost_nodes"] = lost_nodes(bf)
    return bf
