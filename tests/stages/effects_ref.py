"""Float64 numpy twins of the effect kernels (shadow.cl, ao.cl, upsample.cl, light_cull.cl) for the tests.

Each twin follows its kernel's comment block, not its code: start points from the G-buffer, the same march or
taps, the same weights. Scenes are given as float64 SDFs over (..., 3) camera-relative points.
"""

from __future__ import annotations

import numpy as np

from hostsched.stages.ao import directions
from hostsched.stages.light_cull import CULL_CELL
from hostsched.stages.shadow import MARGIN

MIN_STEP = 0.25  # penumbra.h PENUMBRA_MIN_STEP


def sd_sphere(c, r):
    c = np.asarray(c, np.float64)
    return lambda p: np.linalg.norm(p - c, axis=-1) - r


def sd_plane_y(h):
    return lambda p: p[..., 1] - h


def sd_box(c, half):
    c, half = np.asarray(c, np.float64), np.asarray(half, np.float64)

    def f(p):
        q = np.abs(p - c) - half
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(np.max(q, -1), 0)

    return f


def union(*fs):
    return lambda p: np.min([f(p) for f in fs], 0)


def rep_pixels(width: int, height: int, div: int) -> tuple[np.ndarray, np.ndarray]:
    """Full-resolution pixel (ys, xs) of each low-resolution sample (shadow.cl), as index grids."""
    lw, lh = (width + div - 1) // div, (height + div - 1) // div
    xs = np.minimum(np.arange(lw) * div + div // 2, width - 1)
    ys = np.minimum(np.arange(lh) * div + div // 2, height - 1)
    return np.meshgrid(ys, xs, indexing="ij")


def disc_cover(x):
    """Visible fraction of a disc cut by a straight edge ``x`` radii from its centre (penumbra.h)."""
    c = np.clip(x, -1.0, 1.0)
    return 0.5 + (c * np.sqrt(1.0 - c * c) + np.arcsin(c)) / np.pi


def cap_overlap(t1, t2, th):
    """Solid angle shared by two spherical caps of angular radii t1, t2 whose centres are th apart (exact)."""
    t1, t2, th = np.broadcast_arrays(*(np.asarray(v, np.float64) for v in (t1, t2, th)))
    c1, c2, c = np.cos(t1), np.cos(t2), np.cos(th)
    s1, s2 = np.sin(t1), np.sin(t2)
    part = (th > np.abs(t1 - t2)) & (th < t1 + t2)
    s = np.where(part, np.sin(th), 1.0)
    a = np.arccos(np.clip((c - c1 * c2) / (s1 * s2), -1, 1))
    b = np.arccos(np.clip((c2 - c * c1) / (s * s1), -1, 1))
    g = np.arccos(np.clip((c1 - c * c2) / (s * s2), -1, 1))
    inner = 2 * np.pi * (1 - np.cos(np.minimum(t1, t2)))
    return np.where(part, 2 * (np.pi - a - c1 * b - c2 * g), np.where(th <= np.abs(t1 - t2), inner, 0.0))


def shadow_twin(p, n, t, light, sdf, radius, offset_t, max_steps, least_angle):
    """Visible fraction in [0, 1] of a sphere light of ``radius`` for points p (..., 3), normals n, depths t;
    1 where t < 0. ``least_angle``: the kernels' floor of the light's angular radius (shadow.py)."""
    hit = t >= 0
    start = p + n * (offset_t * t)[..., None]
    tl = np.asarray(light, np.float64) - start
    dist = np.linalg.norm(tl, axis=-1)
    ldir = tl / np.maximum(dist, 1e-30)[..., None]
    clamp_h = MARGIN * dist
    ang = np.maximum(np.minimum(radius / np.maximum(dist, 1e-30), 1.0), least_angle)
    res = np.ones(t.shape)
    s = np.zeros(t.shape)
    run = hit.copy()
    for _ in range(max_steps):
        if not run.any():
            break
        h = np.minimum(sdf(start + ldir * s[..., None]), clamp_h)
        x = h / (ang * np.maximum(s, 1e-30))
        x = np.where((h <= 0) & (s <= 0), -1.0, x)
        x = np.where(h >= clamp_h, 1.0, x)
        res = np.where(run, np.minimum(res, x), res)
        s = np.where(run, s + np.maximum(h, MIN_STEP * ang * s), s)
        run &= (res > -1) & (s < dist)
    return np.where(hit, disc_cover(res), 1.0)


def ao_twin(p, n, t, sdf, radius, taps, dirs, strength, offset_t, angle=50.0):
    """AO factor in [0, 1] (ao.cl's formula); 1 where t < 0."""
    hit = t >= 0
    off = offset_t * t
    start = p + n * off[..., None]
    sg = np.where(n[..., 2] < 0, -1.0, 1.0)
    a = -1.0 / (sg + n[..., 2])
    b = n[..., 0] * n[..., 1] * a
    tu = np.stack([1 + sg * n[..., 0] ** 2 * a, sg * b, -sg * n[..., 0]], -1)
    tv = np.stack([b, sg + n[..., 1] ** 2 * a, -n[..., 1]], -1)
    dtab = directions(dirs, angle).astype(np.float64)
    w = 0.75 ** np.arange(taps)
    occ = np.zeros(t.shape)
    for j in range(dirs):
        dj = dtab[j]
        wdir = tu * dj[0] + tv * dj[1] + n * dj[2]
        for i in range(taps):
            h = radius * (i + 1) / taps
            d = sdf(start + wdir * h)
            hc = h * dj[2]
            occ += w[i] * np.clip((off + hc - d) / hc, 0, 1)
    res = np.clip(1 - strength * occ / (dirs * w.sum()), 0, 1)
    return np.where(hit, res, 1.0)


def upsample_twin(lo, depth, normal, rays, div, method, depth_sigma=0.1, normal_power=8, sigma=0.75):
    """upsample.cl in float64: lo (lh, lw) uint8 to (H, W) float in 0..255 (before rounding)."""
    h, w = depth.shape
    lh, lw = lo.shape
    out = np.full((h, w), 255.0)
    pts = rays * depth[..., None]
    for y in range(h):
        for x in range(w):
            t = depth[y, x]
            if not t >= 0:
                continue
            u, v = (x - div // 2) / div, (y - div // 2) / div
            i0, j0 = int(np.floor(u)), int(np.floor(v))
            fu, fv = u - i0, v - j0
            if method == "nearest":
                ii = min(max(i0 + (fu >= 0.5), 0), lw - 1)
                jj = min(max(j0 + (fv >= 0.5), 0), lh - 1)
                out[y, x] = lo[jj, ii]
                continue
            samples = []
            if method == "bilinear":
                for bb in range(2):
                    for aa in range(2):
                        ww = (fu if aa else 1 - fu) * (fv if bb else 1 - fv)
                        samples.append((min(max(j0 + bb, 0), lh - 1), min(max(i0 + aa, 0), lw - 1), ww))
            else:
                rng = range(0, 2) if method == "bilateral" else range(-1, 3)
                best, best_s = np.inf, None
                for bb in rng:
                    for aa in rng:
                        ii, jj = i0 + aa, j0 + bb
                        if not (0 <= ii < lw and 0 <= jj < lh):
                            continue
                        ww = np.exp(-((ii - u) ** 2) / (2 * sigma**2)) * np.exp(
                            -((jj - v) ** 2) / (2 * sigma**2)
                        )
                        if method == "bilateral":
                            sx, sy = min(ii * div + div // 2, w - 1), min(jj * div + div // 2, h - 1)
                            if not depth[sy, sx] >= 0:
                                continue
                            plane = abs(normal[y, x] @ (pts[sy, sx] - pts[y, x]))
                            nd = max(normal[y, x] @ normal[sy, sx], 0.0)
                            g = plane / depth_sigma
                            ww *= nd**normal_power / (1 + g * g * (1 + 0.5 * g * g))
                            if plane < best:
                                best, best_s = plane, (jj, ii)
                        samples.append((jj, ii, ww))
                if method == "bilateral" and not sum(s[2] for s in samples) > 1e-12:
                    samples = [(*best_s, 1.0)] if best_s is not None else []
            tot = sum(s[2] for s in samples)
            if samples and tot > 0:
                out[y, x] = sum(s[2] * float(lo[s[0], s[1]]) for s in samples) / tot
    return out


def cell_spheres(depth, rays):
    """Per light_cull cell: (centre (3,), radius, t_max) of the cell's hit points, or None where none hit."""
    h, w = depth.shape
    out = {}
    for cy in range((h + CULL_CELL - 1) // CULL_CELL):
        for cx in range((w + CULL_CELL - 1) // CULL_CELL):
            ys, xs = slice(cy * CULL_CELL, (cy + 1) * CULL_CELL), slice(cx * CULL_CELL, (cx + 1) * CULL_CELL)
            t = depth[ys, xs]
            hit = t >= 0
            if not hit.any():
                out[cy, cx] = None
                continue
            r = rays[ys, xs]
            c = r[0, 0] + r[-1, -1]
            c = c / np.linalg.norm(c) * 0.5 * (t[hit].min() + t[hit].max())
            pts = r[hit] * t[hit][:, None]
            out[cy, cx] = (c, float(np.max(np.linalg.norm(pts - c, axis=-1))), float(t[hit].max()))
    return out
