"""Quality and speed settings: every lossy knob, with its default, range and meaning.

Settings come, in increasing priority, from the defaults below, a preset, the scene's ``[settings]`` table and
``--set key=value`` options. Each is validated where it enters; the error names where it came from and, for an
unknown key, the nearest valid one.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from .errors import UserError, choices, nearest


@dataclass(frozen=True)
class Knob:
    kind: type | tuple[str, ...]
    default: object
    lo: float | None = None
    hi: float | None = None
    doc: str = ""
    lossy: bool = True
    allowed: tuple | None = None  # for numbers that take only some values (resolution divisors)


SPEC: dict[str, Knob] = {
    "trace.max_steps": Knob(int, 250, 1, 100000, "sphere-tracing steps per primary ray"),
    "trace.hit_epsilon": Knob(float, 0.5, 1e-4, 64.0, "hit when d < hit_epsilon x pixel footprint x t"),
    "trace.mesh_epsilon": Knob(
        float,
        0.1,
        1e-4,
        64.0,
        "the hit band where the nearest object is a mesh field that lost no thin part (or was baked with "
        "field.thin >= 0.87), x pixel footprint x t; at most trace.hit_epsilon. Grazing rays stop within it of "
        "a mesh's silhouette (pass-by is off at mesh fields); a field that lost a part keeps trace.hit_epsilon, "
        "whose band shows that part's dip",
    ),
    "trace.fallback_epsilon": Knob(
        float,
        8.0,
        0.0,
        1e3,
        "on running out of steps, keep the best candidate if |d|/t is below this x footprint",
    ),
    "trace.refine": Knob(
        int,
        4,
        0,
        8,
        "hit refinement (kernels/include/march.h): 0 off; 1 the secant of the march's last two samples; "
        "n > 1 that and n - 1 more samples of the distance, each with its secant step",
    ),
    "trace.pass_by": Knob(
        ("auto", "on", "off"),
        "auto",
        doc="refinement (trace.refine > 1) that finds a ray passing a silhouette by lets it march on; auto: where "
        "the nearest object is analytic, not a mesh field (a thin part of a field, whose distance need not "
        "reach zero, would be passed by too: tests/test_extremes.py::test_thin_mesh); on: everywhere",
    ),
    "trace.check_angle": Knob(
        float,
        0.0,
        0.0,
        75.0,
        "refinement (trace.refine > 1) keeps the march's own secant root, with no check sample, where the ray's "
        "last step met the surface within this angle of its normal, in degrees (its distance fell at least "
        "cos(angle) per unit t). Lossy: a ray heading straight at an edge or corner that it passes by looks "
        "the same and keeps the edge's hit, and curved surfaces keep the longer secant's error (the room: frame "
        "0.98x at 65, wrong IDs 0.36 -> 0.43 %; at 320x180 depth p99 0.32 -> 0.88 px at 65, 30 px at 75, where "
        'pass-by is lost: perf/README.md, "Session 17"). 0: every hit is checked; at most 75 (the unchecked '
        "step's reach, 4 x d: kernels/include/march.h)",
    ),
    "trace.zone": Knob(
        float,
        0.0,
        0.0,
        15.75,
        "refinement (trace.refine > 1) starts a few steps early: a ray whose distance falls and lies within this "
        "many hit bands of an analytic object stops marching there and refines, a hit only once a sample "
        "converges on the surface (kernels/include/march.h MARCH_ZONE; in quarters). Lossy where the secant's "
        "step crosses a thin object in front of the surface it aims at. The room at 640x360 at 2: frame against "
        "refine 0 1.096x -> 1.077x (Intel), 1.092x -> 1.062x (PoCL); at 320x180 PSNR against the reference "
        'preset 29.75 -> 29.49 dB, FLIP 0.0331 -> 0.0337 (perf/README.md, "Session 20"). 0: off',
    ),
    "trace.relax": Knob(float, 1.0, 1.0, 1.95, "over-relaxation factor (1 = plain sphere tracing)"),
    "trace.far": Knob(float, 0.0, 0.0, 1e12, "far plane in scene units (0: from the scene bounds)"),
    "trace.reanchor": Knob(
        float,
        0.0,
        0.0,
        1e12,
        "camera distance from the scene code's origin beyond which a camera move regenerates the code "
        "(0: the scene's extent or the camera's distance to it, whichever is larger)",
        lossy=False,
    ),
    "trace.normal": Knob(
        ("central", "forward", "tetra"),
        "central",
        doc="normal estimator: central differences (6 samples), forward differences (4: the point and +x, +y, "
        "+z) or a tetrahedron (4)",
    ),
    "trace.normal_epsilon": Knob(
        float,
        0.25,
        1e-3,
        16.0,
        "normal difference step in pixel footprints at the hit (0.25: against 0.5, the room's normal p99 "
        "15.5 -> 10.3 deg from the exact normals, FLIP 0.041 -> 0.040 against a reference at 0.125, the same "
        "time; perf/README.md, Presets)",
    ),
    "trace.start_tile": Knob(
        int,
        -1,
        allowed=(-1, 0, 8, 16, 32),
        lossy=False,
        doc="start pass: a cone marched per tile of this many pixels a side gives its rays a free start depth "
        "(0: rays start at the camera; -1: by level, 0 at naive and deferred, the talk's trace, 8 above); "
        "hits stay within the hit band",
    ),
    "trace.start_fine": Knob(
        int,
        1,
        0,
        1,
        "after the start pass, a second one per 4x4 pixels goes on with each tile's cone from its tile's "
        "depth, narrower, and the rays start there (0: they start at the start pass's depth); hits stay "
        "within the hit band",
        lossy=False,
    ),
    "trace.packet": Knob(
        int, 0, 0, 16, "rays per work-item: 0 = from the device profile, else 1, 4, 8 or 16", lossy=False
    ),
    "shade.ambient": Knob(float, 0.2, 0.0, 10.0, "ambient term (sky light) strength"),
    "shade.attenuation": Knob(float, 0.0005, 0.0, 1e6, "light falloff: 1 / (1 + attenuation x distance^2)"),
    "shade.exposure": Knob(float, 1.0, 1e-6, 1e6, "linear scale before sRGB encoding"),
    # Accelerations (issue 5): the talk's ladder, cumulative; the lossless ones never change the image.
    "accel.level": Knob(
        ("naive", "deferred", "culled", "undersampled", "world", "tight", "perbox", "hybrid"),
        "culled",
        lossy=False,
        doc="naive: one kernel per frame; deferred: the stages over all objects; culled: + per-8x8-tile "
        "object lists; undersampled: culled; world, tight: + the world field (clsdf/accel.py); perbox: each "
        "object traced in its own box; hybrid: perbox + the world field",
    ),
    "accel.bound_skip": Knob(
        ("level", "on", "off"),
        "level",
        lossy=False,
        doc="mesh unions skip the fields whose box bound cannot beat the running minimum; level: off at "
        "naive and deferred (the talk's union samples every field at every step), on above",
    ),
    "accel.instancing": Knob(
        int,
        1,
        0,
        1,
        "analytic objects of equal shapes share one function over an instance table (build time follows the "
        "distinct shapes; bit-identical to 0, each object its own code)",
        lossy=False,
    ),
    "world.resolution": Knob(
        int, 64, 2, 1024, "world field: cells along the scene bounds' longest side", lossy=False
    ),
    "world.band": Knob(
        float, 8.0, 1.0, 1e4, "world field: values clamp here, moves dirty this far (cells)", lossy=False
    ),
    "world.switch_cells": Knob(
        float, 2.0, 0.0, 1e4, "world field: step on it alone above this, in cells", lossy=False
    ),
    "world.budget": Knob(
        int, 1 << 18, 1, 1 << 30, "world field: cells recomputed per frame after the first", lossy=False
    ),
    "trace_box.dispatch": Knob(
        ("list", "object"),
        "list",
        lossy=False,
        doc="perbox: one launch over all (object, tile) pairs, or one per object",
    ),
    "tile_cull.split": Knob(
        int,
        1,
        0,
        1,
        "1: an object whose shape is a plain union is listed part by part, each part by its own bounds (the "
        "room's two rows of pillars), while the entries fit the lists' IDs; 0: whole objects",
        lossy=False,
    ),
    "tile_cull.max": Knob(
        int,
        0,
        0,
        65534,
        "object IDs per tile list (0: every object, while the lists take at most 16 MiB); a fuller tile "
        "walks all objects",
        lossy=False,
    ),
    # Deferred effects (issue 4): distances in scene units, offsets in pixel footprints at the hit's distance.
    "shadow.enabled": Knob(
        int, 1, 0, 1, "shadows (1; soft by each light's radius) or none (0); never without lights"
    ),
    "shadow.divisor": Knob(int, 2, allowed=(1, 2, 4), doc="shadow resolution: 1/divisor of the image"),
    "shadow.max_steps": Knob(int, 64, 1, 10000, "sphere-tracing steps per shadow ray"),
    "shadow.offset": Knob(float, 1.0, 0.0, 1e3, "shadow ray start along the normal, in pixel footprints"),
    "ao.enabled": Knob(int, 1, 0, 1, "ambient occlusion (1) or none (0)"),
    "ao.divisor": Knob(int, 4, allowed=(1, 2, 4), doc="AO resolution: 1/divisor of the image"),
    "ao.taps": Knob(int, 4, 1, 64, "AO taps per direction"),
    "ao.dirs": Knob(int, 5, 1, 32, "AO directions: the normal plus dirs - 1 tilted ones"),
    "ao.radius": Knob(float, 1.0, 1e-6, 1e9, "farthest AO tap, in scene units"),
    "ao.strength": Knob(float, 1.0, 0.0, 100.0, "scale of the AO occlusion"),
    "upsample.method": Knob(
        ("nearest", "bilinear", "gaussian", "bilateral"),
        "bilateral",
        doc="how low-resolution shadow and AO reach full resolution",
    ),
    "upsample.depth_sigma": Knob(
        float, 0.1, 1e-9, 1e9, "bilateral: tangent-plane distance scale, scene units"
    ),
    "upsample.normal_power": Knob(int, 8, 0, 64, "bilateral: exponent of the normal agreement"),
    "sss.max_thickness": Knob(float, 4.0, 1e-6, 1e9, "SSS thickness saturates here (scene units)"),
    "sss.max_steps": Knob(int, 32, 1, 10000, "steps of the SSS thickness march"),
    "sss.cull": Knob(
        int, 1, 0, 1, "per-packet object lists for the SSS thickness march (lossless)", lossy=False
    ),
    "light_cull.enabled": Knob(
        int, 1, 0, 1, "per-cell object lists for shadow and AO (lossless)", lossy=False
    ),
    "light_cull.packet_max": Knob(
        int,
        0,
        0,
        65535,
        "IDs per packet list (SSS, and shadow and AO above 255 objects); 0: every object up to 1024 with "
        "ray packets, 64 with one ray per work-item; a fuller packet walks all objects",
        lossy=False,
    ),
    # Motion (issue 9): temporal anti-aliasing and motion blur, both post-processes over the velocity buffer.
    "taa.enabled": Knob(
        int, 0, 0, 1, "temporal anti-aliasing: jittered frames resolved against their history"
    ),
    "taa.feedback": Knob(float, 0.1, 0.01, 1.0, "TAA: weight of the current frame once the history is full"),
    "taa.mode": Knob(
        ("clamp", "clip"), "clip", doc="TAA history limit in YCoCg: min/max clamp or variance clip"
    ),
    "taa.gamma": Knob(float, 1.0, 0.1, 8.0, "TAA clip: box half-size in standard deviations of the 3x3"),
    "taa.samples": Knob(int, 16, 1, 1024, "TAA: length of the Halton (2, 3) jitter cycle"),
    "motion_blur.enabled": Knob(
        int, 0, 0, 1, "motion blur from the velocity buffer (object and camera motion)"
    ),
    "motion_blur.shutter": Knob(float, 0.5, 0.0, 4.0, "motion blur: exposure in frames (0.5: 180 degrees)"),
    "motion_blur.samples": Knob(int, 16, 1, 256, "motion blur: time samples per pixel"),
    "motion_blur.tile": Knob(
        int, 16, 1, 256, "motion blur: velocity tile in pixels; blurs stop at twice this"
    ),
}

PRESETS: dict[str, dict[str, object]] = {
    # Chosen on the Pareto front of perf/tradeoff (perf/README.md, "Presets"). fast keeps the defaults' hit
    # test (silhouettes and thin parts as balanced) and takes the cheap end of every effect and estimator that
    # costs little error: 0.6-0.7x balanced's frame time. balanced is the defaults (see PRESET_BOUNDS).
    "fast": {
        "trace.max_steps": 96,
        "trace.normal": "forward",  # the tetrahedron's cost; room normal p99 33.5 -> 18.8 deg (perf/README.md)
        "trace.relax": 1.2,
        "shadow.divisor": 4,
        "shadow.max_steps": 32,
        "ao.taps": 2,
        "ao.dirs": 3,
        "sss.max_steps": 16,
        "upsample.method": "bilinear",
    },
    "balanced": {},
    "reference": {
        "trace.max_steps": 2000,
        "trace.hit_epsilon": 0.05,
        # The reference image's normals from an eighth of a footprint: nearer the exact normals than any step
        # the other presets take (room normal p99 8.5 deg at 320x180), so image metrics no longer favour the
        # step the reference happened to share (perf/README.md, "The normal step").
        "trace.normal_epsilon": 0.125,
        "trace.fallback_epsilon": 0.0,
        "shadow.divisor": 1,
        "shadow.max_steps": 1000,
        "ao.divisor": 1,
        "ao.taps": 8,
        "ao.dirs": 9,
        "sss.max_steps": 256,
    },
}


# Each preset's measured error, with margin: the documented bound (tests/test_presets.py checks it on a scene
# the presets were not chosen on). Measured by `python -m perf.tradeoff --only preset,trace.normal_epsilon` (and
# `--size 160x90`) on scenes/room.toml and clsdf.scenegen.family(10) at 320x180 and 160x90, Intel's CPU runtime
# at packet 16 on the 2-core Zen 4 EPYC, 2026-12-24, with the normal step at a quarter of a footprint (the
# reference's at an eighth): the worst of those four, x1.5 (PSNR: minus 3 dB). Balanced's depth p99 is 0.32 px
# at 320x180 (room) and 12.4 px at 160x90, where a pixel is four times the area and more of the grazing rays
# stop within the band of a silhouette. The runs: perf/results/tradeoff_normal_step_*.json. No silhouette
# bound: in the closed hall every ray hits, so the study cannot measure it.
# Metric names as clsdf.metrics.METRICS (psnr a lower bound, the rest upper) against the exact G-buffer and
# the reference preset's image (float fields at 2x); id_mismatch is the tie-aware count (perf.tradeoff.
# id_wrong), since the study scenes' coplanar floor and hall made ~17 % of either ID right (the room's floor
# and hall no longer tie since 2026-12-22: its plain count is 0.0079 at balanced, perf/README.md).
PRESET_BOUNDS: dict[str, dict[str, float]] = {
    "fast": {
        "depth_px_p99": 17.2,
        "normal_deg_p99": 74.0,
        "id_mismatch": 0.0179,
        "psnr": 18.4,
        "flip": 0.162,
    },
    "balanced": {
        "depth_px_p99": 18.6,
        "normal_deg_p99": 47.9,
        "id_mismatch": 0.0183,
        "psnr": 20.7,
        "flip": 0.0899,
    },
    "reference": {
        "depth_px_p99": 0.210,
        "normal_deg_p99": 31.2,
        "id_mismatch": 0.0075,  # x1.5 gives 0.0023, below the held-out scene's 0.0027: the earlier bound kept
        "psnr": 29.2,  # minus 3 dB gives 31.1, above the held-out scene's 31.0: the earlier bound kept
        "flip": 0.0137,
    },
}


def _coerce(key: str, knob: Knob, value: object, where: str) -> object:
    if isinstance(knob.kind, tuple):
        if not isinstance(value, str) or value not in knob.kind:
            raise UserError(f"{where}: {key} = {value!r}; expected one of: {choices(knob.kind)}")
        return value
    if isinstance(value, bool):
        raise UserError(f"{where}: {key} = {value!r} is a boolean; expected a number")
    if isinstance(value, str):
        try:
            value = float(value) if knob.kind is float else int(value, 0)
        except ValueError:
            raise UserError(
                f"{where}: {key} = {value!r} is not {'a number' if knob.kind is float else 'an integer'}"
            ) from None
    if knob.kind is int:
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if not isinstance(value, int):
            raise UserError(f"{where}: {key} = {value!r}; expected an integer")
    elif knob.kind is float:
        if not isinstance(value, int | float):
            raise UserError(f"{where}: {key} = {value!r}; expected a number")
        value = float(value)
        if not math.isfinite(value):
            raise UserError(f"{where}: {key} = {value!r}; expected a finite number")
    if knob.allowed is not None and value not in knob.allowed:
        raise UserError(f"{where}: {key} = {value!r}; expected one of: {', '.join(map(str, knob.allowed))}")
    if knob.lo is not None and value < knob.lo or knob.hi is not None and value > knob.hi:
        raise UserError(f"{where}: {key} = {value!r} is out of range; expected {knob.lo} to {knob.hi}")
    return value


class Settings(Mapping):
    """An immutable, validated mapping from dotted keys to values, with every key present."""

    def __init__(self, values: Mapping[str, object] | None = None):
        self._v = {k: s.default for k, s in SPEC.items()}
        if values:
            self._v.update(values)

    @classmethod
    def build(
        cls,
        preset: str | None = None,
        scene_settings: Iterable[tuple[str, object]] = (),
        overrides: Iterable[str] | Mapping[str, object] = (),
        scene_where: str = "scene [settings]",
    ) -> Settings:
        """Defaults < preset < scene < overrides (``"key=value"`` strings or a mapping)."""
        vals: dict[str, object] = {}
        if preset is not None:
            if preset not in PRESETS:
                raise UserError(f"--preset: unknown preset '{preset}'; expected one of: {choices(PRESETS)}")
            vals.update(PRESETS[preset])
        for k, v in scene_settings:
            vals[k] = cls._check(k, v, scene_where)
        if isinstance(overrides, Mapping):
            items = list(overrides.items())
            where = "settings"
        else:
            items = []
            for o in overrides:
                if "=" not in o:
                    raise UserError(f"--set {o!r}: expected key=value, e.g. --set trace.max_steps=128")
                k, v = o.split("=", 1)
                items.append((k.strip(), v.strip()))
            where = "--set"
        for k, v in items:
            vals[k] = cls._check(k, v, where)
        return cls(vals)

    @staticmethod
    def _check(key: str, value: object, where: str) -> object:
        knob = SPEC.get(key)
        if knob is None:
            raise UserError(
                f"{where}: unknown setting '{key}'{nearest(key, SPEC)}; expected one of: {choices(SPEC)}"
            )
        return _coerce(key, knob, value, where)

    def __getitem__(self, key: str) -> object:
        return self._v[key]

    def __iter__(self):
        return iter(self._v)

    def __len__(self) -> int:
        return len(self._v)

    def replace(self, **dotted: object) -> Settings:
        """A copy with some keys changed (use ``**{"trace.max_steps": 64}``)."""
        vals = dict(self._v)
        for k, v in dotted.items():
            vals[k] = self._check(k, v, "settings")
        return Settings(vals)

    def diff(self) -> dict[str, object]:
        """Keys that differ from the defaults."""
        return {k: v for k, v in self._v.items() if v != SPEC[k].default}
