"""The ``trace`` stage: primary sphere tracing into the G-buffer (kernels/trace.cl)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.program import CACHE, build
from hostsched.stages.common import KernelStage, f4, pad, size_args, view_args

READS = ("scene",)
WRITES = ("depth", "normal", "id", "steps")


@dataclass(frozen=True)
class TraceParams:
    """Per-frame parameters (runtime arguments: changing them never rebuilds the program).

    hit_epsilon, fallback_epsilon and normal_epsilon are in pixel footprints; far and normal_min in scene units;
    refine: hit refinement (kernels/include/march.h), 0 off, 1 the march's secant, n > 1 with n - 1 samples;
    pass_by: a refined ray found passing a surface by marches on: "off", "analytic" (where its nearest object
        is analytic: trace.pass_by auto) or "all" (mesh fields too: on);
    mesh_epsilon: the hit band where the nearest object is a whole mesh field (clsdf.bake.Field.whole), in
        pixel footprints, at most hit_epsilon (None: hit_epsilon; kernels/include/march.h march_band);
    check_angle: degrees; refinement takes no check sample where the march's last step met the surface within
        this angle of its normal (0: every hit is checked; kernels/include/march.h MARCH_FACE_COS);
    zone: with refinement samples, rays at analytic objects start refining once within this many hit bands
        (0: off; kernels/include/march.h MARCH_ZONE), in quarters.
    """

    max_steps: int = 250
    hit_epsilon: float = 0.5
    fallback_epsilon: float = 8.0
    relax: float = 1.0
    far: float = 1000.0
    normal_epsilon: float = 0.25
    normal_min: float = 1e-6
    refine: int = 0
    pass_by: str = "off"
    mesh_epsilon: float | None = None
    check_angle: float = 0.0
    zone: float = 0.0

    @property
    def mesh_band(self) -> float:
        """The hit band at whole mesh fields, in pixel footprints."""
        if self.mesh_epsilon is None:
            return self.hit_epsilon
        return min(self.hit_epsilon, self.mesh_epsilon)

    @property
    def refine_arg(self) -> int:
        """The kernels' ``refine`` argument: the sample count, bit 8 for pass-by at analytic objects, bit 9 at
        every object (march.h MARCH_SAMPLES), in bits 16-23 the cosine of check_angle in 255ths (0: off;
        march.h MARCH_FACE_COS), and in bits 24-29 the zone in quarters of the hit band (march.h MARCH_ZONE)."""
        bits = {"off": 0, "analytic": 256, "all": 256 | 512}[self.pass_by]
        zone = max(0, min(63, round(4.0 * self.zone))) << 24
        return int(self.refine) | bits | face_cos_bits(self.check_angle) << 16 | zone


def face_cos_bits(check_angle: float) -> int:
    """The cosine of ``check_angle`` (degrees) rounded to 255ths, at least 1; 0 when the angle is 0 (every hit
    checked). The kernels skip the check where the distance fell at least that much per unit t."""
    if check_angle <= 0.0:
        return 0
    return max(1, min(255, round(255.0 * math.cos(math.radians(check_angle)))))


def gbuffer_dtypes(features: FeatureSet) -> dict[str, np.dtype]:
    return {
        "depth": np.dtype(np.float32),
        "normal": np.dtype(np.uint32),
        "id": np.dtype(np.uint8 if features.id_bits == 8 else np.uint16),
        "steps": np.dtype(np.uint16),
    }


START_TILES = (0, 8, 16, 32)  # trace.start_tile: 0 = no start pass
FINE_TILE = 4  # trace.start_fine: the fine pass's tiles (a packet, at most 4x4, lies in one)


class Trace(KernelStage):
    """Primary tracing, optionally after the start pass (trace_start.cl): ``start_tile`` pixels a side of
    the tiles whose cones it marches (0: every ray starts at the camera); with ``fine``, a second pass over
    tiles of FINE_TILE pixels continues each one's cone from its tile's depth, and the rays start there."""

    name = "trace"

    def __init__(
        self,
        context: cl.Context,
        features: FeatureSet,
        generated: dict[str, str],
        start_tile: int = 0,
        fine: bool = False,
    ):
        if start_tile not in START_TILES:
            raise ValueError(f"start_tile {start_tile}; expected one of {START_TILES}")
        super().__init__(context, features, generated=generated)
        self.start_tile = int(start_tile)
        self.fine = bool(fine) and self.start_tile > 0
        self._start: dict[int, tuple[tuple[int, int], cl.Buffer]] = {}
        self._dummy = cl.Buffer(context, cl.mem_flags.READ_ONLY, 4)
        if self.start_tile:
            prog = build(context, "trace_start", features.options(), generated)
            self.start_kernel = CACHE.kernel(prog, "trace_start")

    @property
    def read_tile(self) -> int:
        """The tile size of the start depths the trace reads (0: none)."""
        return FINE_TILE if self.fine else self.start_tile

    def start_buffer(self, w: int, h: int, s: int) -> cl.Buffer:
        """The start depths of the pass over tiles of ``s`` pixels, one float per tile, row-major."""
        if s not in self._start or self._start[s][0] != (w, h):
            n = ((w + s - 1) // s) * ((h + s - 1) // s)
            self._start[s] = ((w, h), cl.Buffer(self.context, cl.mem_flags.READ_WRITE, 4 * n))
        return self._start[s][1]

    def _start_pass(self, prof, queue, cam, p, tile, out, parent, parent_tile, scene_args, wait_for):
        bw, bh = self.tile  # lanes: a block of bw x bh tiles (trace_start.cl)
        n = -(-((cam.width + tile - 1) // tile) // bw) * -(-((cam.height + tile - 1) // tile) // bh)
        local = 8 if self.features.pw > 1 else 64
        self.start_kernel.set_args(
            *size_args(cam.width, cam.height),
            np.int32(tile),
            *view_args(cam),
            f4([p.far, p.hit_epsilon * cam.footprint, 0.0, 0.0]),
            np.int32(p.max_steps),
            out,
            parent,
            np.int32(parent_tile),
            *scene_args,
        )
        return prof.kernel(
            queue,
            self.start_kernel,
            (pad(n, local),),
            (local,),
            name="trace_start" if parent_tile == 0 else "trace_start fine",
            stage="trace",
            wait_for=wait_for,
        )

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        p: TraceParams,
        out: dict,
        scene_args: list,
        wait_for=None,
        start_scene_args: list | None = None,
    ) -> cl.Event:
        """``scene_args``: SCENE_PARAMS, then the TILE_PARAMS and WORLD_PARAMS of the build;
        ``start_scene_args``: SCENE_PARAMS alone, for the start pass (none without it)."""
        fp = cam.footprint
        view = view_args(cam)
        start, tile = self._dummy, 0
        if self.start_tile and start_scene_args is not None:
            tile = self.start_tile
            start = self.start_buffer(cam.width, cam.height, tile)
            ev = self._start_pass(
                prof, queue, cam, p, tile, start, self._dummy, 0, start_scene_args, wait_for
            )
            if self.fine:
                fine = self.start_buffer(cam.width, cam.height, FINE_TILE)
                ev = self._start_pass(
                    prof, queue, cam, p, FINE_TILE, fine, start, tile, start_scene_args, [ev]
                )
                start, tile = fine, FINE_TILE
            wait_for = [ev]
        args = (
            *size_args(cam.width, cam.height),
            *view,
            f4([p.hit_epsilon * fp, p.fallback_epsilon * fp, p.far, p.relax]),
            np.float32(p.mesh_band * fp),
            f4([p.normal_epsilon * fp, p.normal_min, 0.0, 0.0]),
            np.int32(p.max_steps),
            np.int32(p.refine_arg),
            out["depth"],
            out["normal"],
            out["id"],
            out["steps"],
            start,
            np.int32(tile),
            *scene_args,
        )
        return self.launch(prof, queue, args, cam.width, cam.height, wait_for=wait_for)
