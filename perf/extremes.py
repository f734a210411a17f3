"""Numerical stability at the extremes (issue 8): every extreme case rendered and measured.

    ./run python -m perf.extremes [--quick] [--json PATH] [--md PATH]

Each case is a function ``case(dev) -> dict`` that renders on the real device and returns what it measured:
``error`` (the case's headline error, its unit in ``unit``), ``steps`` (largest step count of any primary
ray), ``ms`` (wall time of ``Renderer.render`` summed over the case's frames, read-back included;
``build_ms`` the constructions, program builds included), ``nonfinite`` (NaN/Inf values over every AOV and the
colour of every frame the case rendered; 0 is the only good value) and case-specific figures.
``tests/test_extremes.py`` calls the same functions and asserts on their figures, so the table in
``perf/results/extremes.md`` is what the tests check. ``--quick`` leaves out the 4096x2160 frame and the
cross-device runs.

References are independent float64 numpy: closed-form ray-sphere, ray-box (slabs) and ray-plane hits, and
the exact float64 distance of the true surface at every rendered hit point (``surface_px``; for a box mesh,
its analytic box twin through :mod:`clsdf.reference`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from clsdf import metrics
from clsdf.render import AOVS, Frame, Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "perf" / "results"
PSNR_SAME = 50.0  # dB: "the same image" for the large-coordinate and scale cases (measured: >= 116 dB)


# ---- helpers ---------------------------------------------------------------------------------------


def scene(
    objects: list[dict],
    camera: dict | None = None,
    lights: list[dict] | None = None,
    settings: dict | None = None,
) -> Scene:
    """A scene from dicts (tests/util.py's shape): default camera at z = 5 looking at the origin, 32x24."""
    cam = {
        "position": [0.0, 0.0, 5.0],
        "target": [0.0, 0.0, 0.0],
        "up": [0.0, 1.0, 0.0],
        "fov": 40.0,
        "resolution": [32, 24],
    }
    cam.update(camera or {})
    data: dict = {
        "camera": cam,
        "materials": {"m": {"color": [0.8, 0.8, 0.8]}},
        "objects": [{"material": "m", **o} for o in objects],
    }
    if lights:
        data["lights"] = lights
    if settings:
        nested: dict = {}
        for k, v in settings.items():
            head, _, tail = k.partition(".")
            nested.setdefault(head, {})[tail] = v
        data["settings"] = nested
    return Scene.from_dict(data)


def nonfinite(f: Frame) -> int:
    """NaN and Inf values over the colour, every decoded AOV and every raw buffer read back."""
    arrays = [f.color] if f.color is not None else []
    arrays += list(f.aovs.values()) + list(f.raw.values())
    return int(sum(int((~np.isfinite(a)).sum()) for a in arrays if a.dtype.kind == "f"))


class Run:
    """Renders frames for one case and accumulates steps, time and non-finite counts over all of them."""

    def __init__(self, dev):
        self.dev = dev
        self.ms = 0.0
        self.build_ms = 0.0
        self.steps = 0
        self.nonfinite = 0
        self.frames = 0

    def render(
        self,
        sc: Scene,
        aovs: tuple[str, ...] = AOVS,
        width: int | None = None,
        height: int | None = None,
        **settings,
    ) -> tuple[Renderer, Frame]:
        s = Settings.build(scene_settings=sc.settings, overrides=settings)
        t0 = time.perf_counter()
        r = Renderer(sc, device=self.dev, settings=s, width=width, height=height)
        t1 = time.perf_counter()
        f = r.render(aovs)
        self.build_ms += 1e3 * (t1 - t0)  # program builds (cached per process and by PoCL) and uploads
        self.ms += 1e3 * (time.perf_counter() - t1)
        if "steps" in f.aovs:
            self.steps = max(self.steps, int(f.aovs["steps"].max()))
        self.nonfinite += nonfinite(f)
        self.frames += 1
        return r, f

    def result(self, error: float, unit: str, **extra) -> dict:
        return {
            "error": float(error),
            "unit": unit,
            "steps": self.steps,
            "ms": round(self.ms, 1),
            "build_ms": round(self.build_ms, 1),
            "nonfinite": self.nonfinite,
            "frames": self.frames,
            **extra,
        }


def rays(r: Renderer) -> tuple[np.ndarray, np.ndarray]:
    """World origin (3,) and unit primary rays (H, W, 3) float64 of a renderer's camera."""
    cam = r.camera()
    return np.asarray(cam.position, np.float64), np.asarray(cam.rays(), np.float64)


def hit_spheres(
    o: np.ndarray, d: np.ndarray, centres: np.ndarray, radii: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest ray-sphere hit (float64): t (H, W) (inf on a miss; 0 from inside) and the sphere index (-1)."""
    dd = d.reshape(-1, 3)
    oc = o[None, :] - np.asarray(centres, np.float64)  # (k, 3)
    b = dd @ oc.T  # (n, k)
    c = np.sum(oc * oc, 1) - np.asarray(radii, np.float64) ** 2
    disc = b * b - c[None, :]
    sq = np.sqrt(np.maximum(disc, 0.0))
    t = np.where(c[None, :] < 0, 0.0, -b - sq)  # inside: hit at 0
    t = np.where((disc >= 0) & (t >= 0), t, np.inf)
    i = np.argmin(t, 1)
    tt = t[np.arange(len(dd)), i]
    return tt.reshape(d.shape[:2]), np.where(np.isfinite(tt), i, -1).reshape(d.shape[:2])


def hit_box(o: np.ndarray, d: np.ndarray, lo, hi) -> np.ndarray:
    """Ray-box (axis-aligned, slabs) entry t (H, W) float64, inf on a miss, 0 from inside."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (np.asarray(lo, np.float64) - o) * inv
        t1 = (np.asarray(hi, np.float64) - o) * inv
    tn = np.nanmax(np.minimum(t0, t1), -1)
    tf = np.nanmin(np.maximum(t0, t1), -1)
    return np.where((tf >= np.maximum(tn, 0.0)), np.maximum(tn, 0.0), np.inf)


def depth_px(depth: np.ndarray, ref: np.ndarray, footprint: float) -> tuple[float, float, float]:
    """Holes (reference hits the renderer missed), spurious hits (the other way), both as fractions of all
    pixels, and the largest depth error in pixel footprints where both hit."""
    hit, rh = depth >= 0, np.isfinite(ref)
    both = hit & rh
    err = np.abs(depth[both] - ref[both]) / (footprint * np.maximum(ref[both], 1e-30))
    return float(np.mean(rh & ~hit)), float(np.mean(hit & ~rh)), float(err.max()) if err.size else 0.0


def surface_px(r: Renderer, f: Frame, twin: Scene | None = None, stride: int = 1) -> np.ndarray:
    """Exact float64 distance from each rendered hit point to the nearest surface, in pixel footprints at the
    hit's distance: (H, W) float64, NaN where the frame missed. ``twin`` is an analytic scene with the same
    surfaces (a box for a box mesh); the renderer's own scene by default.

    The renderer's contract: a ray hits when d < hit_epsilon x footprint x t (0.5 by default) and, out of
    steps, keeps a candidate with |d| < fallback_epsilon x footprint x t (8): so every value is below 8.
    ``stride`` > 1 checks every stride-th row and column only (the 4096x2160 frame), shape (H', W').
    """
    from clsdf.reference import object_distance

    objs = [ob for ob in (twin or r.scene).objects if ob.shape is not None]
    o, d = rays(r)
    d = d[::stride, ::stride]
    t = f.aovs["depth"][::stride, ::stride].astype(np.float64)
    hit = t >= 0
    p = o + d[hit] * t[hit][:, None]
    dist = np.full(len(p), np.inf)
    for ob in objs:
        dist = np.minimum(dist, object_distance(ob, p))
    out = np.full(t.shape, np.nan)
    out[hit] = np.abs(dist) / (r.camera().footprint * np.maximum(t[hit], 1e-30))
    return out


def box_twin(sc: Scene, extents) -> Scene:
    """The scene with every mesh object replaced by an analytic box of ``extents`` (the mesh's own box)."""
    from clsdf.scene_shapes import Prim

    box = Prim("box", (("size", tuple(float(x) for x in extents)),))
    objs = tuple(
        dataclasses.replace(o, shape=box, mesh=None) if o.mesh is not None else o for o in sc.objects
    )
    return dataclasses.replace(sc, objects=objs)


def _smax(a: np.ndarray) -> float:
    """Largest finite value, 0 for none."""
    a = a[np.isfinite(a)]
    return float(a.max()) if a.size else 0.0


def speckle(hit: np.ndarray) -> int:
    """Pixels whose hit/miss state differs from all four neighbours (isolated holes or specks)."""
    h = np.pad(hit, 1, mode="edge")
    c = h[1:-1, 1:-1]
    return int(np.sum((c != h[:-2, 1:-1]) & (c != h[2:, 1:-1]) & (c != h[1:-1, :-2]) & (c != h[1:-1, 2:])))


def _psnr(a: Frame, b: Frame) -> float:
    return metrics.psnr(np.clip(a.color[..., :3], 0, 1), np.clip(b.color[..., :3], 0, 1))


# ---- the cases --------------------------------------------------------------------------------------------


def small_scene(offset: float = 0.0, s: float = 1.0, res=(48, 32), through_loader: bool = True) -> Scene:
    """A sphere, a rotated box and a floor with a light, scaled by ``s`` and translated by ``offset`` on all
    three axes. ``through_loader=False`` translates the loaded scene's dataclasses instead (the API's path)."""
    sh = np.full(3, offset if through_loader else 0.0)

    def p(v):
        return [float(x) for x in np.asarray(v, np.float64) * s + sh]

    sc = scene(
        [
            {"shape": {"sphere": {"radius": 0.7 * s}}, "position": p([-0.8, 0.7, 0])},
            {
                "shape": {"box": {"size": [1.0 * s] * 3}},
                "position": p([0.9, 0.5, -0.3]),
                "rotation": [0, 30, 0],
            },
            {"shape": {"plane": {"normal": [0, 1, 0], "offset": 0.0}}, "position": p([0, 0, 0])},
        ],
        camera={"position": p([0, 1.5, 6]), "target": p([0, 0.5, 0]), "resolution": list(res)},
        lights=[{"position": p([2, 5, 4]), "intensity": 1.5}],
    )
    if through_loader or offset == 0.0:
        return sc
    return translated(sc, offset)


def translated(sc: Scene, offset: float) -> Scene:
    """The scene moved by ``offset`` on every axis, bypassing the loader's range check (API use)."""

    def add(v):
        return tuple(float(x) + offset for x in v)

    cam = dataclasses.replace(sc.camera, position=add(sc.camera.position), target=add(sc.camera.target))
    objs = tuple(dataclasses.replace(o, position=add(o.position)) for o in sc.objects)
    lights = tuple(dataclasses.replace(li, position=add(li.position)) for li in sc.lights)
    return dataclasses.replace(sc, camera=cam, objects=objs, lights=lights)


def case_large_coordinates(dev) -> dict:
    """The small scene translated by 1e3 to 1e12 through the scene loader (positions are float64: only their
    differences from the camera reach the kernels), and by 1e7 through the API; a position of 1e16 is refused
    with the loader's one-line error. ``depth_moved``: the largest share of pixels whose depth moved by more
    than 8 float64 spacings at the offset (what the placement itself rounds) plus 1e-5: silhouette pixels that
    flip when the rounded positions move an edge by that much."""
    run = Run(dev)
    _, f0 = run.render(small_scene())
    out, worst, ddepth, dspacing = {}, float("inf"), 0.0, 0.0
    for off, loader in ((1e3, True), (1e5, True), (1e7, True), (1e9, True), (1e12, True), (1e7, False)):
        _, f = run.render(small_scene(off, through_loader=loader))
        p = _psnr(f, f0)
        out[f"psnr_{off:.0e}{'' if loader else '_api'}"] = p
        worst = min(worst, p)
        diff = np.abs(f.aovs["depth"] - f0.aovs["depth"])
        ddepth = max(ddepth, float(diff.max()))
        # Pixels whose depth moved by more than the rounding of the positions: silhouette pixels that flip.
        dspacing = max(dspacing, float(np.mean(diff > 8.0 * float(np.spacing(off)) + 1e-5)))
    try:
        small_scene(1e16)
        out["loader_1e16"] = "accepted"
    except ValueError as exc:
        out["loader_1e16"] = str(exc)
    return run.result(
        worst, "dB PSNR vs untranslated (min)", depth_abs_max=ddepth, depth_moved=dspacing, **out
    )


def scaled_settings(s: float) -> dict:
    """Every setting in scene units scaled with the scene (light falloff by 1/s^2): the image is invariant."""
    return {
        "shade.attenuation": 0.0005 / s**2,
        "ao.radius": s,
        "upsample.depth_sigma": 0.1 * s,
        "sss.max_thickness": 4.0 * s,
    }


def case_scale(dev) -> dict:
    """The small scene at 1e-4 and 1e4 times its size, settings scaled alike: the same image and depth / s.
    ``moved``: the largest share of pixels whose depth / s moved by more than 1e-5 relative (silhouette pixels
    whose refinement decision, passing the edge by or not, flips on float rounding); ``depth_rel_max`` over
    the rest."""
    run = Run(dev)
    _, f0 = run.render(small_scene(), **scaled_settings(1.0))
    worst, rel, moved = float("inf"), 0.0, 0.0
    for s in (1e-4, 1e4):
        _, f = run.render(small_scene(0.0, s), **scaled_settings(s))
        worst = min(worst, _psnr(f, f0))
        both = (f.aovs["depth"] >= 0) & (f0.aovs["depth"] >= 0)
        e = np.abs(f.aovs["depth"][both] / s - f0.aovs["depth"][both]) / f0.aovs["depth"][both]
        moved = max(moved, float(np.sum(e > 1e-5)) / e.size)
        rel = max(rel, float(np.max(e[e <= 1e-5], initial=0.0)))
    return run.result(worst, "dB PSNR vs size 1 (min)", depth_rel_max=rel, moved=moved)


def case_scale_mixed(dev) -> dict:
    """A 1e-4 sphere 1e-3 in front of the camera and a 1e4 box 1.5e4 behind it, in one frame."""
    run = Run(dev)
    centres, radii = np.array([[2e-4, 0.0, -1e-3]]), np.array([5e-5])
    lo, hi = np.array([-5e3, -5e3, -2.5e4]), np.array([5e3, 5e3, -1.5e4])
    sc = scene(
        [
            {"shape": {"sphere": {"radius": 5e-5}}, "position": list(centres[0])},
            {"shape": {"box": {"size": list(hi - lo)}}, "position": list((lo + hi) / 2)},
        ],
        camera={"position": [0, 0, 0], "target": [0, 0, -1], "resolution": [48, 32]},
    )
    r, f = run.render(sc, ("depth", "id", "steps", "normal"), **{"ao.enabled": 0})
    o, d = rays(r)
    ts, _ = hit_spheres(o, d, centres, radii)
    tb = hit_box(o, d, lo, hi)
    ref = np.minimum(ts, tb)
    holes, spur, _ = depth_px(f.aovs["depth"], ref, r.camera().footprint)
    surf = surface_px(r, f)
    ids = f.aovs["id"]
    return run.result(
        _smax(surf),
        "px footprints from the surface (max)",
        holes=holes,
        spurious=spur,
        sphere_px=int(np.sum(ts < tb)),
        sphere_px_rendered=int(np.sum(ids == 0)),
        box_px=int(np.sum(np.isfinite(tb) & (tb <= ts))),
        box_px_rendered=int(np.sum(ids == 1)),
    )


def case_fields_8_256(dev) -> dict:
    """A box mesh baked at 8 and 256 nodes along its side (half precision): hit points vs the exact box."""
    run = Run(dev)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = _box_mesh(tmp, "cube.ply", [2.0, 2.0, 2.0])
        for res in (8, 256):
            sc = scene([{"mesh": path, "field": {"resolution": res}, "rotation": [20, 30, 0]}])
            r, f = run.render(sc, ("depth", "id", "steps"), **{"ao.enabled": 0})
            cell = float(r.fields[0].cell)
            twin = box_twin(sc, [2.0] * 3)
            surf = surface_px(r, f, twin)
            ref = np.where(metrics.hits(_exact_depth_twin(r, twin)), 1.0, np.inf)
            out[f"holes_{res}"], out[f"spurious_{res}"], _ = depth_px(f.aovs["depth"], ref, 1.0)
            out[f"surface_px_max_{res}"] = _smax(surf)
            out[f"beyond_bound_px_max_{res}"] = _smax(beyond_interpolation(r, f, surf))
            out[f"cell_{res}"] = cell
    return run.result(
        out["beyond_bound_px_max_256"],
        "px footprints from the surface beyond sqrt(3)/2 cell (max, 256^3)",
        **out,
    )


def beyond_interpolation(r: Renderer, f: Frame, surf: np.ndarray) -> np.ndarray:
    """``surface_px`` less the trilinear interpolation bound of the mesh field (sqrt(3)/2 cell), in pixel
    footprints: what the hit tolerance alone must account for (<= hit_epsilon)."""
    cell = float(next(iter(r.fields.values())).cell) * max(
        o.scale for o in r.scene.objects if o.mesh is not None
    )
    t = np.maximum(f.aovs["depth"].astype(np.float64), 1e-30)
    return surf - np.sqrt(3) / 2 * cell / (r.camera().footprint * t)


def _exact_depth_twin(r: Renderer, twin: Scene) -> np.ndarray:
    """Exact depth (-1 on a miss) of the analytic twin for the renderer's rays (clsdf.reference)."""
    from clsdf.reference import reference_gbuffer

    o, d = rays(r)
    return reference_gbuffer(twin, o, d, r.trace_params().far).depth


def _box_mesh(tmp: str, name: str, extents) -> str:
    import trimesh

    p = os.path.join(tmp, name)
    trimesh.creation.box(extents=extents).export(p)
    return p


def case_grazing_plane(dev) -> dict:
    """Camera 1e-3 above an infinite plane looking along it: rays below the horizon reach t ~ 1e3."""
    run = Run(dev)
    h = 1e-3
    sc = scene(
        [{"shape": {"plane": {"normal": [0, 1, 0], "offset": 0.0}}}],
        camera={"position": [0, h, 0], "target": [0, h, -10], "resolution": [64, 48]},
        settings={"trace.far": 1000.0},
    )
    out = {}
    for steps in (64, 250, 2000):
        r, f = run.render(
            sc, ("depth", "steps", "normal", "id"), **{"trace.max_steps": steps, "ao.enabled": 0}
        )
        o, d = rays(r)
        with np.errstate(divide="ignore"):
            ref = np.where(d[..., 1] < 0, -o[1] / d[..., 1], np.inf)
        ref[ref > 1000.0] = np.inf
        holes, spur, _ = depth_px(f.aovs["depth"], ref, r.camera().footprint)
        hit = f.aovs["depth"] >= 0
        out[f"holes_{steps}"] = holes
        # Hits the plane does not have sit just above the horizon: rays that ran out of steps keep their best
        # candidate (fallback). Counted in image rows.
        out[f"band_rows_{steps}"] = spur * hit.shape[0]
        out[f"speckle_{steps}"] = speckle(hit)
        out[f"surface_px_max_{steps}"] = _smax(surface_px(r, f))
    return run.result(out["surface_px_max_250"], "px footprints from the surface (max, 250 steps)", **out)


def case_grazing_box(dev) -> dict:
    """A 100-unit box 0.02 thick seen along its length from just above: a long grazing run of tiny steps."""
    run = Run(dev)
    lo, hi = np.array([-0.01, -0.01, -50.0]), np.array([0.01, 0.01, 50.0])
    sc = scene(
        [{"shape": {"box": {"size": list(hi - lo)}}}],
        camera={"position": [0, 0.03, 51], "target": [0, 0, -50], "resolution": [48, 48], "fov": 2.0},
    )
    out = {}
    for steps, fb in ((250, 8.0), (250, 0.0), (2000, 8.0)):
        r, f = run.render(
            sc,
            ("depth", "steps", "id"),
            **{"trace.max_steps": steps, "trace.fallback_epsilon": fb, "ao.enabled": 0},
        )
        o, d = rays(r)
        ref = hit_box(o, d, lo, hi)
        holes, spur, _ = depth_px(f.aovs["depth"], ref, r.camera().footprint)
        k = f"{steps}_fb{fb:g}"
        out[f"holes_{k}"], out[f"halo_{k}"] = holes, spur
        out[f"surface_px_max_{k}"] = _smax(surface_px(r, f))
        out[f"speckle_{k}"] = speckle(f.aovs["depth"] >= 0)
    out["box_px"] = int(np.isfinite(ref).sum())
    return run.result(out["surface_px_max_250_fb8"], "px footprints from the surface (max, 250 steps)", **out)


THIN_SHELL = (
    0.9  # cells: from sqrt(3)/2 on the shell's interpolant crosses zero on every line (tests/test_thin.py)
)


def case_thin_mesh(dev) -> dict:
    """A 2x2x0.02 plate baked with cells 1.8 to 11 times its thickness: the part of it that goes missing; and
    with ``field.thin`` (clsdf/thin.py) at cells 11 to 100 times it, what is missing, how far the hits lie from
    the plate in cells and what the shell adds around its edges (``halo_*``, a fraction of all pixels)."""
    run = Run(dev)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = _box_mesh(tmp, "plate.ply", [2.0, 2.0, 0.02])
        cases = [(res, 0.0) for res in (16, 24, 64)] + [(res, THIN_SHELL) for res in (8, 12, 16, 24)]
        for res, thin in cases:
            field = {"resolution": res} | ({"thin": thin} if thin else {})
            sc = scene([{"mesh": path, "field": field, "rotation": [0, 30, 0]}])
            r, f = run.render(sc, ("depth", "id", "steps"), **{"ao.enabled": 0})
            twin = box_twin(sc, [2.0, 2.0, 0.02])
            ref = _exact_depth_twin(r, twin)
            rd = np.where(ref >= 0, ref, np.inf)
            holes, spur, _ = depth_px(f.aovs["depth"], rd, r.camera().footprint)
            k = f"{res}_thin" if thin else f"{res}"
            cell = float(r.fields[0].cell)
            out[f"cell_over_thickness_{k}"] = cell / 0.02
            out[f"missing_{k}"] = holes / max(float(np.isfinite(rd).mean()), 1e-30)
            if thin:
                both = (f.aovs["depth"] >= 0) & np.isfinite(rd)
                err = np.abs(f.aovs["depth"][both] - rd[both]) / cell
                out[f"depth_cells_p99_{k}"] = float(np.percentile(err, 99)) if err.size else 0.0
                out[f"halo_{k}"] = spur
            else:
                out[f"beyond_bound_px_max_{k}"] = _smax(beyond_interpolation(r, f, surface_px(r, f, twin)))
    return run.result(out["missing_24"], "fraction of the plate missing (cell 5.9x thickness)", **out)


def case_touching_overlapping(dev) -> dict:
    """Two overlapping spheres, a third 0.08 above both, a floor touching the lower two: IDs against the
    exact nearest surface (the world-ID ambiguity is where surfaces meet)."""
    run = Run(dev)
    centres = np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 1.58, 0.0]])
    radii = np.array([1.0, 1.0, 0.5])
    sc = scene(
        [
            {"shape": {"sphere": {"radius": float(rr)}}, "position": list(c)}
            for c, rr in zip(centres, radii, strict=True)
        ]
        + [{"shape": {"plane": {"normal": [0, 1, 0], "offset": -1.0}}}],
        camera={"resolution": [48, 36]},
        settings={"trace.far": 100.0},
    )
    r, f = run.render(sc, ("depth", "id", "steps", "normal"), **{"ao.enabled": 0})
    o, d = rays(r)
    ts, si = hit_spheres(o, d, centres, radii)
    with np.errstate(divide="ignore"):
        tp = np.where(d[..., 1] < 0, (-1.0 - o[1]) / d[..., 1], np.inf)
    ref = np.minimum(ts, tp)
    ref[ref > 100.0] = np.inf
    ref_id = np.where(np.isinf(ref), 255, np.where(ts <= tp, si, 3))
    holes, spur, _ = depth_px(f.aovs["depth"], ref, r.camera().footprint)
    both = (f.aovs["depth"] >= 0) & np.isfinite(ref)
    # The ID the renderer gives must be that of a surface within the hit tolerance of its hit point.
    from clsdf.reference import object_distance

    t = f.aovs["depth"].astype(np.float64)
    p = o + d * t[..., None]
    dist = np.stack(
        [np.abs(object_distance(ob, p.reshape(-1, 3))).reshape(t.shape) for ob in r.scene.objects]
    )
    fp = r.camera().footprint
    ids = f.aovs["id"].astype(np.int64)
    hit = t >= 0
    own = np.take_along_axis(dist, np.minimum(ids, 3)[None], 0)[0]
    wrong = hit & (own > 1.0 * fp * np.maximum(t, 1e-30))
    idm = float(np.mean(f.aovs["id"][both] != ref_id[both]))
    return run.result(
        float(np.mean(wrong[hit])),
        "fraction of hits whose ID is not a surface within 1 px",
        id_differs_from_nearest=idm,
        holes=holes,
        spurious=spur,
        surface_px_max=_smax(surface_px(r, f)),
    )


def case_camera_inside(dev) -> dict:
    """The camera inside a solid sphere, inside a hollow box, on a sphere's surface looking out and in."""
    run = Run(dev)
    out = {}
    sph = [{"shape": {"sphere": {"radius": 1.0}}}]
    _, f = run.render(scene(sph, camera={"position": [0.2, 0, 0], "target": [0, 0, -1]}))
    out["solid_depth_max"] = float(f.aovs["depth"].max())
    out["solid_hit_fraction"] = float(np.mean(f.aovs["depth"] >= 0))
    out["solid_steps_max"] = int(f.aovs["steps"].max())
    hollow = [
        {"shape": {"op": "subtract", "a": {"box": {"size": [4, 4, 4]}}, "b": {"box": {"size": [3.6] * 3}}}}
    ]
    r, f = run.render(
        scene(
            hollow,
            camera={"position": [0.2, 0.1, 0], "target": [0, 0, -1]},
            lights=[{"position": [0.5, 0.5, 0.5]}],
        )
    )
    out["hollow_hit_fraction"] = float(np.mean(f.aovs["depth"] >= 0))
    out["hollow_surface_px_max"] = _smax(surface_px(r, f))
    for name, target in (("surface_out", [0, 0, 5]), ("surface_in", [0, 0, -5])):
        _, f = run.render(scene(sph, camera={"position": [0, 0, 1.0], "target": target}))
        out[f"{name}_steps_max"] = int(f.aovs["steps"].max())
        out[f"{name}_depth_max"] = float(f.aovs["depth"].max())
    return run.result(out["hollow_surface_px_max"], "px footprints from the surface (hollow box, max)", **out)


def case_far_plane(dev) -> dict:
    """A sphere whose nearest point is 4 units away, with the far plane at 4 - 1e-3, 4 + 1e-3 and 5."""
    run = Run(dev)
    out, worst = {}, 0.0
    for far in (4.0 - 1e-3, 4.0 + 1e-3, 5.0):
        r, f = run.render(
            scene([{"shape": {"sphere": {"radius": 1.0}}}], settings={"trace.far": far}),
            ("depth", "steps", "id"),
        )
        o, d = rays(r)
        ts, _ = hit_spheres(o, d, np.zeros((1, 3)), np.ones(1))
        dep = f.aovs["depth"]
        # A hit is within the hit tolerance of the surface, so a surface a little beyond far may be kept; one
        # more than a pixel footprint beyond it may not, and one before it must be.
        tol = 1.0 + r.camera().footprint
        holes = float(np.mean((ts * tol <= far) & (dep < 0)))
        spur = float(np.mean((ts > far * tol) & (dep >= 0)))
        out[f"hits_{far:g}"] = int((dep >= 0).sum())
        out[f"depth_max_{far:g}"] = float(dep.max())
        out[f"holes_{far:g}"], out[f"beyond_{far:g}"] = holes, spur
        out[f"surface_px_max_{far:g}"] = _smax(surface_px(r, f))
        worst = max(worst, holes + spur + float(dep.max() > far))
    return run.result(worst, "fraction of pixels wrong at the far plane (max)", **out)


def case_light_inside(dev) -> dict:
    """A light at the centre of a solid sphere above a floor: the floor is lit by ambient light only."""
    run = Run(dev)
    objs = [
        {"shape": {"sphere": {"radius": 1.0}}},
        {"shape": {"plane": {"normal": [0, 1, 0], "offset": -1.0}}},
    ]
    cam = {"position": [0, 1.0, 5.0], "target": [0, -0.5, 0]}
    _, lit = run.render(scene(objs, camera=cam, lights=[{"position": [0, 0, 0], "intensity": 2.0}]))
    _, dark = run.render(scene(objs, camera=cam))
    floor = lit.aovs["id"] == 1
    diff = float(np.abs(lit.color[floor][:, :3] - dark.color[floor][:, :3]).max())
    return run.result(
        diff,
        "colour difference on the floor vs no light",
        shadow_max=float(lit.aovs["shadow"][floor].max()),
        floor_px=int(floor.sum()),
    )


def case_half_limits(dev) -> dict:
    """Half precision: a box mesh 2e5 units across (distances beyond half's 65504) against the same in float;
    a box mesh 2e-8 across (every distance rounds to zero in half)."""
    run = Run(dev)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = _box_mesh(tmp, "huge.ply", [2e5] * 3)
        frames = {}
        for prec in ("half", "float"):
            sc = scene(
                [
                    {
                        "mesh": path,
                        "field": {"resolution": 16, "precision": prec},
                        "scale": 1e-5,
                        "rotation": [20, 30, 0],
                    }
                ]
            )
            r, frames[prec] = run.render(sc, ("depth", "id", "steps", "normal"), **{"ao.enabled": 0})
            out[f"field_absmax_{prec}"] = float(np.abs(r.fields[0].values).max())
        a, b = frames["half"].aovs["depth"], frames["float"].aovs["depth"]
        both = (a >= 0) & (b >= 0)
        out["hit_mismatch"] = float(np.mean((a >= 0) != (b >= 0)))
        err = float(np.max(np.abs(a[both] - b[both]) / (r.camera().footprint * b[both])))
        tiny = _box_mesh(tmp, "tiny.ply", [2e-8] * 3)
        for prec in ("half", "float"):
            sc = scene(
                [{"mesh": tiny, "field": {"resolution": 16, "precision": prec}, "scale": 1e6}],
                camera={"position": [0, 0, 0.06], "target": [0, 0, 0]},
            )
            try:
                r, f = run.render(sc, ("depth", "id", "steps"), **{"ao.enabled": 0})
            except ValueError as exc:
                out[f"tiny_{prec}"] = str(exc)
                continue
            twin = box_twin(sc, [2e-8] * 3)
            ref = _exact_depth_twin(r, twin)
            holes, spur, _ = depth_px(f.aovs["depth"], np.where(ref >= 0, ref, np.inf), 1.0)
            out[f"tiny_{prec}"] = {
                "holes": holes,
                "spurious": spur,
                "zero_nodes": float(np.mean(r.fields[0].values == 0)),
            }
    return run.result(err, "px footprints depth, half vs float (max)", **out)


def sphere_grid(n: int) -> tuple[list[dict], np.ndarray, np.ndarray]:
    k = max(1, int(np.ceil(np.sqrt(n))))
    c = np.array([[(i % k - k / 2 + 0.5) * 2.0 / k, (i // k - k / 2 + 0.5) * 2.0 / k, 0.0] for i in range(n)])
    r = np.full(n, 0.8 / k)
    objs = [{"shape": {"sphere": {"radius": float(r[i])}}, "position": list(c[i])} for i in range(n)]
    return objs, c.reshape(-1, 3), r


def case_sizes(dev, big: bool = True) -> dict:
    """1x1, 7x5 and 33x17 frames (no multiple of the 8x8 tile or 4x4 packet) and a 4096x2160 depth frame."""
    run = Run(dev)
    objs, c, rr = sphere_grid(4)
    objs.append({"shape": {"sphere": {"radius": 0.3}}})  # on the centre ray, for the 1x1 frame
    c, rr = np.vstack([c, np.zeros(3)]), np.append(rr, 0.3)
    sc = scene(objs, lights=[{"position": [2, 5, 4]}])
    out, worst = {}, 0.0
    sizes = [(1, 1), (7, 5), (33, 17)] + ([(4096, 2160)] if big else [])
    for w, h in sizes:
        aovs = ("depth", "id") if w * h > 10**6 else AOVS
        before = run.ms
        r, f = run.render(sc, aovs, width=w, height=h, **({"ao.enabled": 0} if w * h > 10**6 else {}))
        k = 8 if w * h > 10**6 else 1  # the big frame is checked on every 8th row and column
        o, d = rays(r)
        ref, _ = hit_spheres(o, d[::k, ::k], c, rr)
        holes, spur, _ = depth_px(f.aovs["depth"][::k, ::k], ref, r.camera().footprint)
        surf = _smax(surface_px(r, f, stride=k))
        out[f"{w}x{h}"] = {
            "holes": holes,
            "halo": spur,
            "surface_px_max": surf,
            "ms": round(run.ms - before, 1),
            "shape_ok": f.aovs["depth"].shape == (h, w) and (f.color is None or f.color.shape == (h, w, 4)),
        }
        worst = max(worst, surf)
    return run.result(worst, "px footprints from the surface (max)", **out)


def case_object_counts(dev) -> dict:
    """0, 1, 255, 256 and 1000 spheres: ID width, IDs and depth against the closed-form nearest sphere."""
    run = Run(dev)
    out, worst = {}, 0.0
    for n in (0, 1, 255, 256, 1000):
        objs, c, rr = sphere_grid(n) if n else ([], np.zeros((0, 3)), np.zeros(0))
        sc = scene(objs, camera={"resolution": [64, 64], "fov": 30})
        r, f = run.render(sc, ("color", "depth", "id", "steps"), **{"ao.enabled": 0})
        o, d = rays(r)
        if n:
            ref, ref_id = hit_spheres(o, d, c, rr)
        else:
            ref, ref_id = np.full(d.shape[:2], np.inf), np.full(d.shape[:2], -1)
        miss = 255 if n <= 255 else 65535
        ref_id = np.where(ref_id < 0, miss, ref_id)
        both = (f.aovs["depth"] >= 0) & np.isfinite(ref)
        idm = float(np.mean(f.aovs["id"][both] != ref_id[both])) if both.any() else 0.0
        holes, spur, _ = depth_px(f.aovs["depth"], ref, r.camera().footprint)
        out[str(n)] = {
            "id_bits": r.features.id_bits,
            "id_dtype": str(f.aovs["id"].dtype),
            "id_mismatch": idm,
            "ids_seen": int(len(np.unique(f.aovs["id"][f.aovs["depth"] >= 0]))),
            "holes": holes,
            "halo": spur,
            "surface_px_max": _smax(surface_px(r, f)) if n else 0.0,
            "misses_are_none": bool(np.all(f.aovs["id"][f.aovs["depth"] < 0] == miss)),
        }
        worst = max(worst, idm)
    return run.result(worst, "fraction of ID mismatches (max)", **out)


_CROSS = """
import sys, json, numpy as np
sys.path.insert(0, {repo!r})
from perf.extremes import small_scene
from clsdf.render import Renderer
from hostsched.device import shared_device
dev = shared_device({spec!r}, packet={packet})
f = Renderer(small_scene(res=({w}, {h})), device=dev).render()
np.savez({out!r}, color=f.color, **f.aovs)
print(dev.profile.name, dev.profile.platform)
"""


def render_in_subprocess(
    out: str, spec: str | None = None, packet: int | None = None, w: int = 24, h: int = 16, **env: str
) -> subprocess.CompletedProcess:
    """Render the small scene in a fresh process (PoCL reads POCL_WORK_GROUP_METHOD when it loads)."""
    code = _CROSS.format(repo=str(REPO), spec=spec, packet=packet, w=w, h=h, out=out)
    e = dict(os.environ, **env)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e, timeout=600)


def compare_frames(a: dict, b: dict) -> dict:
    """Largest absolute difference per AOV, ``psnr`` of the colours and the ID mismatch rate."""
    out = {
        k: float(np.max(np.abs(a[k].astype(np.float64) - b[k].astype(np.float64)))) for k in a if k != "id"
    }
    out["id_mismatch"] = float(np.mean(a["id"] != b["id"]))
    out["psnr"] = metrics.psnr(np.clip(a["color"][..., :3], 0, 1), np.clip(b["color"][..., :3], 0, 1))
    return out


def case_cross_device(dev, oclgrind: bool = True) -> dict:
    """The small scene on PoCL's default work-group method, on POCL_WORK_GROUP_METHOD=cbs, and (5x3) on
    Oclgrind against PoCL at the same size and packet 1."""
    out = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        runs = {
            "default": ({}, None, None, 24, 16),
            "cbs": ({"POCL_WORK_GROUP_METHOD": "cbs"}, None, None, 24, 16),
        }
        if oclgrind:
            runs["pocl_5x3"] = ({}, "pocl", 1, 5, 3)
            runs["oclgrind_5x3"] = ({}, "oclgrind", 1, 5, 3)
        frames = {}
        for name, (env, spec, packet, w, h) in runs.items():
            p = os.path.join(tmp, f"{name}.npz")
            res = render_in_subprocess(p, spec, packet, w, h, **env)
            if res.returncode != 0:
                out[f"{name}_error"] = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else "failed"
                continue
            with np.load(p) as z:
                frames[name] = {k: z[k] for k in z.files}
        nf = sum(
            int((~np.isfinite(v)).sum()) for fr in frames.values() for v in fr.values() if v.dtype.kind == "f"
        )
        if "default" in frames and "cbs" in frames:
            out["cbs"] = compare_frames(frames["cbs"], frames["default"])
        if "pocl_5x3" in frames and "oclgrind_5x3" in frames:
            out["oclgrind"] = compare_frames(frames["oclgrind_5x3"], frames["pocl_5x3"])
    worst = max((v["color"] for k, v in out.items() if isinstance(v, dict)), default=float("nan"))
    return {
        "error": worst,
        "unit": "largest colour difference",
        "steps": 0,
        "ms": round(1e3 * (time.perf_counter() - t0), 1),  # whole subprocesses: imports and builds included
        "build_ms": 0.0,
        "nonfinite": nf,
        "frames": len(frames),
        **out,
    }


CASES: dict[str, Callable] = {
    "large_coordinates": case_large_coordinates,
    "scale": case_scale,
    "scale_mixed": case_scale_mixed,
    "fields_8_256": case_fields_8_256,
    "grazing_plane": case_grazing_plane,
    "grazing_box": case_grazing_box,
    "thin_mesh": case_thin_mesh,
    "touching_overlapping": case_touching_overlapping,
    "camera_inside": case_camera_inside,
    "far_plane": case_far_plane,
    "light_inside": case_light_inside,
    "half_limits": case_half_limits,
    "sizes": case_sizes,
    "object_counts": case_object_counts,
    "cross_device": case_cross_device,
}


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    return str(v)


def markdown(results: dict[str, dict]) -> str:
    lines = [
        "| case | error | unit | max steps | frames | render ms | NaN/Inf | details |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    skip = {"error", "unit", "steps", "ms", "build_ms", "nonfinite", "frames"}
    for name, r in results.items():
        details = "; ".join(f"{k} {_fmt(v)}" for k, v in r.items() if k not in skip).replace("|", "/")
        lines.append(
            f"| {name} | {_fmt(r['error'])} | {r['unit']} | {r['steps']} | {r['frames']} | {r['ms']} "
            f"| {r['nonfinite']} | {details} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from hostsched.device import shared_device

    ap = argparse.ArgumentParser(prog="python -m perf.extremes", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="no 4096x2160 frame, no cross-device runs")
    ap.add_argument("--json", default=str(RESULTS / "extremes.json"))
    ap.add_argument("--md", default=str(RESULTS / "extremes.md"))
    args = ap.parse_args(argv)
    os.environ.setdefault(
        "CLSDF_CACHE", tempfile.mkdtemp(prefix="clsdf-extremes-")
    )  # bakes stay out of ~/.cache
    dev = shared_device()
    results = {}
    for name, fn in CASES.items():
        if args.quick and name == "cross_device":
            continue
        results[name] = fn(dev, big=not args.quick) if name == "sizes" else fn(dev)
        print(
            f"{name:22s} error {_fmt(results[name]['error']):>10s}  steps {results[name]['steps']:5d}  "
            f"{results[name]['ms']:9.1f} ms  nonfinite {results[name]['nonfinite']}",
            flush=True,
        )
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "device": f"{dev.profile.name} ({dev.profile.platform})",
        "packet": dev.profile.packet,
        "quick": args.quick,
        "date": time.strftime("%Y-%m-%d"),
    }
    Path(args.json).write_text(json.dumps({"meta": meta, "cases": results}, indent=2, default=str))
    Path(args.md).write_text(
        f"# Extremes ({meta['device']}, packet {meta['packet']}, {meta['date']})\n\n" + markdown(results)
    )
    print(f"wrote {args.json} and {args.md}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
