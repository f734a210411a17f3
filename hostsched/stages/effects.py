"""The deferred effects as frame-graph passes: light_cull, shadow, ao, thickness and their upsampling.

:class:`Effects` builds only the programs a scene needs (no lights: no shadow program; no sss material: no
thickness program; AO off: no AO program; culling off or more than 255 objects: no light_cull program) and
adds their passes and buffers to a :class:`~hostsched.graph.FrameGraph`; the graph then drops what nothing
reads. It takes plain arrays from the renderer (``hostsched`` never imports ``clsdf``).

Buffers (all uchar):

- ``shadow_lists`` (n_lights, cells_h, cells_w, LIST_STRIDE), ``ao_lists`` (cells_h, cells_w, LIST_STRIDE)
- ``shadow_lo`` (n_lights, lh, lw) and ``ao_lo`` (lh, lw) at 1/divisor, only when the divisor is above 1
- ``shadow`` (n_lights, H, W), ``ao`` (H, W), ``thickness`` (H, W): what shade reads
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.features import FeatureSet
from hostsched.graph import FrameGraph
from hostsched.stages.ao import AO, AOParams
from hostsched.stages.light_cull import LIST_STRIDE, CullParams, LightCull, bounds_soa, can_cull, cells
from hostsched.stages.shadow import Shadow, ShadowParams, low_size
from hostsched.stages.thickness import Thickness, ThicknessParams
from hostsched.stages.upsample import Upsample, UpsampleParams

FACTORS = ("shadow", "ao", "thickness")
_DN = ("depth", "normal")


@dataclass(frozen=True)
class EffectConfig:
    """Which effects run and with what parameters; None turns an effect off."""

    shadow: ShadowParams | None = ShadowParams()
    ao: AOParams | None = AOParams()
    thickness: ThicknessParams | None = None
    upsample: UpsampleParams = UpsampleParams()
    cull: bool = True


@dataclass(frozen=True)
class EffectTables:
    """Per-scene host tables.

    lights : (n_lights, 3) float64 camera-relative light positions
    light_radius : (n_lights,) float64 light radii (scene units; None: every light a point, radius 0)
    bounds : (n_objects, 2, 4) float32 camera-relative object bounds (light_cull.bounds_table)
    obj_bias : (n_objects,) float32 start bias per object, scene units (the hook for mesh field cell sizes)
    obj_sss : (n_objects,) uint8, 1 where the object's material has sss
    obj_inst : (n_objects,) int32 mesh instance record of each object, -1 for analytic ones
    entry_bounds : (n_entries, 2, 4) float32 bounds of the light lists' entries (clsdf/codegen.py
        GeneratedScene.entries: objects, and the parts of the objects split by part); None: the objects'
    """

    lights: np.ndarray
    bounds: np.ndarray
    obj_bias: np.ndarray
    obj_sss: np.ndarray
    obj_inst: np.ndarray
    light_radius: np.ndarray | None = None
    entry_bounds: np.ndarray | None = None


def effect_config(settings: Mapping[str, object], n_lights: int, has_sss: bool) -> EffectConfig:
    """The effects that the settings (dotted keys, as clsdf.settings.SPEC) and the scene ask for."""
    s = settings
    shadow = None
    if n_lights > 0 and int(s["shadow.enabled"]):
        shadow = ShadowParams(
            divisor=int(s["shadow.divisor"]),
            max_steps=int(s["shadow.max_steps"]),
            offset=float(s["shadow.offset"]),
        )
    ao = None
    if int(s["ao.enabled"]):
        ao = AOParams(
            divisor=int(s["ao.divisor"]),
            taps=int(s["ao.taps"]),
            dirs=int(s["ao.dirs"]),
            radius=float(s["ao.radius"]),
            strength=float(s["ao.strength"]),
        )
    th = None
    if has_sss:
        th = ThicknessParams(
            max_thickness=float(s["sss.max_thickness"]),
            max_steps=int(s["sss.max_steps"]),
            cull=bool(int(s["sss.cull"])),
        )
    up = UpsampleParams(
        method=str(s["upsample.method"]),
        depth_sigma=float(s["upsample.depth_sigma"]),
        normal_power=int(s["upsample.normal_power"]),
    )
    return EffectConfig(
        shadow=shadow, ao=ao, thickness=th, upsample=up, cull=bool(int(s["light_cull.enabled"]))
    )


def features_for(base: FeatureSet, cfg: EffectConfig, n_lights: int) -> FeatureSet:
    """The feature keys of the effects: has_shadow, has_ao, has_sss."""
    return base.with_(
        has_shadow=int(cfg.shadow is not None and n_lights > 0),
        has_ao=int(cfg.ao is not None),
        has_sss=int(cfg.thickness is not None),
    )


class Effects:
    """The effect stages of one scene; ``frame()`` gives (camera, profiler, scene_args) of this frame."""

    def __init__(
        self,
        context: cl.Context,
        features: FeatureSet,
        generated: dict[str, str],
        cfg: EffectConfig,
        tables: EffectTables,
        frame: Callable[[], tuple],
        build: bool = True,
    ):
        """``build`` False: the configuration and tables only, no stage programs (the naive level does the
        effects in its own kernel)."""
        self.context = context
        self.features = features
        self.frame = frame
        # WORLD_FIELD builds: the world field's kernel arguments of this frame (shadow.cl steps on it).
        self.world_args: Callable[[], list] | None = None
        n_lights = len(tables.lights)
        n_obj = len(tables.obj_bias)
        self.n_lights = n_lights if features.has_shadow else 0
        self.cfg = EffectConfig(
            shadow=cfg.shadow if self.n_lights else None,
            ao=cfg.ao if features.has_ao else None,
            thickness=cfg.thickness if features.has_sss else None,
            upsample=cfg.upsample,
            cull=cfg.cull and can_cull(n_obj) and (self.n_lights > 0 or features.has_ao == 1),
        )
        # More than 255 objects: no light_cull lists; shadow and AO list objects per packet instead.
        self.packet_cull = cfg.cull and not can_cull(n_obj)
        mf = cl.mem_flags

        def upload(a: np.ndarray) -> cl.Buffer:
            return cl.Buffer(context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))

        self.dummy = cl.Buffer(context, mf.READ_ONLY, 16)
        self.obj_bias = upload(
            np.asarray(tables.obj_bias, np.float32).reshape(-1).copy() if n_obj else np.zeros(1, np.float32)
        )
        self.bias_max = float(np.max(tables.obj_bias)) if n_obj else 0.0
        self.obj_sss = upload(np.asarray(tables.obj_sss, np.uint8) if n_obj else np.zeros(1, np.uint8))
        self.bounds = upload(np.asarray(tables.bounds, np.float32))
        # The light lists hold entries: the objects, or with parts split out (tile_cull.split) their parts.
        eb = tables.bounds if tables.entry_bounds is None else tables.entry_bounds
        self.entry_bounds = upload(np.asarray(eb, np.float32))
        self.entry_bounds_soa = upload(bounds_soa(eb))
        self.n_entries = len(eb) if tables.entry_bounds is not None else n_obj
        self.obj_inst = upload(np.asarray(tables.obj_inst, np.int32).reshape(-1))
        self.n_obj = n_obj
        self.light_pos = np.asarray(tables.lights, np.float64).reshape(-1, 3)
        radius = tables.light_radius if tables.light_radius is not None else np.zeros(n_lights)
        self.light_radius = np.asarray(radius, np.float64).reshape(-1)
        lp = np.zeros((max(1, n_lights), 4), np.float32)
        lp[:n_lights, :3] = self.light_pos
        self.lights = upload(lp)
        c = self.cfg
        self.shadow = Shadow(context, features, generated) if c.shadow and build else None
        self.ao = AO(context, features, generated) if c.ao and build else None
        self.thickness = Thickness(context, features, generated) if c.thickness and build else None
        self.light_cull = LightCull(context, features) if c.cull and build else None
        need_up = (c.shadow and c.shadow.divisor > 1) or (c.ao and c.ao.divisor > 1)
        self.upsample = Upsample(context, features) if need_up and build else None

    @property
    def available(self) -> tuple[str, ...]:
        """The factors this scene computes (others are constant: shadow and AO 1, thickness 0)."""
        c = self.cfg
        return tuple(n for n, on in zip(FACTORS, (c.shadow, c.ao, c.thickness), strict=True) if on)

    def stages(self) -> list[str]:
        """Names of the stages whose programs were built."""
        return [s.name for s in (self.light_cull, self.shadow, self.ao, self.upsample, self.thickness) if s]

    def cull_params(self, footprint: float) -> CullParams:
        c = self.cfg
        return CullParams(
            shadow_offset=c.shadow.offset * footprint if c.shadow else 0.0,
            ao_offset=c.ao.offset * footprint if c.ao else 0.0,
            bias_max=self.bias_max,
            shadow_margin=c.shadow.margin if c.shadow else 0.0,
            ao_radius=c.ao.radius if c.ao else 0.0,
        )

    # -- graph ------------------------------------------------------------------------------------------
    def add_passes(self, g: FrameGraph, width: int, height: int) -> tuple[str, ...]:
        """Declare the effect buffers and passes; returns the factor resources that shade should read."""
        c = self.cfg
        cw, ch = cells(width, height)
        gb = ("depth", "normal", "id")
        factors = []
        if c.cull:
            writes = []
            if c.shadow:
                g.resource("shadow_lists", "uint8", (self.n_lights, ch, cw, LIST_STRIDE))
                writes.append("shadow_lists")
            if c.ao:
                g.resource("ao_lists", "uint8", (ch, cw, LIST_STRIDE))
                writes.append("ao_lists")
            g.add_pass("light_cull", reads=("depth",), writes=tuple(writes), run=self._run_cull)
        # Shadow and AO both upsampled: one pass for both (lossless). At one divisor they share the weights;
        # at two (the defaults, 2 and 4) the bilateral packet kernel shares each pixel's reads and point, and
        # elsewhere the pass is two launches (Upsample.enqueue's ``other``).
        joint = bool(c.shadow and c.ao and c.shadow.divisor > 1 and c.ao.divisor > 1)
        if c.shadow:
            d = c.shadow.divisor
            lw, lh = low_size(width, height, d)
            g.resource("shadow", "uint8", (self.n_lights, height, width))
            out = "shadow_lo" if d > 1 else "shadow"
            if d > 1:
                g.resource("shadow_lo", "uint8", (self.n_lights, lh, lw))
            reads = gb + (("shadow_lists",) if c.cull else ())
            g.add_pass("shadow", reads=reads, writes=(out,), run=self._run_shadow)
            if d > 1 and not joint:
                g.add_pass(
                    "upsample_shadow",
                    reads=("shadow_lo", "depth", "normal"),
                    writes=("shadow",),
                    run=self._run_up_shadow,
                )
            factors.append("shadow")
        if c.ao:
            d = c.ao.divisor
            lw, lh = low_size(width, height, d)
            g.resource("ao", "uint8", (height, width))
            out = "ao_lo" if d > 1 else "ao"
            if d > 1:
                g.resource("ao_lo", "uint8", (lh, lw))
            reads = gb + (("ao_lists",) if c.cull else ())
            g.add_pass("ao", reads=reads, writes=(out,), run=self._run_ao)
            if joint:
                g.add_pass(
                    "upsample_shadow_ao",
                    reads=("shadow_lo", "ao_lo", "depth", "normal"),
                    writes=("shadow", "ao"),
                    run=self._run_up_shadow_ao,
                )
            elif d > 1:
                g.add_pass(
                    "upsample_ao", reads=("ao_lo", "depth", "normal"), writes=("ao",), run=self._run_up_ao
                )
            factors.append("ao")
        if c.thickness:
            g.resource("thickness", "uint8", (height, width))
            g.add_pass("thickness", reads=("depth", "id"), writes=("thickness",), run=self._run_thickness)
            factors.append("thickness")
        return tuple(factors)

    def shade_factors(self, ctx) -> dict:
        """The factor buffers for shade.cl (a dummy where an effect is off)."""
        declared = (*ctx.pass_.reads, *ctx.pass_.writes)
        return {k: ctx.buffer(k) if k in declared else self.dummy for k in FACTORS}

    # -- passes -----------------------------------------------------------------------------------------
    def _gb(self, ctx, names: tuple[str, ...] = ("depth", "normal", "id")) -> dict:
        return {k: ctx.buffer(k) for k in names}

    def _run_cull(self, ctx) -> cl.Event:
        cam, prof, _ = self.frame()
        c = self.cfg
        return self.light_cull.enqueue(
            prof,
            ctx.queue,
            cam,
            self.cull_params(cam.footprint),
            ctx.buffer("depth"),
            self.entry_bounds,
            self.entry_bounds_soa,
            self.n_entries,
            self.lights,
            self.n_lights if c.shadow else 0,
            ctx.buffer("shadow_lists") if c.shadow else self.dummy,
            ctx.buffer("ao_lists") if c.ao else None,
            self.dummy,
            wait_for=ctx.wait_for,
        )

    def _run_shadow(self, ctx) -> list:
        cam, prof, scene_args = self.frame()
        world_args = self.world_args() if self.world_args is not None else ()
        p = self.cfg.shadow
        out = ctx.buffer("shadow_lo" if p.divisor > 1 else "shadow")
        lists = ctx.buffer("shadow_lists") if self.cfg.cull else None
        evs = []
        for i in range(self.n_lights):
            evs.append(
                self.shadow.enqueue(
                    prof,
                    ctx.queue,
                    cam,
                    p,
                    [*self.light_pos[i], self.light_radius[i]],
                    i,
                    self._gb(ctx),
                    self.obj_bias,
                    lists,
                    self.dummy,
                    out,
                    scene_args,
                    wait_for=ctx.wait_for,
                    world_args=world_args,
                    objects=(self.bounds, self.obj_inst),
                    packet_lists=self.packet_cull,
                )
            )
        return evs

    def _run_ao(self, ctx) -> cl.Event:
        cam, prof, scene_args = self.frame()
        p = self.cfg.ao
        out = ctx.buffer("ao_lo" if p.divisor > 1 else "ao")
        lists = ctx.buffer("ao_lists") if self.cfg.cull else None
        return self.ao.enqueue(
            prof,
            ctx.queue,
            cam,
            p,
            self._gb(ctx),
            self.obj_bias,
            lists,
            self.dummy,
            out,
            scene_args,
            wait_for=ctx.wait_for,
            objects=(self.bounds, self.obj_inst),
            packet_lists=self.packet_cull,
        )

    def _upsample(self, ctx, factors: tuple[str, ...]) -> list:
        """One upsample pass for ``factors`` (shadow, ao, or both: at one divisor the second set shares the
        first's weights, at two it is Upsample.enqueue's ``other``), from each one's ``*_lo`` buffer to its
        full-resolution one."""
        cam, prof, _ = self.frame()
        planes = {"shadow": self.n_lights, "ao": 1}
        sets = [
            (getattr(self.cfg, k).divisor, ctx.buffer(f"{k}_lo"), planes[k], ctx.buffer(k)) for k in factors
        ]
        div, lo, n, out = sets[0]
        second = other = None
        if len(sets) > 1:
            if sets[1][0] == div:
                second = sets[1][1:]
            else:
                other = sets[1]
        return self.upsample.enqueue(
            prof,
            ctx.queue,
            cam,
            self.cfg.upsample,
            div,
            n,
            self._gb(ctx, _DN),
            lo,
            out,
            name="upsample " + "+".join(factors),
            wait_for=ctx.wait_for,
            second=second,
            other=other,
        )

    def _run_up_shadow(self, ctx) -> list:
        return self._upsample(ctx, ("shadow",))

    def _run_up_ao(self, ctx) -> list:
        return self._upsample(ctx, ("ao",))

    def _run_up_shadow_ao(self, ctx) -> list:
        return self._upsample(ctx, ("shadow", "ao"))

    def _run_thickness(self, ctx) -> cl.Event:
        cam, prof, scene_args = self.frame()
        gb = {"depth": ctx.buffer("depth"), "id": ctx.buffer("id")}
        return self.thickness.enqueue(
            prof,
            ctx.queue,
            cam,
            self.cfg.thickness,
            gb,
            self.obj_sss,
            self.obj_bias,
            self.bounds,
            self.obj_inst,
            ctx.buffer("thickness"),
            scene_args,
            wait_for=ctx.wait_for,
        )

    # -- AOVs -------------------------------------------------------------------------------------------
    def decode(self, name: str, raw: np.ndarray) -> np.ndarray:
        """A factor buffer as the user sees it: shadow (H, W) or (H, W, n_lights) float32 in [0, 1]; ao (H, W)
        float32 in [0, 1]; thickness (H, W) float32 in scene units."""
        if name == "shadow":
            f = raw.astype(np.float32) / 255.0
            return f[0] if f.shape[0] == 1 else np.moveaxis(f, 0, -1)
        if name == "ao":
            return raw.astype(np.float32) / 255.0
        if name == "thickness":
            return raw.astype(np.float32) * (self.cfg.thickness.max_thickness / 255.0)
        raise KeyError(name)
