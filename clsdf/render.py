"""The ``Renderer`` API: a scene and settings in, frames (colour, AOVs, per-stage timings) out.

    from clsdf.scene import Scene
    from clsdf.render import Renderer
    frame = Renderer(Scene.load("scenes/room.toml")).render()
    frame.color        # (H, W, 4) float32, linear
    frame.aovs["depth"]  # (H, W) float32, radial distance, -1 where the ray missed
    frame.timings      # {"trace": ms, "shade": ms, ...} from OpenCL event timestamps

The renderer computes the scene's feature set once, generates the scene's code, builds each stage's program
once, uploads the scene tables, and builds a frame graph whose outputs are the requested AOVs: stages and
buffers that nothing requested are neither built into the plan nor allocated.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field, replace

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame, camera_frame
from hostsched.device import Device, shared_device
from hostsched.features import FeatureSet
from hostsched.graph import FrameGraph
from hostsched.pool import BufferPool
from hostsched.profile import Profiler
from hostsched.stages.effects import FACTORS, Effects, EffectTables, effect_config
from hostsched.stages.light_cull import bounds_table, cull_header
from hostsched.stages.shade import LIGHT_DTYPE, MATERIAL_DTYPE, Shade, ShadeParams
from hostsched.stages.trace import Trace, TraceParams, gbuffer_dtypes
from hostsched.stages.velocity import Temporal

from . import accel, codegen, transform
from .errors import UserError
from .scene import Scene
from .settings import Settings

AOVS = ("color", "depth", "normal", "id", "steps", "shadow", "ao", "thickness", "velocity")


def output_aovs(out, names) -> tuple[str, ...]:
    """The AOVs that ``--aov`` asks for beside the colour, checked: each one of AOVS but colour, and only with
    an .exr output ``out`` (a Path); a wrong one is a one-line UserError naming the choices."""
    aovs = tuple(names) if names else ()
    for a in aovs:
        if a not in AOVS or a == "color":
            raise UserError(
                f"--aov {a}: unknown AOV; expected one of: {', '.join(x for x in AOVS if x != 'color')}"
            )
    if aovs and out.suffix.lower() != ".exr":
        raise UserError(
            f"{out}: AOVs ({', '.join(aovs)}) need an .exr output; 8-bit formats hold colour only"
        )
    return aovs


@dataclass
class Frame:
    """One rendered frame. ``aovs`` holds what was requested, decoded: normal as (H, W, 3) float32."""

    width: int
    height: int
    color: np.ndarray | None
    aovs: dict[str, np.ndarray]
    timings: dict[str, float]
    raw: dict[str, np.ndarray] = field(default_factory=dict)

    def rgb8(self) -> np.ndarray:
        """(H, W, 3) uint8 sRGB of the colour."""
        from .image import linear_to_srgb8

        return linear_to_srgb8(self.color[..., :3])


def oct_decode(packed: np.ndarray) -> np.ndarray:
    """Numpy twin of gbuffer.h ``oct_decode``: (...,) uint32 to (..., 3) float32 unit normals."""
    # float32 throughout (float64 temporaries and np.linalg.norm made this 24 ms per 640x360 frame; 10 ms
    # now); ex, ey are never -0.0 (integers / 32767), so copysign is the kernel's sign test.
    packed = np.asarray(packed, np.uint32)
    one = np.float32(1.0)
    ex = (packed & 0xFFFF).astype(np.uint16).view(np.int16).astype(np.float32) * np.float32(1.0 / 32767.0)
    ey = (packed >> 16).astype(np.uint16).view(np.int16).astype(np.float32) * np.float32(1.0 / 32767.0)
    ax, ay = np.abs(ex), np.abs(ey)
    z = one - ax - ay
    neg = z < 0
    n = np.empty(packed.shape + (3,), np.float32)
    n[..., 0] = np.where(neg, np.copysign(one - ay, ex), ex)
    n[..., 1] = np.where(neg, np.copysign(one - ax, ey), ey)
    n[..., 2] = z
    ln = np.sqrt(np.einsum("...i,...i->...", n, n))
    n /= np.maximum(ln, np.float32(1e-30))[..., None]
    return n


def _use_builtins(dev: Device) -> int:
    """CLSDF_BUILTINS: the device profile's choice (hostsched.device.decide), or the variable's for experiments."""
    env = os.environ.get("CLSDF_BUILTINS")
    if env is not None:
        return int(env == "1")
    return dev.profile.builtins


def scene_features(scene: Scene, settings: Settings, dev: Device) -> FeatureSet:
    n = len(scene.objects)
    return FeatureSet(
        pw=dev.profile.packet,
        clsdf_builtins=_use_builtins(dev),
        has_analytic=int(any(o.shape is not None for o in scene.objects)),
        has_mesh=int(any(o.mesh is not None for o in scene.objects)),
        field_half=int(all(o.mesh.precision == "half" for o in scene.objects if o.mesh is not None)),
        id_bits=8 if n <= 255 else 16,
        normal_tetra=int(settings["trace.normal"] == "tetra"),
        normal_forward=int(settings["trace.normal"] == "forward"),
        relax=int(float(settings["trace.relax"]) > 1.0),
        has_sss=int(_uses_sss(scene)),
        has_shadow=int(len(scene.lights) > 0 and int(settings["shadow.enabled"]) == 1),
        has_ao=int(settings["ao.enabled"]),
        n_objects=n,
        taa=int(settings["taa.enabled"]),
        motion_blur=int(settings["motion_blur.enabled"]),
        packet_list=_packet_list(n, settings, dev),
    )


def _packet_list(n: int, settings: Settings, dev: Device) -> int:
    """Capacity of the per-packet object lists (kernels/include/packet_cull.h).

    A list that overflows walks every object: at 1000 objects (family, 320x180) shadows took 145 ms with
    64-entry lists, 87 with 256 and 68 with 1024 (no overflow). Packets on a CPU afford 2 KiB of IDs each;
    one ray per work-item (GPUs) keeps 64, private memory there being registers.
    """
    m = int(settings["light_cull.packet_max"])
    if m == 0:
        m = 1024 if dev.profile.packet > 1 else 64
    return max(1, min(m, n))


def _uses_sss(scene: Scene) -> bool:
    """Whether some object's material asks for translucency (then the thickness stage runs)."""
    return any(scene.materials[scene.material_index(o.material)].sss is not None for o in scene.objects)


def _generated_headers(gen: codegen.GeneratedScene) -> dict[str, str]:
    """The generated headers of a scene: scene.h and the light-cull masks' scene_cull.h (its unique objects;
    the instanced ones are the generated scene_analytic_masked)."""
    return {"scene.h": gen.header, "scene_cull.h": cull_header(gen.unique, gen.n_objects, gen.entries)}


# Distance functions (unique objects plus instance groups) above which a build is slow enough to announce, and
# the build cost of one more function: 0.032-0.040 s on the shared 2-core EPYC with PoCL (first frame of
# perf/instancing.py's spheres with accel.instancing = 0: 29 s at 1,000 objects and 94 s at 3,000 in issue 18,
# 49.7 s at 1,000 against 10.5 s for 11 functions here at load 7).
LONG_BUILD_FUNCTIONS = 200
LONG_BUILD_SECONDS_PER_FUNCTION = 0.035
_warned_builds: set[int] = set()


def _warn_long_build(gen: codegen.GeneratedScene, generated: dict[str, str]) -> None:
    """One line on stderr, once per scene code and process, before a build that will take long."""
    n = gen.functions
    key = hash(generated["scene.h"])
    if n < LONG_BUILD_FUNCTIONS or key in _warned_builds:
        return
    _warned_builds.add(key)
    size = sum(len(t) for t in generated.values())
    print(
        f"clsdf: building the scene code ({n} distinct analytic shapes, {size / 1024:.0f} KiB of OpenCL C) "
        f"for the trace and effect kernels; expect about {n * LONG_BUILD_SECONDS_PER_FUNCTION:.0f} s",
        file=sys.stderr,
        flush=True,
    )


class Renderer:
    """Renders one scene with one set of settings on one device; programs are built once, at construction.

    Parameters
    ----------
    scene : the loaded scene
    device : a device spec (``"pocl"``, ``"0:1"``, ``"gpu"``), a :class:`hostsched.device.Device`, or None for
        the default choice (``--device``, ``CLSDF_DEVICE``, ``PYOPENCL_CTX``, a GPU, PoCL)
    settings : validated settings, or None for the defaults plus the scene's ``[settings]``
    profile : record per-enqueue event times (always on for ``Frame.timings``; off only costs less host work)
    fields : pre-baked fields (:class:`clsdf.bake.Field`) by object index, for mesh objects whose field comes
        from elsewhere (a simulation, another tool's grid): used as given, never baked or cached
    """

    def __init__(
        self,
        scene: Scene,
        device: str | Device | None = None,
        settings: Settings | None = None,
        profile: bool = True,
        width: int | None = None,
        height: int | None = None,
        fields: dict | None = None,
    ):
        self.scene = scene
        self._given_fields = dict(fields or {})
        for i in self._given_fields:
            if not (0 <= int(i) < len(scene.objects) and scene.objects[int(i)].mesh is not None):
                raise UserError(f"Renderer(fields=...): object {i} is not a mesh object of this scene")
        self.settings = settings if settings is not None else Settings.build(scene_settings=scene.settings)
        packet = int(self.settings["trace.packet"]) or None
        if packet is not None and packet not in (1, 4, 8, 16):
            raise UserError(f"trace.packet = {packet}; expected 0 (automatic), 1, 4, 8 or 16")
        self.device = device if isinstance(device, Device) else shared_device(device, packet)
        # "is None", not "or": --width 0 is a mistake to report, not a request for the scene's width.
        self.width = int(scene.camera.resolution[0] if width is None else width)
        self.height = int(scene.camera.resolution[1] if height is None else height)
        if not (1 <= self.width <= 16384 and 1 <= self.height <= 16384):
            raise UserError(f"image size {self.width}x{self.height}; expected 1 to 16384 pixels on each side")
        if len(scene.objects) > 65535:
            raise UserError(f"{len(scene.objects)} objects; at most 65535 are supported")
        self.features = scene_features(scene, self.settings, self.device)
        self.accel_level = str(self.settings["accel.level"])
        if self.accel_level in accel.CULLED:
            self.features = self.features.with_(tile_cull=1, world_field=int(self.accel_level in accel.WORLD))
        elif self.accel_level == "hybrid":
            self.features = self.features.with_(world_field=1)
        baseline = self.accel_level in accel.BASELINE
        skip = str(self.settings["accel.bound_skip"])
        self.features = self.features.with_(
            bound_skip=int(skip == "on" or (skip == "level" and not baseline))
        )
        start = int(self.settings["trace.start_tile"])
        self.start_tile = (0 if baseline else 8) if start < 0 else start
        self.start_fine = bool(int(self.settings["trace.start_fine"]))
        # Two origins (kernels/include/scene_eval.h): the camera's position, which every camera-relative host
        # table is relative to, and the anchor, the origin of the generated literals and the mesh instances
        # (scene space). The anchor moves only when the camera has gone too far from it (reanchor_limit), so a
        # camera move is a new kernel argument, not a rebuild.
        self.cam_origin = np.asarray(scene.camera.position, np.float64)
        self.anchor = self.cam_origin.copy()
        # Analytic objects that move (animated, or moved by set_transform) read their pose from a table at
        # run time (codegen.dynamic_table); the others have it compiled in.
        self.dynamic = tuple(i for i, o in enumerate(scene.objects) if o.shape is not None and o.animation)
        self.instancing = bool(int(self.settings["accel.instancing"]))
        # Plain unions listed part by part (tile_cull.split) where tile lists are walked, within the lists' IDs.
        self.split_limit = (
            (255 if self.features.id_bits == 8 else 65535)
            if self.accel_level in accel.CULLED and int(self.settings["tile_cull.split"])
            else 0
        )
        self.gen = codegen.generate(scene, self.anchor, self.dynamic, self.instancing, self.split_limit)
        self.dynamic = self.gen.dynamic  # instanced objects always read their pose from the table
        self.generated = _generated_headers(self.gen)
        _warn_long_build(self.gen, self.generated)
        ctx = self.device.context
        # Only the levels that run trace.cl build it (naive and perbox have their own kernels): each scene
        # compiles what it uses.
        self._uses_trace = self.accel_level not in ("naive", *accel.PERBOX)
        self.trace = (
            Trace(ctx, self.features, self.generated, self.start_tile, self.start_fine)
            if self._uses_trace
            else None
        )
        self.shade = Shade(ctx, self.features)
        self.profiler = Profiler(enabled=profile)
        self.pool = BufferPool(ctx)
        self._upload_tables()
        self._init_levels()
        self._init_motion()
        self.world = accel.WorldLevel(self) if self.accel_level in accel.WORLD else None

    # -- scene tables -------------------------------------------------------------------------------------
    def _upload_tables(self) -> None:
        ctx = self.device.context
        mf = cl.mem_flags
        sc = self.scene
        mats = np.zeros(max(1, len(sc.materials)), MATERIAL_DTYPE)
        for i, m in enumerate(sc.materials):
            mats[i]["albedo_ks"] = [*m.color, m.specular_strength]
            if m.sss is not None:
                s = m.sss
                mats[i]["spec_sss"] = [m.specular, 1.0, s.density, s.distortion]
                mats[i]["sss_color_power"] = [*s.color, s.power]
                # .y turns the uchar thickness back into scene units (hostsched/stages/thickness.py).
                mats[i]["sss_scale"] = [s.scale, float(self.settings["sss.max_thickness"]), 0.0, 0.0]
            else:
                mats[i]["spec_sss"] = [m.specular, 0.0, 0.0, 0.0]
        objmat = np.zeros(max(1, len(sc.objects)), np.uint16)
        for i, o in enumerate(sc.objects):
            objmat[i] = sc.material_index(o.material)
        lights = np.zeros(max(1, len(sc.lights)), LIGHT_DTYPE)
        for i, li in enumerate(sc.lights):
            rel = np.asarray(li.position, np.float64) - self.cam_origin
            lights[i]["pos_radius"] = [*rel, li.radius]
            plane = (
                float(i) if self.features.has_shadow else -1.0
            )  # every light casts shadows when they are on
            lights[i]["color_shadow"] = [*(np.asarray(li.color) * li.intensity), plane]
        self._host_tables = (mats, objmat, lights)
        self.tables = {
            "materials": cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=mats),
            "obj_material": cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=objmat),
            "lights": cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lights),
            "n_lights": len(sc.lights),
        }
        self._dummy = cl.Buffer(ctx, mf.READ_ONLY, 16)
        self.scene_args = [self._dummy, self._dummy, self._dummy, np.int32(0)]
        if self.features.has_mesh:  # fields are baked and uploaded once; moves only rewrite the instances
            self._upload_instances() if hasattr(self, "atlas") else self._upload_meshes()
        # obj_xf (scene_eval.h): the moving analytic objects' poses and the instance table (codegen.transform_table).
        xf = codegen.transform_table(sc, self.anchor, self.gen)
        self.scene_args.append(cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=xf))
        # scene_eye (scene_eval.h): the camera in scene space, the last of SCENE_ARGS.
        eye = np.zeros(4, np.float32)
        eye[:3] = self.cam_origin - self.anchor
        self.scene_args.append(eye)
        self.factors = {"shadow": self._dummy, "ao": self._dummy, "thickness": self._dummy}

    def _upload_meshes(self) -> None:
        """Bake (or load from the cache) each distinct field once; one instance per mesh object."""
        from hostsched.atlas import Atlas
        from hostsched.instances import instance_record, instance_table

        from .fieldcache import field_of

        atlas = Atlas("half" if self.features.field_half else "float")
        self.fields: dict[int, object] = {}
        records = []
        for i, o in enumerate(self.scene.objects):
            m = o.mesh
            if m is None:
                continue
            if i in self._given_fields:
                f = self._given_fields[i]
                key = ("given", id(f))
            else:
                key = (str(m.path), *m.bake_settings.values())
                f = field_of(m, self.device)
            self.fields[i] = f
            idx = atlas.add(f.grid(), key=key)
            rot = transform.rotation_matrix(o.rotation)
            records.append(instance_record(rot, o.position, o.scale, idx, i, self.anchor, bool(f.whole)))
        abuf, dbuf = atlas.upload(self.device.context)
        inst = instance_table(records)
        ibuf = cl.Buffer(
            self.device.context, cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR, hostbuf=inst
        )
        self.atlas = atlas
        self._mesh_host = inst
        self.scene_args = [abuf, dbuf, ibuf, np.int32(len(records))]

    def _upload_instances(self) -> None:
        """A new instance table for moved mesh objects (or a moved camera), the atlas as it is."""
        from hostsched.instances import instance_record, instance_table

        recs = []
        for r in self._mesh_host[: self._n_instances]:
            o = self.scene.objects[int(r["id"])]
            recs.append(
                instance_record(
                    transform.rotation_matrix(o.rotation),
                    o.position,
                    o.scale,
                    int(r["field"]),
                    int(r["id"]),
                    self.anchor,
                    bool(r["whole"]),
                )
            )
        inst = instance_table(recs)
        mf = cl.mem_flags
        self._mesh_host = inst
        ibuf = cl.Buffer(self.device.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=inst)
        self.scene_args = [*self._atlas_args, ibuf, np.int32(len(recs))]

    def _init_levels(self) -> None:
        """The accel level's objects and the effects, from the scene as it is (construction and every move)."""
        self.culling = (
            accel.Culling(self, int(self.settings["tile_cull.max"]))
            if self.accel_level in accel.CULLED
            else None
        )
        self.naive = accel.NaiveLevel(self) if self.accel_level == "naive" else None
        self.perbox = self._perbox() if self.accel_level in accel.PERBOX else None
        self._init_effects()

    def _init_effects(self) -> None:
        """Shadow, AO, SSS thickness, their upsampling and light culling (hostsched/stages/effects.py)."""
        sc = self.scene
        bounds = []
        for i, o in enumerate(sc.objects):
            if o.shape is not None:
                bounds.append(codegen.object_bounds(o))
            elif i in getattr(self, "fields", {}):
                flo, fhi = self.fields[i].bounds
                bounds.append(transform.transform_box(flo, fhi, o.position, o.rotation, o.scale))
            else:
                bounds.append(None)  # unknown: always listed
        n = len(sc.objects)
        # Start-offset hook: mesh objects will add their field's cell size (in world units) here; analytic
        # objects need none beyond the footprint term.
        bias = np.zeros(max(1, n), np.float32)
        sss = np.zeros(max(1, n), np.uint8)
        for i, o in enumerate(sc.objects):
            sss[i] = sc.materials[sc.material_index(o.material)].sss is not None
        lights = np.array(
            [np.asarray(li.position, np.float64) - self.cam_origin for li in sc.lights]
        ).reshape(-1, 3)
        # The light lists' entries: with objects split by part (tile_cull.split), each part's own bounds.
        entry_bounds = None
        if self.gen.split:
            eb = []
            for i, part in self.gen.entries:
                o = sc.objects[i]
                eb.append(
                    bounds[i]
                    if part < 0
                    else codegen.object_bounds(replace(o, shape=codegen.union_parts(o)[part]))
                )
            entry_bounds = bounds_table(eb, self.cam_origin)
        tables = EffectTables(
            lights=lights,
            light_radius=np.array([li.radius for li in sc.lights], np.float64),
            entry_bounds=entry_bounds,
            bounds=bounds_table(bounds, self.cam_origin),
            obj_bias=bias[: max(1, n)],
            obj_sss=sss,
            obj_inst=accel.object_instances(sc),
        )
        cfg = effect_config(self.settings, len(sc.lights), bool(self.features.has_sss))
        self.effects = Effects(
            self.device.context,
            self.features,
            self.generated,
            cfg,
            tables,
            lambda: (self._cam, self.profiler, self.scene_args),
            build=self.accel_level != "naive",  # naive.cl does the effects itself
        )
        # The world field's arguments (WORLD_FIELD builds; built after the effects, hence late-bound).
        self.effects.world_args = lambda: self.world.trace_args() if getattr(self, "world", None) else []

    def _init_motion(self) -> None:
        """Velocity, TAA and motion blur (hostsched/stages/velocity.py ``Temporal``)."""
        from hostsched.stages.motion_blur import MotionBlurParams
        from hostsched.stages.taa import TaaParams

        s = self.settings
        taa = blur = None
        if int(s["taa.enabled"]):
            taa = TaaParams(
                feedback=float(s["taa.feedback"]),
                mode=str(s["taa.mode"]),
                gamma=float(s["taa.gamma"]),
                samples=int(s["taa.samples"]),
            )
        if int(s["motion_blur.enabled"]):
            blur = MotionBlurParams(
                shutter=float(s["motion_blur.shutter"]),
                samples=int(s["motion_blur.samples"]),
                tile=int(s["motion_blur.tile"]),
            )
        self.temporal = Temporal(
            self.device.context, self.features, taa, blur, lambda: (self._cam, self.profiler)
        )

    def world_transforms(self) -> np.ndarray:
        """(n, 4, 4) float64 world_from_object of every object, as the scene now places them (the products of
        hostsched.stages.velocity.world_from_object, for all objects at once: 0.36 s a frame less at 20,000)."""
        objs = self.scene.objects
        m = np.zeros((len(objs), 4, 4))
        m[:, 3, 3] = 1.0
        if objs:
            rot = np.array([transform.rotation_matrix(o.rotation) for o in objs])
            m[:, :3, :3] = rot * np.array([float(o.scale) for o in objs])[:, None, None]
            m[:, :3, 3] = np.array([o.position for o in objs], np.float64)
        return m

    # -- moving things between frames -------------------------------------------------------------------------
    def set_transform(self, index: int, position=None, rotation=None, scale: float | None = None) -> None:
        """Move object ``index`` (None keeps a part). Mesh objects rewrite the instance table. An analytic
        object's pose is compiled in until it first moves: that move regenerates scene.h with the object's
        pose read from a table (one rebuild), later moves rewrite the table. Animated objects use the table
        from the start. Moves take effect at the next :meth:`render`, all of them at once."""
        from .animation import moved_object

        objs = list(self.scene.objects)
        if not 0 <= index < len(objs):
            raise UserError(f"set_transform: object {index}; expected 0 to {len(objs) - 1}")
        objs[index] = moved_object(objs[index], position, rotation, scale)
        instanced = index in self.gen.instanced_set  # moves by a table write, never a rebuild
        if objs[index].shape is not None and index not in self.dynamic and not instanced:
            self.dynamic = (*self.dynamic, index)
        self.scene = replace(self.scene, objects=tuple(objs))
        self._moved = True

    def set_camera(self, position=None, target=None, up=None, fov: float | None = None) -> None:
        """Move the camera (None keeps a part). Kernels take the camera's offset from the anchor of the scene
        code as an argument: a move rebuilds nothing unless the camera leaves :meth:`reanchor_limit`."""
        from .animation import moved_camera

        self.scene = replace(self.scene, camera=moved_camera(self.scene.camera, position, target, up, fov))
        self._moved = True

    def cut(self) -> None:
        """A camera cut: the next frame has no previous one (zero velocity, TAA history emptied)."""
        self.temporal.cut(self.pool)

    def _scene_changed(self) -> None:
        self._moved = False
        if self.features.has_mesh:  # _upload_tables resets scene_args: keep the atlas for _upload_instances
            self._atlas_args, self._n_instances = self.scene_args[:2], int(self.scene_args[3])
        ctx = self.device.context
        self.cam_origin = np.asarray(self.scene.camera.position, np.float64)
        if float(np.linalg.norm(self.cam_origin - self.anchor)) > self.reanchor_limit():
            self.anchor = self.cam_origin.copy()
        self.gen = codegen.generate(self.scene, self.anchor, self.dynamic, self.instancing, self.split_limit)
        generated = _generated_headers(self.gen)
        if generated != self.generated:  # programs are cached by source: an unchanged header rebuilds nothing
            self.generated = generated
            self.trace = (
                Trace(ctx, self.features, self.generated, self.start_tile, self.start_fine)
                if self._uses_trace
                else None
            )
        self._upload_tables()
        self._init_levels()
        if getattr(self, "world", None) is not None:
            self.world.sync()

    def reanchor_limit(self) -> float:
        """How far the camera may go from the anchor before a move regenerates the scene code around it.

        Kernels add the camera's offset from the anchor to every camera-space point in float32; keeping the
        offset within the scene's extent and the camera's distance to it keeps that rounding within the
        rounding the points themselves already carry. ``trace.reanchor`` > 0 sets the distance instead.
        """
        limit = float(self.settings["trace.reanchor"])
        if limit > 0.0:
            return limit
        b = accel.scene_bounds(self.scene, getattr(self, "fields", None))
        if b is None:  # only unbounded objects (planes): their code is small, regenerate freely
            return 1.0
        lo, hi = b
        return max(float(np.linalg.norm(hi - lo)), float(np.linalg.norm(0.5 * (lo + hi) - self.cam_origin)))

    # -- per frame ----------------------------------------------------------------------------------------
    def camera(self, jitter: tuple[float, float] = (0.0, 0.0)) -> CameraFrame:
        c = self.scene.camera
        return camera_frame(c.position, c.target, c.up, c.fov, self.width, self.height, jitter)

    def trace_params(self) -> TraceParams:
        s = self.settings
        far = float(s["trace.far"])
        if far <= 0.0:
            far = self._auto_far()
        return TraceParams(
            max_steps=int(s["trace.max_steps"]),
            hit_epsilon=float(s["trace.hit_epsilon"]),
            fallback_epsilon=float(s["trace.fallback_epsilon"]),
            relax=float(s["trace.relax"]),
            far=far,
            normal_epsilon=float(s["trace.normal_epsilon"]),
            normal_min=max(far * 1e-9, 1e-12),
            refine=int(s["trace.refine"]),
            pass_by={"on": "all", "auto": "analytic", "off": "off"}[s["trace.pass_by"]],
            check_angle=float(s["trace.check_angle"]),
            zone=float(s["trace.zone"]),
            mesh_epsilon=float(s["trace.mesh_epsilon"]),
        )

    def _auto_far(self) -> float:
        b = accel.scene_bounds(self.scene, getattr(self, "fields", None))
        if b is None:
            return 1000.0
        lo, hi = b
        corners = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        reach = float(np.max(np.linalg.norm(corners - self.cam_origin, axis=1)))
        return max(2.0 * reach, 1e-3)

    def shade_params(self) -> ShadeParams:
        s, sky = self.settings, self.scene.sky
        return ShadeParams(
            ambient=float(s["shade.ambient"]),
            attenuation=float(s["shade.attenuation"]),
            exposure=float(s["shade.exposure"]),
            zenith=sky.zenith,
            horizon=sky.horizon,
            ground=sky.ground,
        )

    def graph(self, outputs: tuple[str, ...]):
        if self.naive is not None:  # accel.level = naive: one kernel for the whole frame
            return self.naive.graph(outputs)
        w, h = self.width, self.height
        dt = gbuffer_dtypes(self.features)
        g = FrameGraph()
        g.resource("scene", "uint8", (1,), external=True)
        g.resource("depth", dt["depth"].name, (h, w))
        g.resource("normal", dt["normal"].name, (h, w))
        g.resource("id", dt["id"].name, (h, w))
        g.resource("steps", dt["steps"].name, (h, w))
        g.resource("color", "float32", (h, w, 4))
        tiles = self.culling.add_passes(g, w, h) if self.culling is not None else ()
        tiles += self.world.add_passes(g) if self.world is not None else ()
        g.add_pass(
            "trace",
            reads=("scene", *tiles),
            writes=("depth", "normal", "id", "steps"),
            run=self.perbox.run if self.perbox is not None else self._run_trace,
        )
        factors = self.effects.add_passes(g, w, h)
        lit = "lit" if self.temporal.active else "color"  # TAA and motion blur write the final colour
        if lit != "color":
            g.resource(lit, "float32", (h, w, 4))
        g.add_pass("shade", reads=("depth", "normal", "id", *factors), writes=(lit,), run=self._run_shade)
        self.temporal.add_passes(g, w, h, lit)
        return g.compile(outputs)

    def _perbox(self):
        from .perbox import PerBoxLevel

        return PerBoxLevel(self, str(self.settings["trace_box.dispatch"]))

    def _run_trace(self, ctx) -> cl.Event:
        return self.trace.enqueue(
            self.profiler,
            ctx.queue,
            self._cam,
            self._tp,
            {k: ctx.buffer(k) for k in ("depth", "normal", "id", "steps")},
            self.scene_args
            + (self.culling.trace_args(ctx) if self.culling else [])
            + (self.world.trace_args() if self.world else []),
            wait_for=ctx.wait_for,
            start_scene_args=self.scene_args,
        )

    def _run_shade(self, ctx) -> cl.Event:
        return self.shade.enqueue(
            self.profiler,
            ctx.queue,
            self._cam,
            self.shade_params(),
            {k: ctx.buffer(k) for k in ("depth", "normal", "id")},
            self.tables,
            self.effects.shade_factors(ctx),
            ctx.buffer(ctx.pass_.writes[0]),
            wait_for=ctx.wait_for,
        )

    def render(self, aovs: tuple[str, ...] = AOVS, jitter: tuple[float, float] | None = None) -> Frame:
        """Render one frame and read back the requested AOVs (``color`` and any of AOVS; the whole of AOVS, the
        default, is every AOV this level keeps: at accel.level naive, NAIVE_AOVS, whose kernel keeps no
        factors, and naming one it does not keep is a UserError)."""
        bad = [a for a in aovs if a not in AOVS]
        if bad:
            raise UserError(f"unknown AOV '{bad[0]}'; expected one of: {', '.join(AOVS)}")
        if self.naive is not None:
            # AOVS (the default) asks for every AOV the level keeps; one named that the level does not keep is
            # the caller's mistake (clsdf render --aov shadow at naive), not a KeyError later.
            kept = [] if tuple(aovs) == AOVS else [a for a in aovs if a not in accel.NAIVE_AOVS]
            if kept:
                raise UserError(
                    f"AOV '{kept[0]}' is not kept at accel.level naive (its one kernel shades with shadow, AO and "
                    f"thickness inline); expected one of: {', '.join(accel.NAIVE_AOVS)}"
                )
        if getattr(self, "_moved", False):  # set_transform / set_camera since the last frame
            self._scene_changed()
        missing = [a for a in aovs if a in FACTORS and a not in self.effects.available]
        plan = self.graph(tuple(a for a in aovs if a not in missing))
        # A frame of constant AOVs only (effects the scene does not have) runs no pass and needs no scene.
        bufs = self.pool.buffers(plan, external={"scene": self._dummy} if "scene" in plan.resources else None)
        # None: the TAA's Halton jitter when TAA is on, else none.
        self._cam = self.camera(self.temporal.jitter() if jitter is None else jitter)
        self.temporal.begin(self._cam, self.world_transforms())
        self._tp = self.trace_params()
        q = self.device.queue
        plan.execute(bufs, q, profiler=self.profiler)
        raw = {}
        for name in plan.outputs:
            r = plan.resources[name]
            host = np.empty(r.shape, np.dtype(r.dtype))
            self.profiler.copy(q, host, bufs[name], name=f"read {name}", stage="readback")
            raw[name] = host
        q.finish()
        self.temporal.end()
        timings = self.profiler.end_frame()
        out = dict(raw)
        if "normal" in out:
            out["normal"] = oct_decode(raw["normal"])
        for name in missing:  # effects this scene does not have: what shade assumes without them
            out[name] = np.full((self.height, self.width), 0.0 if name == "thickness" else 1.0, np.float32)
        for name in FACTORS:
            if name in raw:
                out[name] = self.effects.decode(name, raw[name])
        color = out.pop("color", None)
        return Frame(self.width, self.height, color, out, timings, raw)

    def info(self) -> dict:
        """What this scene needs: primitives, stages, build options, buffer sizes."""
        # The velocity AOV is there on request; the scene needs its stage only for TAA or motion blur.
        plan = self.graph(
            tuple(
                a
                for a in AOVS
                if (a not in FACTORS or a in self.effects.available)
                and (a != "velocity" or self.temporal.active)
            )
        )
        return {
            "device": f"{self.device.profile.name} ({self.device.profile.platform})",
            "packet": self.features.pw,
            "objects": len(self.scene.objects),
            "primitives": codegen.primitives_used(self.scene),
            "stages": [p.name for p in plan.passes],
            "dropped": list(plan.dropped),
            "build_options": self.features.options(),
            "buffers": {n: r.nbytes for n, r in plan.resources.items() if not r.external},
            "total_bytes": plan.total_bytes,
            "far": self.trace_params().far,
            "fields": [
                {
                    "object": self.scene.objects[i].name,
                    "dims": list(f.dims),
                    "cell": float(f.cell),
                    "precision": f.precision,
                    "storage": getattr(f, "storage", "dense"),
                    "bytes": int(f.nbytes),
                }
                for i, f in getattr(self, "fields", {}).items()
            ],
            "atlas_bytes": int(self.atlas.nbytes) if hasattr(self, "atlas") else 0,
            # Owned by stages across frames, outside the frame graph's pool.
            "stage_bytes": {
                k: v
                for k, v in {
                    "upsample samples": self.effects.upsample.scratch_bytes() if self.effects.upsample else 0,
                }.items()
                if v
            },
        }
