"""Error metrics of a rendered frame against a reference: geometry (depth, normal, ID, silhouette), step
counts, and image error (PSNR, FLIP).

Conventions. A depth map is ``(H, W)`` radial distance along the unit primary ray, negative (or NaN) where the
ray missed. Depth errors are reported in two units:

- *pixel footprints*: ``|t - t_ref| / (footprint x t_ref)``, where ``footprint`` is the angle one pixel
  subtends (``CameraFrame.footprint``, radians per unit of t): 1 means the hit moved by one pixel's width at
  that distance, the scale the renderer's hit epsilon is given in;
- *field cells*: ``|t - t_ref| / cell`` where a mesh field's cell size (world units) is known;
- *relative*: ``|t - t_ref| / t_ref``, the footprint unit without the camera (what two image files give;
  ``depth_px = depth_rel / footprint``).

Every statistic (``median``, ``p99``, ``max``) is over the pixels where both frames hit; with no such pixel
they are NaN. Rates (ID mismatch, silhouette) are fractions in [0, 1].
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

# metric name -> (what it measures, True when lower is better); the names `clsdf tune --max-error` accepts.
METRICS: dict[str, tuple[str, bool]] = {
    "depth_px_median": ("median depth error, pixel footprints", True),
    "depth_px_p99": ("99th percentile depth error, pixel footprints", True),
    "depth_px_max": ("largest depth error, pixel footprints", True),
    "depth_rel_median": ("median relative depth error |t - t_ref| / t_ref", True),
    "depth_rel_p99": ("99th percentile relative depth error |t - t_ref| / t_ref", True),
    "depth_rel_max": ("largest relative depth error |t - t_ref| / t_ref", True),
    "depth_cell_p99": ("99th percentile depth error, mesh field cells", True),
    "normal_deg_median": ("median normal angle error, degrees", True),
    "normal_deg_p99": ("99th percentile normal angle error, degrees", True),
    "id_mismatch": ("fraction of pixels hit by both with a different object ID", True),
    "silhouette": ("fraction of all pixels that one frame hits and the other misses", True),
    "psnr": ("image PSNR in dB against the reference image (higher is better)", False),
    "flip": ("mean FLIP error against the reference image (0 = equal)", True),
}


def _stats(err: np.ndarray, prefix: str) -> dict[str, float]:
    if err.size == 0:
        return {f"{prefix}_{k}": float("nan") for k in ("median", "p99", "max")}
    return {
        f"{prefix}_median": float(np.median(err)),
        f"{prefix}_p99": float(np.quantile(err, 0.99)),
        f"{prefix}_max": float(np.max(err)),
    }


def hits(depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: where a depth map holds a hit (finite and >= 0)."""
    d = np.asarray(depth, np.float64)
    return np.isfinite(d) & (d >= 0)


def depth_error(
    depth: np.ndarray, ref: np.ndarray, footprint: float, cell: float | None = None
) -> dict[str, float]:
    """Depth error statistics over pixels where both hit.

    Parameters
    ----------
    depth, ref : (H, W) float, radial distance, negative or NaN on a miss
    footprint : radians per pixel (per unit of t)
    cell : a mesh field cell in world units, or None (then the ``depth_cell_*`` keys are left out)

    Returns
    -------
    ``depth_abs_*`` (world units), ``depth_rel_*`` (relative), ``depth_px_*`` (pixel footprints),
    ``depth_cell_*``: each median, p99, max.
    """
    both = hits(depth) & hits(ref)
    t = np.asarray(depth, np.float64)[both]
    tr = np.asarray(ref, np.float64)[both]
    err = np.abs(t - tr)
    out = _stats(err, "depth_abs")
    rel = err / np.maximum(tr, 1e-300)
    out.update(_stats(rel, "depth_rel"))
    out.update(_stats(rel / float(footprint), "depth_px"))
    if cell is not None:
        out.update(_stats(err / float(cell), "depth_cell"))
    return out


def normal_error(normal: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """Angle between normals, degrees, over ``mask``.

    Parameters
    ----------
    normal, ref : (H, W, 3) float unit normals
    mask : (H, W) bool, usually the pixels where both frames hit the same object
    """
    a = np.asarray(normal, np.float64)[mask]
    b = np.asarray(ref, np.float64)[mask]
    # atan2 of |a x b| and a . b: accurate for small angles, where arccos of the dot product is not.
    ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))
    return _stats(ang, "normal_deg")


def id_mismatch(ids: np.ndarray, ref_ids: np.ndarray, depth: np.ndarray, ref_depth: np.ndarray) -> float:
    """Fraction of the pixels hit in both frames whose object IDs differ (0 when none is hit by both)."""
    both = hits(depth) & hits(ref_depth)
    n = int(both.sum())
    if n == 0:
        return 0.0
    return float(np.count_nonzero(np.asarray(ids)[both].astype(np.int64) != np.asarray(ref_ids)[both]) / n)


def silhouette_error(depth: np.ndarray, ref_depth: np.ndarray) -> float:
    """Fraction of all pixels where one frame hits and the other misses."""
    a, b = hits(depth), hits(ref_depth)
    return float(np.count_nonzero(a != b) / a.size)


def step_histogram(steps: np.ndarray, bins: int | np.ndarray = 16, max_steps: int | None = None) -> dict:
    """Histogram of per-pixel step counts.

    Parameters
    ----------
    steps : (H, W) integer step counts (the ``steps`` AOV)
    bins : number of equal bins over ``[0, max_steps]`` or explicit bin edges
    max_steps : upper end of the range (default: the largest count)

    Returns
    -------
    ``{"edges": [...], "counts": [...], "mean": m, "p99": q, "max": x}`` (JSON-serializable).
    """
    s = np.asarray(steps, np.int64).ravel()
    hi = int(max_steps if max_steps is not None else (s.max() if s.size else 1))
    counts, edges = np.histogram(s, bins=bins, range=(0, max(hi, 1)))
    return {
        "edges": [float(e) for e in edges],
        "counts": [int(c) for c in counts],
        "mean": float(s.mean()) if s.size else 0.0,
        "p99": float(np.quantile(s, 0.99)) if s.size else 0.0,
        "max": int(s.max()) if s.size else 0,
    }


def psnr(image: np.ndarray, ref: np.ndarray, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB over all pixels and channels; ``inf`` for equal images.

    ``image, ref : (H, W, C)`` float with values in ``[0, peak]`` (clip HDR or tone-map first).
    """
    a = np.asarray(image, np.float64)
    b = np.asarray(ref, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"psnr: image shapes differ: {a.shape} and {b.shape}")
    mse = float(np.mean((a - b) ** 2))
    if mse == 0.0:
        return float("inf")
    return float(10.0 * np.log10(peak * peak / mse))


def flip(image: np.ndarray, ref: np.ndarray, hdr: bool = False) -> tuple[float, np.ndarray]:
    """Mean FLIP error (NVIDIA's perceptual difference, ``flip-evaluator``) and its per-pixel map.

    Parameters
    ----------
    image, ref : (H, W, 3) float32; LDR: sRGB-encoded values in [0, 1]; HDR: linear, non-negative
    hdr : use HDR-FLIP (exposure sweep) instead of LDR-FLIP

    Returns
    -------
    mean : float in [0, 1]
    error : (H, W) float32 per-pixel FLIP error
    """
    try:
        import flip_evaluator
    except ImportError as exc:  # an optional dependency (the perf extra)
        raise ImportError("FLIP needs the flip-evaluator package: pip install 'clsdf[perf]'") from exc
    a = np.ascontiguousarray(np.asarray(image, np.float32)[..., :3])
    b = np.ascontiguousarray(np.asarray(ref, np.float32)[..., :3])
    if a.shape != b.shape:
        raise ValueError(f"flip: image shapes differ: {a.shape} and {b.shape}")
    if not hdr:
        a, b = np.clip(a, 0.0, 1.0), np.clip(b, 0.0, 1.0)
    else:
        a, b = np.maximum(a, 0.0), np.maximum(b, 0.0)
    err, mean, _ = flip_evaluator.evaluate(b, a, "HDR" if hdr else "LDR", applyMagma=False)
    return float(mean), np.asarray(err, np.float32).reshape(a.shape[:2])


def geometry_metrics(
    test: Mapping[str, np.ndarray], ref: Mapping[str, np.ndarray], footprint: float, cell: float | None = None
) -> dict[str, float]:
    """Depth, normal, ID and silhouette metrics of one frame's AOVs against a reference's.

    ``test`` and ``ref`` map ``depth`` ((H, W) float), and optionally ``normal`` ((H, W, 3) float) and ``id``
    ((H, W) int), as :class:`clsdf.render.Frame` ``aovs`` and :class:`clsdf.reference.Reference` hold them.
    Normals are compared where both hit the same object (an ID mismatch is counted once, as such).
    """
    d, dr = test["depth"], ref["depth"]
    out = depth_error(d, dr, footprint, cell)
    out["silhouette"] = silhouette_error(d, dr)
    both = hits(d) & hits(dr)
    same = both
    if "id" in test and "id" in ref:
        out["id_mismatch"] = id_mismatch(test["id"], ref["id"], d, dr)
        same = both & (np.asarray(test["id"]).astype(np.int64) == np.asarray(ref["id"]))
    if "normal" in test and "normal" in ref:
        out.update(normal_error(test["normal"], ref["normal"], same))
    out["hits"] = int(hits(d).sum())
    out["ref_hits"] = int(hits(dr).sum())
    return out


def image_metrics(image: np.ndarray, ref: np.ndarray, hdr: bool = False) -> dict[str, float]:
    """``psnr`` (over clipped [0, 1] values) and ``flip`` of ``image`` against ``ref``, (H, W, >=3) float."""
    a = np.asarray(image, np.float32)[..., :3]
    b = np.asarray(ref, np.float32)[..., :3]
    out = {"psnr": psnr(np.clip(a, 0, 1), np.clip(b, 0, 1))}
    try:
        out["flip"] = flip(a, b, hdr)[0]
    except ImportError:
        out["flip"] = float("nan")
    return out


def heatmap(error: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """A per-pixel error map as an (H, W, 3) float32 linear-RGB image: black (0) through red and yellow to
    white (``vmax``, default the map's 99th percentile, or 1 for an all-zero map)."""
    e = np.nan_to_num(np.asarray(error, np.float64), nan=0.0, posinf=0.0)
    top = float(vmax) if vmax is not None else float(np.quantile(e, 0.99)) if e.size else 1.0
    x = np.clip(e / (top if top > 0 else 1.0), 0.0, 1.0)
    rgb = np.stack([np.clip(3 * x, 0, 1), np.clip(3 * x - 1, 0, 1), np.clip(3 * x - 2, 0, 1)], -1)
    return (rgb**2.2).astype(np.float32)  # linear values, so the sRGB encoding of the output undoes the gamma


def format_metrics(m: Mapping[str, float]) -> str:
    """One ``name value`` line per metric, in :data:`METRICS` order first, then the rest."""
    keys = [k for k in METRICS if k in m] + [k for k in m if k not in METRICS]
    lines = []
    for k in keys:
        v = m[k]
        lines.append(f"  {k:20s} {v:d}" if isinstance(v, int) else f"  {k:20s} {v:.6g}")
    return "\n".join(lines)
