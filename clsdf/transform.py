"""Rigid transforms in the scene files' convention: rotations in degrees about X, then Y, then Z, and boxes.

The one home of the convention: the code generator (clsdf/codegen.py), the loader's animation
(clsdf/animation.py), the reference tracer and the host tables all take it from here. Pure numpy, imports no
other clsdf module (so scene, animation and codegen can all use it without importing each other).
"""

from __future__ import annotations

import functools
import math

import numpy as np

INF = float("inf")


def rotation_matrix(deg_xyz) -> np.ndarray:
    """``world_from_local`` rotation, applied X then Y then Z (``Rz @ Ry @ Rx``), float64 (a new array)."""
    return rotation_shared(tuple(float(a) for a in deg_xyz)).copy()


# Scenes of many objects ask for the same few rotations (and bounds) every frame, from several host tables:
# a cache keeps their host time from growing with the object count (20,000 objects: 4.6 s of the first
# frame before, perf/instancing.py). The function is pure; rotation_matrix hands out copies.
@functools.lru_cache(maxsize=1 << 16)
def rotation_shared(deg_xyz: tuple[float, float, float]) -> np.ndarray:
    """:func:`rotation_matrix` of a tuple, the cached array itself: read it, never write it."""
    ax, ay, az = (math.radians(a) for a in deg_xyz)
    cx, sx, cy, sy, cz, sz = (
        math.cos(ax),
        math.sin(ax),
        math.cos(ay),
        math.sin(ay),
        math.cos(az),
        math.sin(az),
    )
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the box [lo, hi]."""
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def transform_box(lo, hi, translate, rotate_deg, scale) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds of a local box after ``world = R (s local) + t``."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return np.full(3, -INF), np.full(3, INF)
    c = box_corners(lo, hi) * float(scale)
    c = c @ rotation_matrix(rotate_deg).T + np.asarray(translate, np.float64)
    return c.min(0), c.max(0)
