"""Acceleration levels (``accel.level``, ``clsdf render --accel``): what the renderer runs for a frame.

- ``naive``: one kernel does the whole frame per pixel over all objects (kernels/naive.cl), the talk's single
  shader and the baseline every other level is measured against;
- ``deferred``: the deferred stages (trace, the effects at their resolutions, shade) over all objects;
- ``culled``: ``deferred`` with per-8x8-tile object lists (hostsched/stages/tile_cull.py) that ``trace`` walks
  in place of the whole scene; lossless.
- ``undersampled``: ``culled`` with the effects at their divisors (``shadow.divisor``, ``ao.divisor``); the
  renderer takes the divisors from the settings at every level, and perf/ladder runs the levels below this
  one at divisor 1, as the talk's chart does;
- ``world``: ``undersampled`` with the world field (hostsched/world.py): trace steps on it in empty space and
  evaluates the culled objects only near surfaces; lossless;
- ``tight``: ``world``; the tight storage (half fields, octahedral normals, 8-bit factors and IDs) is already
  the renderer's default at every level, so the ladder runs the lower levels with float32 fields;
- ``perbox``: outside the ladder: ``deferred`` with the trace pass as per-box dispatch (clsdf/perbox.py):
  the environment in its own full-screen pass, then each other object only inside its box, front to back,
  with a depth test.
- ``hybrid``: ``perbox`` with the world field: inside a box, a packet in empty space steps on the world field
  rather than evaluating the object, and shadow rays skip the scene where the field reaches their step clamp;
  the effects at their divisors and the tight storage as at every level.

The levels are cumulative, as in the talk's chart.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pyopencl as cl

from hostsched.stages.tile_cull import TileCull, bounds_table, cull_margin

from . import codegen, transform

if TYPE_CHECKING:
    from .scene import Scene

LEVELS = ("naive", "deferred", "culled", "undersampled", "world", "tight", "perbox", "hybrid")
CULLED = ("culled", "undersampled", "world", "tight")  # levels with tile lists
WORLD = ("world", "tight", "hybrid")  # levels with the world field
PERBOX = ("perbox", "hybrid")  # levels that trace per box
# The talk's unaccelerated levels: settings that follow the level (accel.bound_skip, trace.start_tile) are off.
BASELINE = ("naive", "deferred")


def object_boxes(
    scene, fields: dict | None, cam: np.ndarray, entries: tuple[tuple[int, int], ...] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Oriented bounding boxes of every object, camera-relative; with ``entries`` (codegen.GeneratedScene's:
    (object, part), part -1 for a whole object), of every entry: a part's box is its child's bounds under the
    object's transform.

    Analytic objects: their shape's local bounds (codegen.shape_bounds) under the object transform; mesh
    objects: their field's grid under the instance transform (``world = R (scale * local) + position``).
    Unbounded objects (planes, infinite repetition) or mesh objects without a field get infinite halves.

    Returns
    -------
    centers : (n, 3) float64; axes : (n, 3, 3) float64 (``axes[i, k]`` a unit axis); halves : (n, 3) float64
    """
    if entries is None:
        entries = tuple((i, -1) for i in range(len(scene.objects)))
    n = len(entries)
    centers, axes, halves = np.zeros((n, 3)), np.zeros((n, 3, 3)), np.full((n, 3), np.inf)
    for k, (i, part) in enumerate(entries):
        o = scene.objects[i]
        if o.shape is not None:
            lo, hi = codegen.shape_bounds(o.shape if part < 0 else codegen.union_parts(o)[part])
        elif fields is not None and i in fields:
            lo, hi = (np.asarray(v, np.float64) for v in fields[i].bounds)
        else:
            continue
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            continue
        r = transform.rotation_matrix(o.rotation)
        s = float(o.scale)
        centers[k] = r @ (s * 0.5 * (lo + hi)) + np.asarray(o.position, np.float64) - cam
        axes[k] = r.T  # rows: the world directions of the local axes
        halves[k] = s * 0.5 * np.maximum(hi - lo, 0.0)
    return centers, axes, halves


def object_instances(scene) -> np.ndarray:
    """(max(n, 1),) int32: each object's mesh instance record, -1 for analytic objects (instance records are
    appended in object order: render.py)."""
    inst = np.full(max(1, len(scene.objects)), -1, np.int32)
    mesh = [i for i, o in enumerate(scene.objects) if o.mesh is not None]
    inst[mesh] = np.arange(len(mesh), dtype=np.int32)
    return inst


LIST_BUDGET = 16 << 20  # bytes of tile lists that tile_cull.max = 0 may take


def auto_tile_max(n_objects: int, width: int, height: int, id_bits: int) -> int:
    """``tile_cull.max = 0``: room for every object in every tile's list (no tile ever falls back to walking
    all objects), unless that takes more than LIST_BUDGET; then as many as fit, at least 64. A tile that
    overflowed walked all objects: family scene at N = 1000, 320x180, the culled trace took 577 ms with
    lists of 64 and 166 ms with lists of 1000."""
    tiles = ((width + 7) // 8) * ((height + 7) // 8)
    per = max(1, LIST_BUDGET // (tiles * (id_bits // 8)))
    cap = (
        255 if id_bits == 8 else 65534
    )  # as TileCull allows (the count is uint16, its overflow value reserved)
    return max(1, min(n_objects, cap, max(64, per)))


class Culling:
    """The tile_cull stage of one renderer: bounds and the object-to-instance map uploaded once."""

    def __init__(self, renderer, tile_max: int):
        self.r = renderer
        ctx = renderer.device.context
        sc = renderer.scene
        fields = getattr(renderer, "fields", None)
        # The lists' entries: objects, and the parts of the objects split by part (tile_cull.split).
        self.entries = renderer.gen.entries
        self.bounds_host = bounds_table(*object_boxes(sc, fields, renderer.cam_origin, self.entries))
        inst = object_instances(sc)
        mf = cl.mem_flags
        self.bounds = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=self.bounds_host)
        self.obj_inst = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=inst)
        # A list never holds more than every entry: no larger stride is ever needed (and 8-bit IDs fit).
        n = len(self.entries)
        if int(tile_max) == 0:
            tile_max = auto_tile_max(n, renderer.width, renderer.height, renderer.features.id_bits)
        self.stage = TileCull(ctx, renderer.features, max(1, min(int(tile_max), n)))

    def add_passes(self, g, w: int, h: int) -> tuple[str, ...]:
        """Declare the tile lists and the pass that writes them; returns what trace must read."""
        for name, (dt, shape) in self.stage.shapes(w, h).items():
            g.resource(name, dt, shape)
        g.add_pass("tile_cull", reads=("scene",), writes=("tile_count", "tile_ids"), run=self._run)
        return ("tile_count", "tile_ids")

    def _run(self, ctx) -> cl.Event:
        r = self.r
        tp = r.trace_params()
        margin = cull_margin(r._cam, tp.hit_epsilon, tp.normal_epsilon)
        return self.stage.enqueue(
            r.profiler,
            ctx.queue,
            r._cam,
            margin,
            self.bounds,
            len(self.entries),
            {k: ctx.buffer(k) for k in ("tile_count", "tile_ids")},
            wait_for=ctx.wait_for,
        )

    def trace_args(self, ctx) -> list:
        """The TILE_PARAMS arguments of trace.cl."""
        return [
            ctx.buffer("tile_count"),
            ctx.buffer("tile_ids"),
            np.int32(self.stage.tile_max),
            self.obj_inst,
            np.int32(len(self.entries)),
        ]


#: What the naive level's one kernel writes: it shades with its shadow, AO and thickness inline and keeps none.
NAIVE_AOVS = ("color", "depth", "normal", "id", "steps")


class NaiveLevel:
    """The naive level of one renderer: a frame graph of one pass (kernels/naive.cl) over every object."""

    def __init__(self, renderer):
        from hostsched.stages.naive import Naive

        self.r = renderer
        sc = renderer.scene
        n = max(1, len(sc.objects))
        sss = np.zeros(n, np.uint8)
        for i, o in enumerate(sc.objects):
            sss[i] = sc.materials[sc.material_index(o.material)].sss is not None
        bias = np.zeros(n, np.float32)  # as the deferred effects: analytic objects need no start bias
        mf = cl.mem_flags
        ctx = renderer.device.context
        self.obj_sss = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sss)
        self.obj_bias = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=bias)
        self.stage = Naive(ctx, renderer.features, renderer.generated)

    def params(self):
        from hostsched.stages.naive import NaiveParams

        r, f = self.r, self.r.features
        shadow = ao = th = None
        if f.has_shadow or f.has_ao or f.has_sss:  # the effects' settings exist once effects are on
            from hostsched.stages.effects import effect_config

            cfg = effect_config(r.settings, len(r.scene.lights), bool(f.has_sss))
            shadow = cfg.shadow if f.has_shadow else None
            ao = cfg.ao if f.has_ao else None
            th = cfg.thickness if f.has_sss else None
        return NaiveParams(trace=r.trace_params(), shade=r.shade_params(), shadow=shadow, ao=ao, thickness=th)

    def graph(self, outputs: tuple[str, ...]):
        """The plan: resources as the deferred graph's, one pass writing them all."""
        from hostsched.graph import FrameGraph
        from hostsched.stages.trace import gbuffer_dtypes

        r = self.r
        w, h = r.width, r.height
        dt = gbuffer_dtypes(r.features)
        g = FrameGraph()
        g.resource("scene", "uint8", (1,), external=True)
        for name in ("depth", "normal", "id", "steps"):
            g.resource(name, dt[name].name, (h, w))
        g.resource("color", "float32", (h, w, 4))
        g.add_pass(
            "naive", reads=("scene",), writes=("depth", "normal", "id", "steps", "color"), run=self._run
        )
        return g.compile(tuple(o for o in outputs if o in NAIVE_AOVS))

    def _run(self, ctx) -> cl.Event:
        r = self.r
        out = {k: ctx.buffer(k) for k in ("depth", "normal", "id", "steps", "color")}
        return self.stage.enqueue(
            r.profiler,
            ctx.queue,
            r._cam,
            self.params(),
            r.tables,
            self.obj_sss,
            self.obj_bias,
            out,
            r.scene_args,
            wait_for=ctx.wait_for,
        )


def _world_state(scene, fields: dict | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World AABBs lo, hi (n, 3) float64 (non-finite when unbounded or unknown) and poses (n, 7) float64."""
    n = len(scene.objects)
    lo, hi = np.full((n, 3), -np.inf), np.full((n, 3), np.inf)
    poses = np.zeros((n, 7))
    for i, o in enumerate(scene.objects):
        if o.shape is not None:
            lo[i], hi[i] = codegen.object_bounds(o)
        elif fields is not None and i in fields:
            flo, fhi = fields[i].bounds
            lo[i], hi[i] = transform.transform_box(flo, fhi, o.position, o.rotation, o.scale)
        poses[i] = [*o.position, *o.rotation, o.scale]
    return lo, hi, poses


class WorldLevel:
    """The world field of one renderer (hostsched/world.py): built at construction, synced on every move."""

    def __init__(self, renderer):
        from hostsched.world import World, WorldGrid

        self.r = renderer
        s, sc = renderer.settings, renderer.scene
        fields = getattr(renderer, "fields", None)
        b = scene_bounds(sc, fields)
        lo, hi = b if b is not None else (np.full(3, -1.0), np.full(3, 1.0))
        grid = WorldGrid.over(lo, hi, int(s["world.resolution"]))
        inst = object_instances(sc)
        self.world = World(
            renderer.device.context,
            renderer.features,
            renderer.generated,
            grid,
            inst,
            band_cells=float(s["world.band"]),
            switch_cells=float(s["world.switch_cells"]),
            budget=int(s["world.budget"]),
        )
        self.sync()

    def sync(self) -> None:
        """Queue what moved since the last sync (the renderer calls this after set_transform / set_camera)."""
        r = self.r
        lo, hi, poses = _world_state(r.scene, getattr(r, "fields", None))
        self.world.sync(lo, hi, poses, r.anchor, r.generated)

    def add_passes(self, g) -> tuple[str, ...]:
        """The world_update pass; its output ``world`` is a token ordering it before trace (the field's
        buffers persist in the World, outside the pool)."""
        g.resource("world", "uint8", (1,))
        g.add_pass("world_update", reads=("scene",), writes=("world",), run=self._run)
        return ("world",)

    def _run(self, ctx):
        r = self.r
        return self.world.frame(r.profiler, ctx.queue, r.scene_args, wait_for=ctx.wait_for)

    def trace_args(self) -> list:
        return self.world.trace_args(self.r.cam_origin)


def scene_bounds(scene: Scene, fields: dict | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """Union of the finite object bounds (unbounded objects such as planes are left out), or None.

    ``fields`` maps object indices of mesh objects to their baked :class:`clsdf.bake.Field`.
    """
    # All analytic objects at once: a loop over them costs 0.6 s a call at 20,000 objects (perf/instancing.py).
    lo, hi = codegen.objects_bounds(scene.objects)  # NaN for mesh objects
    for i, o in enumerate(scene.objects):
        if o.mesh is not None and fields is not None and i in fields:
            flo, fhi = fields[i].bounds
            lo[i], hi[i] = transform.transform_box(flo, fhi, o.position, o.rotation, o.scale)
    ok = np.all(np.isfinite(lo), 1) & np.all(np.isfinite(hi), 1)
    if not ok.any():
        return None
    return lo[ok].min(0), hi[ok].max(0)
