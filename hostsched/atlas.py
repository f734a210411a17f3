"""The field atlas: all distance grids in one device buffer, a descriptor per grid (kernels/include/field.h).

Grids are stored once however many objects use them (instancing): :meth:`Atlas.add` returns the same index
for the same key. Storage is half by default, rounded toward zero exactly as ``vstore_half_rtz`` does (so a
stored magnitude never grows: a conservative distance stays conservative), or float.

Sparse brick fields (:class:`BrickGrid`, clsdf/bricks.py) share the same buffer: after the dense elements
come each brick field's indirection entries (int32 brick index, float32 centre distance), then one pool of
every brick field's 9^3-byte bricks; their descriptors hold byte offsets and a quantization step > 0 (0 marks
a dense field). The buffer is one allocation however many storages a scene mixes, so kernels keep their
arguments.

This module takes plain arrays (:class:`Grid`, :class:`BrickGrid`): hostsched never imports clsdf.
``clsdf.bake.Field.grid()`` and ``clsdf.bricks.BrickField.grid()`` convert.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

#: numpy twin of ``FieldDesc`` in kernels/include/field.h (64 bytes)
FIELD_DESC_DTYPE = np.dtype(
    {
        "names": ["origin", "cell", "hi", "inv_cell", "dims", "offset", "margin", "slack", "pool", "qstep"],
        "formats": [("<f4", 3), "<f4", ("<f4", 3), "<f4", ("<i4", 3), "<u4", "<f4", "<f4", "<u4", "<f4"],
        "offsets": [0, 12, 16, 28, 32, 44, 48, 52, 56, 60],
        "itemsize": 64,
    }
)
PRECISIONS = ("half", "float")
# trilinear interpolation of a 1-Lipschitz function exceeds it by at most the weighted mean distance to the
# corners, <= sqrt(sum t(1-t)) cell <= sqrt(3)/2 cell (field.h's outside term subtracts it)
SLACK_CELLS = math.sqrt(3) / 2
BRICK_CELLS = 8  # clsdf/bricks.py: cells per brick side; a brick holds (BRICK_CELLS + 1)^3 byte codes
BRICK_BYTES = (BRICK_CELLS + 1) ** 3
ENTRY_ALIGN = 8  # an indirection entry: int32 brick index, float32 centre distance (int2 in field.h)
CODE_ZERO = 127  # code of distance 0: value = (code - CODE_ZERO) * band / CODE_ZERO


@dataclass(frozen=True, eq=False)
class Grid:
    """One distance grid.

    Attributes
    ----------
    values : (nz, ny, nx) float32, node samples, x fastest
    origin : (3,) float, position of node (0, 0, 0)
    cell : node spacing
    margin : distance the surface keeps from the grid's box on every side (0 if unknown)
    """

    values: np.ndarray
    origin: tuple[float, float, float] | np.ndarray
    cell: float
    margin: float = 0.0


@dataclass(frozen=True, eq=False)
class BrickGrid:
    """One sparse brick field (clsdf/bricks.py has the layout).

    Attributes
    ----------
    index : (bz, by, bx) int32, pool index of each brick cell's brick (within this grid), -1 where empty
    centre : (bz, by, bx) float32, signed distance at each brick's centre
    codes : (n_bricks, 9, 9, 9) uint8
    origin, cell : as :class:`Grid`
    dims : (nx, ny, nz) node counts of the field's box
    band : the codes' half range, mesh units
    margin : as :class:`Grid`
    """

    index: np.ndarray
    centre: np.ndarray
    codes: np.ndarray
    origin: tuple[float, float, float] | np.ndarray
    cell: float
    dims: tuple[int, int, int]
    band: float
    margin: float = 0.0


def half_rtz_bits(values: np.ndarray) -> np.ndarray:
    """float32 -> half bits (uint16), rounded toward zero like ``vstore_half_rtz``.

    numpy rounds to nearest even; where that grew the magnitude, step one ulp toward zero. Overflow
    saturates at 65504 (toward zero never reaches infinity); NaN stays NaN.
    """
    v = np.asarray(values, np.float32)
    with np.errstate(over="ignore", invalid="ignore"):
        h = v.astype(np.float16)
        grew = np.abs(h.astype(np.float32)) > np.abs(v)
    h = np.where(grew, np.nextafter(h, np.float16(0)), h)
    return h.view(np.uint16)


class Atlas:
    """Grids packed into one buffer; build on the host, then :meth:`upload`.

    Parameters
    ----------
    precision : 'half' (default, rounded toward zero) or 'float': the dense grids' elements
    """

    def __init__(self, precision: str = "half"):
        if precision not in PRECISIONS:
            raise ValueError(f"Atlas precision {precision!r}; expected one of: {', '.join(PRECISIONS)}")
        self.precision = precision
        self._esize = 2 if precision == "half" else 4
        self._keys: dict[Hashable, int] = {}
        self._chunks: list[np.ndarray] = []
        self._descs: list[tuple] = []
        self._bricks: dict[int, BrickGrid] = {}  # descriptor index -> brick grid, laid out in data()
        self._size = 0
        self._held: list[Grid | BrickGrid] = []  # keyed by id(): the grids must outlive the atlas

    def __len__(self) -> int:
        return len(self._descs)

    def add(self, grid: Grid | BrickGrid, key: Hashable | None = None) -> int:
        """Add ``grid`` unless ``key`` (default: the grid object itself) is already in; return its index."""
        k = ("id", id(grid)) if key is None else ("key", key)
        if k in self._keys:
            return self._keys[k]
        if isinstance(grid, BrickGrid):
            self._add_bricks(grid)
        else:
            self._add_dense(grid)
        idx = len(self._descs) - 1
        self._keys[k] = idx
        if key is None:
            self._held.append(grid)
        return idx

    def _desc(self, origin, cell: float, dims, offset: int, margin: float, pool: int, qstep: float) -> tuple:
        o = np.asarray(origin, np.float64)
        hi = o + cell * (np.array(dims) - 1)
        return (o, cell, hi, 1.0 / cell, tuple(dims), offset, float(margin), SLACK_CELLS * cell, pool, qstep)

    def _add_dense(self, grid: Grid) -> None:
        vals = np.asarray(grid.values, np.float32)
        if vals.ndim != 3 or min(vals.shape) < 2:
            raise ValueError(f"Atlas grid values must be (nz, ny, nx) with every side >= 2, got {vals.shape}")
        if (self._size + vals.size) * self._esize >= 2**32:
            raise ValueError("Atlas: more than 4 GiB; FieldDesc offsets are 32-bit")
        nz, ny, nx = vals.shape
        flat = half_rtz_bits(vals.reshape(-1)) if self.precision == "half" else vals.reshape(-1)
        self._descs.append(
            self._desc(grid.origin, float(grid.cell), (nx, ny, nz), self._size, grid.margin, 0, 0)
        )
        self._chunks.append(flat)
        self._size += vals.size

    def _add_bricks(self, g: BrickGrid) -> None:
        nx, ny, nz = (int(n) for n in g.dims)
        want = tuple(max(1, -(-(n - 1) // BRICK_CELLS)) for n in (nz, ny, nx))
        if min(nx, ny, nz) < 2 or g.index.shape != want or g.centre.shape != want:
            raise ValueError(f"Atlas brick grid: index {g.index.shape} does not cover {nx}x{ny}x{nz} nodes")
        if g.codes.ndim != 4 or g.codes.shape[1:] != (BRICK_CELLS + 1,) * 3 or g.codes.dtype != np.uint8:
            raise ValueError(f"Atlas brick grid: codes must be (n, 9, 9, 9) uint8, got {g.codes.shape}")
        if not (g.band > 0):
            raise ValueError(f"Atlas brick grid: band {g.band} must be > 0")
        # offsets are filled in by _layout (they depend on everything added)
        self._descs.append(
            self._desc(g.origin, float(g.cell), (nx, ny, nz), 0, g.margin, 0, g.band / CODE_ZERO)
        )
        self._bricks[len(self._descs) - 1] = g

    def _layout(self) -> tuple[list[tuple], np.ndarray]:
        """Descriptors with the brick offsets, and the buffer's bytes."""
        parts = [c.view(np.uint8) for c in self._chunks]
        pos = self._size * self._esize
        descs = list(self._descs)
        pad = -pos % ENTRY_ALIGN
        parts.append(np.zeros(pad, np.uint8))
        pos += pad
        entries = {}
        first = 0  # pool index of each grid's first brick
        for i, g in self._bricks.items():
            e = np.empty((g.index.size, 2), np.int32)
            idx = g.index.reshape(-1).astype(np.int64)
            e[:, 0] = np.where(idx >= 0, idx + first, -1)
            e[:, 1] = np.ascontiguousarray(g.centre, np.float32).reshape(-1).view(np.int32)
            entries[i] = pos // ENTRY_ALIGN
            parts.append(e.reshape(-1).view(np.uint8))
            pos += e.nbytes
            first += g.codes.shape[0]
        pool = pos
        for g in self._bricks.values():
            parts.append(np.ascontiguousarray(g.codes).reshape(-1))
            pos += g.codes.size
        if pos >= 2**32:
            raise ValueError("Atlas: more than 4 GiB; FieldDesc offsets are 32-bit")
        parts.append(np.zeros(-pos % self._esize, np.uint8))
        for i in self._bricks:
            d = list(descs[i])
            d[5], d[8] = entries[i], pool
            descs[i] = tuple(d)
        return descs, np.concatenate(parts) if parts else np.zeros(0, np.uint8)

    def data(self) -> np.ndarray:
        """The atlas contents: uint16 half bits or float32 elements (brick sections reinterpreted)."""
        dt = np.uint16 if self.precision == "half" else np.float32
        raw = self._layout()[1]
        return raw.view(dt) if raw.size else np.zeros(1, dt)

    def descriptors(self) -> np.ndarray:
        """(n_fields,) FIELD_DESC_DTYPE."""
        return np.array(self._layout()[0], dtype=FIELD_DESC_DTYPE)

    @property
    def nbytes(self) -> int:
        """Device bytes of every field: dense elements, brick entries and bricks."""
        return self._size * self._esize + sum(g.index.size * 8 + g.codes.size for g in self._bricks.values())

    def build_options(self) -> list[str]:
        """The build key field.h needs."""
        return [f"-DFIELD_HALF={1 if self.precision == 'half' else 0}"]

    def upload(self, context: cl.Context) -> tuple[cl.Buffer, cl.Buffer]:
        """``(atlas, descriptors)`` read-only device buffers."""
        mf = cl.mem_flags
        descs, raw = self._layout()
        dt = np.uint16 if self.precision == "half" else np.float32
        data = raw.view(dt) if raw.size else np.zeros(1, dt)
        desc = np.array(descs, dtype=FIELD_DESC_DTYPE) if descs else np.zeros(1, FIELD_DESC_DTYPE)
        a = cl.Buffer(context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=data)
        d = cl.Buffer(context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=desc)
        return a, d

    def stored_values(self, index: int) -> np.ndarray:
        """Dense grid ``index`` as the device reads it: (nz, ny, nx) float32."""
        if index in self._bricks:
            raise ValueError(f"Atlas field {index} is a brick field; it has no dense values")
        d = self._descs[index]
        nx, ny, nz = d[4]
        flat = self._chunks[sum(1 for i in range(index) if i not in self._bricks)]
        vals = flat.view(np.float16).astype(np.float32) if self.precision == "half" else flat
        return vals.reshape(nz, ny, nx)
