"""Thin features in baked fields: a shell around parts that no node sees from inside.

A part thinner than about a tenth of a cell (a sheet, a blade, a wire) has no field node inside it: every node
around it is outside, so the sampled field never reaches zero there and a sphere tracer passes through. The
sign pattern shows where that happened: the nodes are close to the surface but no node within ``REACH`` cells
of them is well inside (by ``DEEP_CELLS``; a node that lands in a sheet by chance is inside by less and makes
a zero crossing only around itself). Those nodes, and only those, are lowered by the shell
``s`` (``field.thin = s / cell``): the field then reaches zero about ``s`` in front of the part, which renders
as a solid of thickness about ``2 s`` (plus its own) where it would have vanished. Parts that some node sees
from inside keep their distances bit for bit.

What it costs and why it is safe: the lowered values are never above the true distance (a lower bound stays
one, so the tracer never oversteps), the surface of a thickened part moves by at most ``s`` toward the
viewer, and a gap between two surfaces narrower than ``2 s`` that no node sees inside closes.
"""

from __future__ import annotations

import math

import numpy as np

#: how far (in cells) a node well inside keeps its neighbours' distances exact: a part that holds a node this
#: deep is at least a cell thick there, and the field's own zero crossing around it is whole
REACH = 2
#: how deep (in cells) a node must be to count as seeing the part from inside: a node that falls by chance into
#: a sheet a tenth of a cell thick is inside by less than that, and makes a zero crossing only around itself;
#: parts thicker than a fifth of a cell that hold such a node are left as they are
DEEP_CELLS = 0.1
#: trilinear interpolation exceeds a 1-Lipschitz distance by at most sqrt(3)/2 cell (hostsched/atlas.py
#: SLACK_CELLS): nodes this much beyond the shell are lowered too, so that every cell the shell's surface
#: passes through has all its corners lowered and the interpolant crosses zero there, not only near nodes
BAND_CELLS = math.sqrt(3)
#: the shell (cells) from which the trilinear field crosses zero on every line through a lost part
#: (:func:`thicken`, tests/test_thin.py): a field baked with at least this ``field.thin`` is whole
WHOLE_SHELL = math.sqrt(3) / 2


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """``mask`` grown by a cube of ``r`` nodes on every side (a separable max filter, numpy only)."""
    out = mask.copy()
    for axis in range(3):
        grown = out.copy()
        n = out.shape[axis]
        for k in range(1, min(r, n - 1) + 1):
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[axis], hi[axis] = slice(0, n - k), slice(k, n)
            grown[tuple(lo)] |= out[tuple(hi)]
            grown[tuple(hi)] |= out[tuple(lo)]
        out = grown
    return out


def lost_core(values: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """``(core, outside)``: the outside nodes within a cell of the surface that no node ``DEEP_CELLS`` inside
    sees within ``REACH`` cells (a lost part's nodes), and the outside nodes that no such node sees."""
    seen = _dilate(values <= -DEEP_CELLS * cell, REACH)
    outside = (values > 0) & ~seen
    return outside & (values < cell), outside


def lost_nodes(values: np.ndarray, cell: float) -> int:
    """How many nodes of a field lie beside a part that no node sees from inside (:func:`thin_nodes`'s core):
    0 when the sampled field crosses zero around every part of the mesh that it holds."""
    return int(lost_core(values, float(cell))[0].sum())


def thin_nodes(values: np.ndarray, cell: float, shell: float) -> np.ndarray:
    """(nz, ny, nx) bool: the nodes to lower by ``shell`` (mesh units).

    The core: outside nodes within a cell of the surface (a lost part has a node within sqrt(3)/2 cell of
    each of its points) with no node at least ``DEEP_CELLS`` inside within ``REACH`` cells. Around it, the
    outside nodes within ``shell`` plus ``BAND_CELLS`` of the surface that no deep node sees either: every
    corner of a cell that the shell's surface passes through.
    """
    core, outside = lost_core(values, cell)
    if not core.any():
        return core
    band = shell + BAND_CELLS * cell
    return _dilate(core, math.ceil(band / cell)) & outside & (values < band)


def thicken(values: np.ndarray, cell: float, shell_cells: float) -> tuple[np.ndarray, dict]:
    """The field with a shell of ``shell_cells`` cells around its lost thin parts, and what changed.

    Parameters
    ----------
    values : (nz, ny, nx) float32 signed distances (negative inside), in mesh units
    cell : node spacing, mesh units
    shell_cells : the shell in cells (0: unchanged); from sqrt(3)/2 on, the trilinear field crosses zero on
        every line through a lost part (tests/test_thin.py)

    Returns
    -------
    values : (nz, ny, nx) float32, a new array (``values`` itself when nothing changed)
    info : ``{"thin_nodes": n, "shell": s}`` (``s`` in mesh units)
    """
    if not shell_cells > 0:
        return values, {"thin_nodes": 0, "shell": 0.0}
    s = float(shell_cells) * float(cell)
    mask = thin_nodes(values, float(cell), s)
    n = int(mask.sum())
    if not n:
        return values, {"thin_nodes": 0, "shell": s}
    out = values.copy()
    out[mask] = values[mask] - np.float32(s)
    return out, {"thin_nodes": n, "shell": s}
