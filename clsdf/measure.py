"""Measuring one setting: render a scene and take its errors against the exact G-buffer and reference image.

Shared by ``clsdf compare --reference``/``tune`` (clsdf/measure_cmd.py), the distributed sweep
(clsdf/dist/sweep.py), the viewer's "measure" button and the trade-off benchmarks; it imports no command
module, so none of them imports another.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

import numpy as np

from . import metrics


@dataclass
class Refs:
    """What a setting is measured against: the exact G-buffer and the ``reference`` preset's image."""

    geometry: object  # clsdf.reference.Reference
    image: np.ndarray  # (H, W, 3) float32 sRGB-encoded values in [0, 1]
    footprint: float


def srgb(color: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 sRGB-encoded values in [0, 1] of a linear colour (as the 8-bit images hold)."""
    from .image import linear_to_srgb8

    return linear_to_srgb8(color[..., :3]).astype(np.float32) / 255.0


def references(scene, settings, width: int | None, height: int | None, device=None) -> Refs:
    """Exact G-buffer and reference image for ``scene`` at this size."""
    from .reference import reference_frame, reference_renderer
    from .render import Renderer

    r = Renderer(scene, device=device, settings=settings, width=width, height=height)
    geo = reference_frame(r)
    img = reference_renderer(r).render(("color",)).color
    return Refs(geo, srgb(img), r.camera().footprint)


def mesh_cell(renderer) -> float | None:
    """The finest mesh field cell of the renderer's scene in world units (None without mesh objects)."""
    fields = getattr(renderer, "fields", {})
    cells = [float(f.cell) * float(renderer.scene.objects[i].scale) for i, f in fields.items()]
    return min(cells) if cells else None


def mesh_hit_cells(renderer, depth: np.ndarray, ref) -> np.ndarray:
    """Each pixel's depth error in its exact hit object's field cells (world units: the cell times the
    object's scale), over pixels whose exact hit is a mesh object and that ``depth`` hits too; ``ref`` a
    :func:`clsdf.reference.reference_frame`. Empty without mesh objects in view."""
    cell_of = np.full(len(renderer.scene.objects), np.inf)
    for i, f in renderer.fields.items():
        cell_of[i] = f.cell * renderer.scene.objects[i].scale
    hit = np.isin(ref.id, list(renderer.fields)) & (ref.depth >= 0) & (depth >= 0)
    return np.abs(depth - ref.depth)[hit] / cell_of[ref.id[hit]]


def measure(
    scene, settings, width: int | None, height: int | None, refs: Refs, device=None, frames: int = 3
) -> dict:
    """Render ``frames`` frames (after one warm-up) and measure the last against ``refs``.

    Returns ``{"ms": median frame ms (sum of stage times), "stages": {stage: median ms}, metric: value, ...,
    "steps": step histogram}``.
    """
    from .render import Renderer

    r = Renderer(scene, device=device, settings=settings, width=width, height=height)
    aovs = ("color", "depth", "normal", "id", "steps")
    r.render(aovs)  # warm-up: first-use costs (buffer allocation, lazy kernel set-up) are not the setting's
    r.profiler.reset()
    totals = []
    for _ in range(max(1, frames)):
        f = r.render(aovs)
        totals.append(sum(f.timings.values()))
    out: dict = {"ms": statistics.median(totals), "stages": r.profiler.stage_medians()}
    out.update(metrics.geometry_metrics(f.aovs, refs.geometry.aovs(), refs.footprint, mesh_cell(r)))
    out.update(metrics.image_metrics(srgb(f.color), refs.image))
    out["steps"] = metrics.step_histogram(f.aovs["steps"], 16, int(r.settings["trace.max_steps"]))
    return out


def within(m: dict, budget: dict[str, float]) -> bool:
    """Whether measured metrics ``m`` meet every budget (``psnr`` at least, the others at most)."""
    for k, v in budget.items():
        x = m.get(k, float("nan"))
        if math.isnan(x):
            return False
        if (x < v) if not metrics.METRICS[k][1] else (x > v):
            return False
    return True
