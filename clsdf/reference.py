"""Exact primary-ray references: depth, normal and object ID per pixel, computed without the renderer.

- **Mesh objects**: ray-mesh intersection with the triangle mesh itself (trimesh's ray queries, which use
  Embree through ``embreex`` when it is installed, else trimesh's rtree-based triangle intersector), not with
  the baked field, so the field's resolution and precision show up as error. Normals are the hit triangle's
  face normal, turned to face the ray.
- **Analytic objects**: a float64 numpy sphere tracer over the scene's shape trees, evaluated with the float64
  twins of ``sdf.h`` (:mod:`clsdf.sdf_ref`), run until ``d <= 1e-7 t``; then the root is bracketed by probing
  forward and refined by bisection on the float64 distance to the last bit of float64. Normals are central
  differences of the float64 field at the root (step ``1e-6 max(t, 1)``); the ID is the object nearest the
  root. Rays that graze a surface without crossing it (tangent within the tolerance) hit at the closest point.

Each pixel takes the nearer of the two. ``Reference.depth`` is -1 where the ray hits nothing before ``far``.

    ref = reference_frame(renderer)          # same camera, size and far plane as the renderer's frames
    metrics.geometry_metrics(frame.aovs, ref.aovs(), renderer.camera().footprint)

For shaded images the reference is the renderer itself with the ``reference`` preset and float mesh fields at
a finer resolution: :func:`reference_renderer`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from . import sdf_ref as ref
from .scene import Object, Op, Prim, Repeat, Scene, Shape, Transform
from .transform import rotation_matrix

ID_MISS = -1

_SMOOTH = {
    "smooth_union": ref.op_smooth_union,
    "smooth_intersect": ref.op_smooth_intersect,
    "smooth_subtract": ref.op_smooth_subtract,
}
_SHARP = {"union": ref.op_union, "intersect": ref.op_intersect, "subtract": ref.op_subtract}


# ---- the float64 scene field ----------------------------------------------------------------------------


def _prim(node: Prim, p: np.ndarray) -> np.ndarray:
    g, k = node.get, node.kind
    if k == "sphere":
        return ref.sd_sphere(p, g("radius"))
    if k == "box":
        return ref.sd_box(p, *(0.5 * np.asarray(g("size"))))
    if k == "round_box":
        return ref.sd_round_box(p, *(0.5 * np.asarray(g("size"))), g("radius"))
    if k == "torus":
        return ref.sd_torus(p, g("major"), g("minor"))
    if k == "cylinder":
        return ref.sd_cylinder(p, g("radius"), 0.5 * g("height"))
    if k == "capsule":
        return ref.sd_capsule(p, *g("a"), *g("b"), g("radius"))
    if k == "cone":
        return ref.sd_cone(p, np.radians(g("angle")), 0.5 * g("height"))
    if k == "plane":
        return ref.sd_plane(p, *g("normal"), g("offset"))
    if k == "ellipsoid":
        return ref.sd_ellipsoid(p, *g("radii"))
    if k == "tri_prism":
        w, d = g("size")
        return ref.sd_tri_prism(p, 0.5 * w, 0.5 * d)
    raise ValueError(f"reference: unknown primitive kind {k!r}")


def _local(p: np.ndarray, t, r, s) -> np.ndarray:
    """``R^T (p - t) / s`` for row vectors ``p : (n, 3)``; world = R (s local) + t (codegen's convention)."""
    return (p - np.asarray(t, np.float64)) @ rotation_matrix(r) / float(s)


def shape_distance(node: Shape, p: np.ndarray) -> np.ndarray:
    """Float64 distance of a shape tree at ``p : (n, 3) float64`` in the shape's frame -> ``(n,) float64``."""
    if isinstance(node, Prim):
        return _prim(node, p)
    if isinstance(node, Op):
        d = shape_distance(node.children[0], p)
        for c in node.children[1:]:
            e = shape_distance(c, p)
            d = _SMOOTH[node.op](d, e, node.k) if node.op in _SMOOTH else _SHARP[node.op](d, e)
        return d
    if isinstance(node, Repeat):
        q = (
            ref.dom_repeat(p, *node.period)
            if node.count is None
            else ref.dom_repeat_limited(p, *node.period, *node.count)
        )
        return shape_distance(node.shape, q)
    if isinstance(node, Transform):
        return shape_distance(node.shape, _local(p, node.translate, node.rotate, node.scale)) * node.scale
    raise ValueError(f"reference: unknown node {type(node).__name__}")


def object_distance(obj: Object, p: np.ndarray) -> np.ndarray:
    """Float64 distance of an analytic object at world points ``p : (n, 3)`` -> ``(n,) float64``."""
    return shape_distance(obj.shape, _local(p, obj.position, obj.rotation, obj.scale)) * obj.scale


def _union(objs: list[tuple[int, Object]], p: np.ndarray) -> np.ndarray:
    d = np.full(len(p), np.inf)
    for _, o in objs:
        d = np.minimum(d, object_distance(o, p))
    return d


# ---- tracing --------------------------------------------------------------------------------------------


@dataclass
class Hits:
    """Nearest hits of n rays: ``t`` (n,) float64 (inf on a miss), ``normal`` (n, 3), ``id`` (n,) int64
    (:data:`ID_MISS` on a miss), ``unresolved`` (n,) bool: rays still marching when the step budget ran
    out."""

    t: np.ndarray
    normal: np.ndarray
    id: np.ndarray
    unresolved: np.ndarray

    @classmethod
    def empty(cls, n: int) -> Hits:
        return cls(np.full(n, np.inf), np.zeros((n, 3)), np.full(n, ID_MISS, np.int64), np.zeros(n, bool))

    def merge(self, other: Hits) -> Hits:
        """Per ray, the nearer of the two."""
        near = other.t < self.t
        return Hits(
            np.where(near, other.t, self.t),
            np.where(near[:, None], other.normal, self.normal),
            np.where(near, other.id, self.id),
            self.unresolved | other.unresolved,
        )


def trace_analytic(
    objs: list[tuple[int, Object]],
    origin: np.ndarray,
    dirs: np.ndarray,
    far: float,
    max_steps: int = 20000,
    rel_tol: float = 1e-7,
) -> Hits:
    """Float64 sphere tracing with an exact bisection root; see the module docstring.

    Parameters
    ----------
    objs : (object index, analytic Object) pairs; the index is the ID reported
    origin : (3,) float64 world ray origin
    dirs : (n, 3) float64 unit directions
    far : rays end here (world units)
    """
    n = len(dirs)
    out = Hits.empty(n)
    if not objs or n == 0:
        return out
    o = np.asarray(origin, np.float64)
    t = np.zeros(n)
    active = np.arange(n)
    conv = np.zeros(n, bool)
    for _ in range(max_steps):
        if active.size == 0:
            break
        ta = t[active]
        d = _union(objs, o + dirs[active] * ta[:, None])
        done = d <= rel_tol * np.maximum(ta, 1e-3)  # a negative d: started inside; _refine copes
        conv[active[done]] = True
        # A bound is never larger than the distance, so the step d never passes the first root.
        t[active] = ta + np.where(done, 0.0, np.maximum(d, 0.0))
        escaped = t[active] > far
        active = active[~done & ~escaped]
    out.unresolved[active] = True
    idx = np.flatnonzero(conv)
    if idx.size:
        t[idx] = _refine(objs, o, dirs[idx], t[idx], rel_tol)
        p = o + dirs[idx] * t[idx, None]
        out.t[idx] = t[idx]
        out.normal[idx] = _gradient(objs, p, 1e-6 * np.maximum(t[idx], 1.0))
        dist = np.stack([object_distance(ob, p) for _, ob in objs])
        out.id[idx] = np.array([i for i, _ in objs])[np.argmin(dist, 0)]
    out.t[out.t > far] = np.inf
    out.id[~np.isfinite(out.t)] = ID_MISS
    return out


def _refine(objs, o: np.ndarray, dirs: np.ndarray, t: np.ndarray, rel_tol: float) -> np.ndarray:
    """Bracket the sign change just beyond each converged ``t`` and bisect it (60 halvings: float64 limit)."""
    tol = rel_tol * np.maximum(t, 1e-3)
    lo = t.copy()
    hi = np.full_like(t, np.nan)
    d_lo = _union(objs, o + dirs * lo[:, None])
    inside = d_lo < 0  # converged from a hair inside: the root is behind, within the tolerance
    hi[inside] = lo[inside]
    lo[inside] = lo[inside] - 2.0 * tol[inside]
    h = tol.copy()
    for _ in range(12):  # probe up to 4096 tolerances ahead; no sign change there: a tangent ray
        todo = np.isnan(hi)
        if not todo.any():
            break
        probe = lo[todo] + h[todo]
        neg = _union(objs, o + dirs[todo] * probe[:, None]) < 0
        ii = np.flatnonzero(todo)
        hi[ii[neg]] = probe[neg]
        lo[ii[~neg]] = probe[~neg]
        h[todo] *= 2.0
    br = np.isfinite(hi)
    if not br.any():
        return t
    a, b = lo[br], hi[br]
    for _ in range(60):
        m = 0.5 * (a + b)
        neg = _union(objs, o + dirs[br] * m[:, None]) < 0
        b = np.where(neg, m, b)
        a = np.where(neg, a, m)
    out = t.copy()
    out[br] = 0.5 * (a + b)
    return out


def _gradient(objs, p: np.ndarray, h: np.ndarray) -> np.ndarray:
    g = np.empty_like(p)
    for ax in range(3):
        e = np.zeros(3)
        e[ax] = 1.0
        step = h[:, None] * e
        g[:, ax] = _union(objs, p + step) - _union(objs, p - step)
    return g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)


def trace_meshes(scene: Scene, origin: np.ndarray, dirs: np.ndarray, far: float) -> Hits:
    """Exact nearest hits of the scene's mesh objects (each transformed mesh; see the module docstring)."""
    from .mesh import load_mesh

    n = len(dirs)
    out = Hits.empty(n)
    meshes: dict[str, object] = {}
    o = np.asarray(origin, np.float64)
    for i, obj in enumerate(scene.objects):
        if obj.mesh is None:
            continue
        key = str(obj.mesh.path)
        if key not in meshes:
            meshes[key] = load_mesh(obj.mesh.path)
        mesh = meshes[key]
        r = rotation_matrix(obj.rotation)
        s = float(obj.scale)
        o_local = (r.T @ (o - np.asarray(obj.position, np.float64))) / s
        d_local = dirs @ r  # R^T d per row; unit length, since R is a rotation
        tri, ray, loc = mesh.ray.intersects_id(
            np.repeat(o_local[None], n, 0), d_local, multiple_hits=False, return_locations=True
        )
        if len(ray) == 0:
            continue
        t = np.full(n, np.inf)
        t[ray] = np.einsum("ij,ij->i", loc - o_local, d_local[ray]) * s  # along the ray: exact for a hit
        fn = np.zeros((n, 3))
        fn[ray] = np.asarray(mesh.face_normals)[tri] @ r.T
        facing = np.einsum("ij,ij->i", fn, dirs)
        fn[facing > 0] *= -1.0
        ids = np.full(n, i, np.int64)
        cand = Hits(t, fn, ids, np.zeros(n, bool))
        cand.t[cand.t < 0] = np.inf
        out = out.merge(cand)
    out.t[out.t > far] = np.inf
    out.id[~np.isfinite(out.t)] = ID_MISS
    return out


@dataclass
class Reference:
    """Exact primary-ray G-buffer of one camera: ``depth`` (H, W) float64, -1 on a miss; ``normal``
    (H, W, 3) float64 unit; ``id`` (H, W) int64, -1 on a miss; ``unresolved`` (H, W) bool (analytic rays that
    neither hit nor escaped within the step budget: counted as misses)."""

    depth: np.ndarray
    normal: np.ndarray
    id: np.ndarray
    unresolved: np.ndarray

    def aovs(self) -> dict[str, np.ndarray]:
        """The arrays under the names of :class:`clsdf.render.Frame` ``aovs``."""
        return {"depth": self.depth, "normal": self.normal, "id": self.id}


def reference_gbuffer(scene: Scene, origin: np.ndarray, rays: np.ndarray, far: float) -> Reference:
    """Exact G-buffer of ``rays : (H, W, 3) float64`` rays from ``origin`` (world) up to ``far``."""
    h, w = rays.shape[:2]
    dirs = rays.reshape(-1, 3).astype(np.float64)
    objs = [(i, o) for i, o in enumerate(scene.objects) if o.shape is not None]
    hits = trace_analytic(objs, origin, dirs, far)
    if any(o.mesh is not None for o in scene.objects):
        hits = hits.merge(trace_meshes(scene, origin, dirs, far))
    depth = np.where(np.isfinite(hits.t), hits.t, -1.0)
    return Reference(
        depth.reshape(h, w),
        hits.normal.reshape(h, w, 3),
        hits.id.reshape(h, w),
        hits.unresolved.reshape(h, w),
    )


def reference_frame(renderer) -> Reference:
    """The exact G-buffer for a :class:`clsdf.render.Renderer`'s camera, size and far plane."""
    cam = renderer.camera()
    return reference_gbuffer(renderer.scene, cam.position, cam.rays(), renderer.trace_params().far)


# ---- the shaded reference ---------------------------------------------------------------------------------


def scene_with_fields(scene: Scene, resolution_scale: float = 1.0, precision: str | None = None) -> Scene:
    """The scene with every mesh field's resolution scaled (cells along the longest side, at least 8, at
    most 1024; a field given by ``cell`` gets ``cell / scale``) and, if given, its precision."""
    objs = []
    for o in scene.objects:
        m = o.mesh
        if m is not None:
            res = (
                None
                if m.resolution is None
                else int(min(1024, max(8, round(m.resolution * resolution_scale))))
            )
            cell = None if m.cell is None else m.cell / resolution_scale
            m = dataclasses.replace(m, resolution=res, cell=cell, precision=precision or m.precision)
            o = dataclasses.replace(o, mesh=m)
        objs.append(o)
    return dataclasses.replace(scene, objects=tuple(objs))


def reference_settings(settings=None):
    """``settings`` (or the defaults) with the ``reference`` preset's values on top."""
    from .settings import PRESETS, Settings

    base = dict(settings) if settings is not None else {}
    base.update(PRESETS["reference"])
    return Settings(base)


def reference_renderer(renderer, field_scale: float = 2.0, device=None):
    """A renderer of the same scene, size and device with the ``reference`` preset and float mesh fields at
    ``field_scale`` times the resolution: the reference for shaded images."""
    from .render import Renderer

    sc = scene_with_fields(renderer.scene, field_scale, "float")
    return Renderer(
        sc,
        device=device or renderer.device,
        settings=reference_settings(renderer.settings),
        width=renderer.width,
        height=renderer.height,
    )
