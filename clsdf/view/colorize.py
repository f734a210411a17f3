"""What the page shows of each AOV: (H, W, 3) uint8 images, false colour where a value is not a colour.

depth: near bright, far dark (1 / (1 + t / median)), misses black; normal: n * 0.5 + 0.5; id: a colour per
object from a hash, misses black; steps: a heat map from 0 to ``max_steps``; shadow, AO: grey; thickness: grey
over ``sss.max_thickness``; velocity: pixels per frame as red/green around grey, blue for the magnitude.
"""

from __future__ import annotations

import numpy as np

# A perceptual heat ramp (dark blue, cyan, yellow, red), sampled at 5 stops; steps are interpolated along it.
_HEAT = np.array([[0, 0, 40], [20, 90, 200], [40, 210, 200], [250, 220, 40], [220, 30, 20]], np.float32)


# Linear to 8-bit sRGB through a table: clsdf.image.linear_to_srgb8 (np.power per channel) took 71 ms of a
# 640x360 frame on the loaded 2-core machine, this table 13 ms; within one level of it (tests/test_view.py).
_LUT_N = 1 << 14
_SRGB_LUT = None


def srgb8(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) linear float -> uint8 sRGB, clamped to [0, 1] (NaN as 0), by a 16384-entry table."""
    global _SRGB_LUT
    if _SRGB_LUT is None:
        from clsdf.image import linear_to_srgb8

        _SRGB_LUT = linear_to_srgb8(np.arange(_LUT_N, dtype=np.float64) / (_LUT_N - 1))
    top = np.float32(_LUT_N - 1)
    c = np.multiply(rgb, top, dtype=np.float32)  # one pass to a new array; fmax/fmin send NaN to 0
    np.fmax(c, np.float32(0.0), out=c)
    np.fmin(c, top, out=c)
    c += np.float32(0.5)
    return _SRGB_LUT[c.astype(np.uint16)]


def heat(x: np.ndarray) -> np.ndarray:
    """(H, W) values in [0, 1] -> (H, W, 3) uint8 along the heat ramp."""
    u = np.clip(np.nan_to_num(x), 0.0, 1.0) * (len(_HEAT) - 1)
    i = np.minimum(u.astype(np.int32), len(_HEAT) - 2)
    f = (u - i)[..., None]
    return (_HEAT[i] * (1 - f) + _HEAT[i + 1] * f).astype(np.uint8)


def _grey(x: np.ndarray) -> np.ndarray:
    g = (np.clip(np.nan_to_num(x), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


def id_colors(ids: np.ndarray) -> np.ndarray:
    """(H, W) object indices -> (H, W, 3) uint8: a fixed colour per index (a multiplicative hash)."""
    h = (ids.astype(np.uint32) + np.uint32(1)) * np.uint32(2654435761)
    rgb = np.stack([(h >> 8) & 255, (h >> 16) & 255, (h >> 24) & 255], -1).astype(np.uint8)
    return rgb | np.uint8(48)  # never near black, which is a miss


def colorize(name: str, frame, settings) -> np.ndarray:
    """The image the page shows for AOV ``name`` of ``frame`` (a :class:`clsdf.render.Frame`)."""
    if name == "color":
        return srgb8(frame.color[..., :3])
    a = frame.aovs[name]
    depth = frame.aovs.get("depth")
    miss = depth < 0 if depth is not None else np.zeros(a.shape[:2], bool)
    if name == "depth":
        hit = a[~miss]
        scale = float(np.median(hit)) if hit.size else 1.0
        img = _grey(1.0 / (1.0 + np.maximum(a, 0.0) / max(scale, 1e-9)) * 1.6 - 0.3)
    elif name == "normal":
        img = (np.clip(a * 0.5 + 0.5, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    elif name == "id":
        img = id_colors(a)
    elif name == "steps":
        img = heat(a.astype(np.float32) / max(1, int(settings["trace.max_steps"])))
    elif name == "thickness":
        img = _grey(a / max(float(settings["sss.max_thickness"]), 1e-9))
    elif name == "velocity":
        v = np.asarray(a, np.float32).reshape(*a.shape[:2], -1)[..., :2]
        mag = np.hypot(v[..., 0], v[..., 1])
        img = np.stack([0.5 + v[..., 0] / 16, 0.5 + v[..., 1] / 16, np.minimum(mag / 8, 1)], -1)
        img = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    else:  # shadow, ao: factors in [0, 1]
        img = _grey(a)
    img = np.array(img, copy=True)
    if name != "color":
        img[miss] = 0
    return img
