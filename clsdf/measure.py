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


def _field_cells(renderer) -> np.ndarray:
    """Each object's field cell in world units (the cell times the object's scale); inf for analytic ones."""
    cell_of = np.full(max(1, len(renderer.scene.objects)), np.inf)
    for i, f in getattr(renderer, "fields", {}).items():
        cell_of[i] = f.cell * renderer.scene.objects[i].scale
    return cell_of


def _mesh_hits(renderer, depth: np.ndarray, ref) -> np.ndarray:
    """The pixels whose exact hit is a mesh object and that ``depth`` hits too."""
    return np.isin(ref.id, list(getattr(renderer, "fields", {}))) & (ref.depth >= 0) & (depth >= 0)


def mesh_hit_cells(renderer, depth: np.ndarray, ref) -> np.ndarray:
    """Each pixel's depth error in its exact hit object's field cells (world units: the cell times the
    object's scale), over pixels whose exact hit is a mesh object and that ``depth`` hits too; ``ref`` a
    :func:`clsdf.reference.reference_frame`. Empty without mesh objects in view."""
    hit = _mesh_hits(renderer, depth, ref)
    return np.abs(depth - ref.depth)[hit] / _field_cells(renderer)[ref.id[hit]]


# A depth step between neighbours, in the pixel's own field cells, that makes an outline (an object over
# itself: an arm before the body). Steps along a smooth surface seen at a slant stay well below it at the
# sizes measured (perf.refine).
OUTLINE_STEP_CELLS = 3.0


def outline_pixels(ref, cell_of: np.ndarray, step: float = OUTLINE_STEP_CELLS) -> np.ndarray:
    """(H, W) bool: the pixels of the exact G-buffer ``ref`` on an outline, where a 4-neighbour is another
    object or a miss, or lies more than ``step`` of the pixel's object's cells ``cell_of`` nearer or farther.

    At an outline, a field whose surface lies a fraction of a cell off the mesh puts a grazing ray on the
    other side of it (the background, or the part behind), many cells from the exact depth, however the
    tracer ends its march; elsewhere the depth error is the field's offset over the cosine. Measured apart,
    the two shares show what the tracer gives away and what the field's resolution does."""
    rid = np.asarray(ref.id, np.int64)
    depth = np.where(ref.depth >= 0, np.asarray(ref.depth, np.float64), np.inf)
    ids = np.where(ref.depth >= 0, rid, -1)
    cell = np.asarray(cell_of, np.float64)[np.clip(rid, 0, len(cell_of) - 1)]
    cell = np.where(np.isfinite(cell), cell, np.inf)  # analytic objects: only another ID makes an outline
    pid = np.pad(ids, 1, mode="edge")
    pdp = np.pad(depth, 1, mode="edge")
    out = np.zeros(ids.shape, bool)
    h, w = ids.shape
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nid = pid[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        nd = pdp[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        with np.errstate(invalid="ignore"):
            out |= (nid != ids) | (np.abs(nd - depth) > step * cell)
    return out


def mesh_hit_split(renderer, depth: np.ndarray, ref) -> tuple[np.ndarray, np.ndarray]:
    """:func:`mesh_hit_cells` split by :func:`outline_pixels`: the errors away from outlines, then at them."""
    cell_of = _field_cells(renderer)
    hit = _mesh_hits(renderer, depth, ref)
    edge = outline_pixels(ref, cell_of)
    err = np.abs(depth - ref.depth) / cell_of[np.clip(ref.id, 0, len(cell_of) - 1)]
    return err[hit & ~edge], err[hit & edge]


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
