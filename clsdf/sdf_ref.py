"""Float64 numpy twins of ``kernels/include/sdf.h``: same names, same arguments, same conventions.

Points are ``(n, 3) float64`` arrays, distances ``(n,) float64``; parameters are plain floats in the order the
OpenCL functions take them (half extents / radii). The code generator's tests can evaluate a scene tree with
these and compare it with the generated kernel; :mod:`clsdf.reference` traces scenes with them in float64.
``tests/test_sdf.py`` checks each twin against a distance computed without it (dense surface samples or root
finding), so a twin is a reference, not a transcription. (``tests/sdf_ref.py`` re-exports this module.)
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "dom_repeat",
    "dom_repeat1",
    "dom_repeat_limited",
    "op_extrude",
    "op_intersect",
    "op_smooth_intersect",
    "op_smooth_subtract",
    "op_smooth_union",
    "op_subtract",
    "op_union",
    "sd_box",
    "sd_capsule",
    "sd_cone",
    "sd_cone2",
    "sd_cone_sc",
    "sd_cylinder",
    "sd_ellipsoid",
    "sd_plane",
    "sd_round_box",
    "sd_sphere",
    "sd_torus",
    "sd_tri_prism",
]

_SQRT3 = float(np.sqrt(3.0))


def _len2(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.sqrt(x * x + y * y)


def sd_cone2(w: np.ndarray, y: np.ndarray, s: float, c: float, hgt: float) -> np.ndarray:
    """Signed distance in the (w >= 0, y) half plane to a half triangle: apex (0, 0), slant at a half-angle
    with sine ``s`` and cosine ``c`` from the -y axis, base on ``y = -hgt``. ``w, y : (n,) float64``."""
    slant = hgt / c
    base = hgt * s / c
    t = np.clip(w * s - y * c, 0.0, slant)
    da = (w - t * s) ** 2 + (y + t * c) ** 2
    db = (w - np.clip(w, 0.0, base)) ** 2 + (y + hgt) ** 2
    d = np.sqrt(np.minimum(da, db))
    inside = (w * c + y * s < 0.0) & (y > -hgt)
    return np.where(inside, -d, d)


def op_extrude(d2: np.ndarray, z: np.ndarray, hz: float) -> np.ndarray:
    """A 2-D signed distance ``d2 : (n,)`` extruded to ``|z| <= hz``: exact."""
    dz = np.abs(z) - hz
    return np.minimum(np.maximum(d2, dz), 0.0) + _len2(np.maximum(d2, 0.0), np.maximum(dz, 0.0))


def sd_sphere(p: np.ndarray, r: float) -> np.ndarray:
    """Exact. ``p : (n, 3) float64`` -> ``(n,) float64``."""
    return np.linalg.norm(p, axis=1) - r


def sd_box(p: np.ndarray, hx: float, hy: float, hz: float) -> np.ndarray:
    """Exact; half extents."""
    q = np.abs(p) - np.array([hx, hy, hz])
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def sd_round_box(p: np.ndarray, hx: float, hy: float, hz: float, r: float) -> np.ndarray:
    """Exact; outer half extents, edge radius ``r <= min(h)``."""
    return sd_box(p, hx - r, hy - r, hz - r) - r


def sd_torus(p: np.ndarray, major: float, minor: float) -> np.ndarray:
    """Exact; ring in the XZ plane."""
    return _len2(_len2(p[:, 0], p[:, 2]) - major, p[:, 1]) - minor


def sd_cylinder(p: np.ndarray, r: float, hh: float) -> np.ndarray:
    """Exact; axis Y, radius ``r``, half height ``hh``."""
    return op_extrude(_len2(p[:, 0], p[:, 2]) - r, p[:, 1], hh)


def sd_capsule(
    p: np.ndarray, ax: float, ay: float, az: float, bx: float, by: float, bz: float, r: float
) -> np.ndarray:
    """Exact; segment a-b, radius ``r``."""
    a = np.array([ax, ay, az])
    u = np.array([bx, by, bz]) - a
    uu = float(u @ u)
    q = p - a
    t = np.clip(q @ u / uu, 0.0, 1.0) if uu > 0.0 else np.zeros(len(p))
    return np.linalg.norm(q - t[:, None] * u, axis=1) - r


def sd_cone_sc(p: np.ndarray, s: float, c: float, hh: float) -> np.ndarray:
    """Exact; :func:`sd_cone` with the half-angle's sine and cosine."""
    return sd_cone2(_len2(p[:, 0], p[:, 2]), p[:, 1] - hh, s, c, 2.0 * hh)


def sd_cone(p: np.ndarray, angle: float, hh: float) -> np.ndarray:
    """Exact; apex at ``y = +hh``, base of radius ``2 hh tan(angle)`` at ``y = -hh``, angle in radians."""
    return sd_cone_sc(p, float(np.sin(angle)), float(np.cos(angle)), hh)


def sd_plane(p: np.ndarray, nx: float, ny: float, nz: float, offset: float) -> np.ndarray:
    """Exact for a unit normal."""
    return p @ np.array([nx, ny, nz]) - offset


def sd_ellipsoid(p: np.ndarray, rx: float, ry: float, rz: float) -> np.ndarray:
    """Bound (see sdf.h): ``max((g - 1) min(r), |p| - max(r), sd_box(p, r))`` with ``g = |p / r|``."""
    r = np.array([rx, ry, rz])
    g = np.linalg.norm(p / r, axis=1)
    d = np.maximum((g - 1.0) * r.min(), np.linalg.norm(p, axis=1) - r.max())
    return np.maximum(d, sd_box(p, rx, ry, rz))


def sd_tri_prism(p: np.ndarray, hw: float, hd: float) -> np.ndarray:
    """Exact; equilateral triangle of side ``2 hw`` in XY, apex +Y, bounding box centred, ``|z| <= hd``."""
    hgt = _SQRT3 * hw
    d2 = sd_cone2(np.abs(p[:, 0]), p[:, 1] - 0.5 * hgt, 0.5, 0.5 * _SQRT3, hgt)
    return op_extrude(d2, p[:, 2], hd)


def op_union(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """min."""
    return np.minimum(a, b)


def op_intersect(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """max."""
    return np.maximum(a, b)


def op_subtract(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a minus b: max(a, -b)."""
    return np.maximum(a, -b)


def op_smooth_union(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Quadratic smooth min with blend radius ``k``; min for ``k <= 0``."""
    if k <= 0.0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * k / 4.0


def op_smooth_intersect(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Smooth max, ``-smin(-a, -b)``; max for ``k <= 0``."""
    return -op_smooth_union(-a, -b, k)


def op_smooth_subtract(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Smooth ``max(a, -b)``."""
    return op_smooth_intersect(a, -b, k)


def dom_repeat1(x: np.ndarray, period: float, n: float | None = None) -> np.ndarray:
    """One axis: ``x`` relative to the nearest multiple of ``period`` (0: unchanged), copy index
    clamped to ``[-n, n]`` when ``n`` is given."""
    if period <= 0.0:
        return x
    k = np.floor(x / period + 0.5)
    if n is not None:
        k = np.clip(k, -n, n)
    return x - period * k


def dom_repeat(p: np.ndarray, px: float, py: float, pz: float) -> np.ndarray:
    """Infinite repetition. ``p : (n, 3) float64`` -> ``(n, 3) float64``."""
    return np.stack([dom_repeat1(p[:, i], per) for i, per in enumerate((px, py, pz))], axis=1)


def dom_repeat_limited(
    p: np.ndarray, px: float, py: float, pz: float, nx: float, ny: float, nz: float
) -> np.ndarray:
    """Repetition with ``n`` copies on each side per axis. ``(n, 3) float64`` -> ``(n, 3) float64``."""
    per, cnt = (px, py, pz), (nx, ny, nz)
    return np.stack([dom_repeat1(p[:, i], per[i], cnt[i]) for i in range(3)], axis=1)
