"""The field atlas: all distance grids in one device buffer, a descriptor per grid (kernels/include/field.h).

Grids are stored once however many objects use them (instancing): :meth:`Atlas.add` returns the same index
for the same key. Storage is half by default, rounded toward zero exactly as ``vstore_half_rtz`` does (so a
stored magnitude never grows: a conservative distance stays conservative), or float.

This module takes plain arrays (:class:`Grid`): hostsched never imports clsdf. ``clsdf.bake.Field`` converts
with ``Grid(field.values, field.origin, field.cell, margin=field.info['margin'])``.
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
        "names": ["origin", "cell", "hi", "inv_cell", "dims", "offset", "margin", "slack", "pad"],
        "formats": [("<f4", 3), "<f4", ("<f4", 3), "<f4", ("<i4", 3), "<u4", "<f4", "<f4", ("<f4", 2)],
        "offsets": [0, 12, 16, 28, 32, 44, 48, 52, 56],
        "itemsize": 64,
    }
)
PRECISIONS = ("half", "float")
# trilinear interpolation of a 1-Lipschitz function exceeds it by at most the weighted mean distance to the
# corners, <= sqrt(sum t(1-t)) cell <= sqrt(3)/2 cell (field.h's outside term subtracts it)
SLACK_CELLS = math.sqrt(3) / 2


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
    precision : 'half' (default, rounded toward zero) or 'float'
    """

    def __init__(self, precision: str = "half"):
        if precision not in PRECISIONS:
            raise ValueError(f"Atlas precision {precision!r}; expected one of: {', '.join(PRECISIONS)}")
        self.precision = precision
        self._keys: dict[Hashable, int] = {}
        self._chunks: list[np.ndarray] = []
        self._descs: list[tuple] = []
        self._size = 0
        self._held: list[Grid] = []  # keyed by id(): the grids must outlive the atlas

    def __len__(self) -> int:
        return len(self._descs)

    def add(self, grid: Grid, key: Hashable | None = None) -> int:
        """Add ``grid`` unless ``key`` (default: the grid object itself) is already in; return its index."""
        k = ("id", id(grid)) if key is None else ("key", key)
        if k in self._keys:
            return self._keys[k]
        vals = np.asarray(grid.values, np.float32)
        if vals.ndim != 3 or min(vals.shape) < 2:
            raise ValueError(f"Atlas grid values must be (nz, ny, nx) with every side >= 2, got {vals.shape}")
        if self._size + vals.size >= 2**32:
            raise ValueError("Atlas: more than 2^32 elements; FieldDesc offsets are 32-bit")
        nz, ny, nx = vals.shape
        flat = half_rtz_bits(vals.reshape(-1)) if self.precision == "half" else vals.reshape(-1)
        o = np.asarray(grid.origin, np.float64)
        cell = float(grid.cell)
        hi = o + cell * (np.array([nx, ny, nz]) - 1)
        self._descs.append(
            (
                o,
                cell,
                hi,
                1.0 / cell,
                (nx, ny, nz),
                self._size,
                float(grid.margin),
                SLACK_CELLS * cell,
                (0, 0),
            )
        )
        self._chunks.append(flat)
        self._size += vals.size
        idx = len(self._descs) - 1
        self._keys[k] = idx
        if key is None:
            self._held.append(grid)
        return idx

    def data(self) -> np.ndarray:
        """The atlas contents: (n_elements,) uint16 half bits or float32."""
        dt = np.uint16 if self.precision == "half" else np.float32
        return np.concatenate(self._chunks) if self._chunks else np.zeros(1, dt)

    def descriptors(self) -> np.ndarray:
        """(n_fields,) FIELD_DESC_DTYPE."""
        return np.array(self._descs, dtype=FIELD_DESC_DTYPE)

    @property
    def nbytes(self) -> int:
        return self._size * (2 if self.precision == "half" else 4)

    def build_options(self) -> list[str]:
        """The build key field.h needs."""
        return [f"-DFIELD_HALF={1 if self.precision == 'half' else 0}"]

    def upload(self, context: cl.Context) -> tuple[cl.Buffer, cl.Buffer]:
        """``(atlas, descriptors)`` read-only device buffers."""
        mf = cl.mem_flags
        data = self.data()
        desc = self.descriptors() if len(self) else np.zeros(1, FIELD_DESC_DTYPE)
        a = cl.Buffer(context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=data)
        d = cl.Buffer(context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=desc)
        return a, d

    def stored_values(self, index: int) -> np.ndarray:
        """Grid ``index`` as the device reads it: (nz, ny, nx) float32."""
        d = self._descs[index]
        nx, ny, nz = d[4]
        flat = self._chunks[index]
        vals = flat.view(np.float16).astype(np.float32) if self.precision == "half" else flat
        return vals.reshape(nz, ny, nx)
