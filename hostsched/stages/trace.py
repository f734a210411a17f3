"""The ``trace`` stage: primary sphere tracing into the G-buffer (kernels/trace.cl)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.program import CACHE, build

from .common import f4, grid2d, tile_of

READS = ("scene",)
WRITES = ("depth", "normal", "id", "steps")


@dataclass(frozen=True)
class TraceParams:
    """Per-frame parameters (runtime arguments: changing them never rebuilds the program).

    hit_epsilon, fallback_epsilon and normal_epsilon are in pixel footprints; far and normal_min in scene units.
    """

    max_steps: int = 250
    hit_epsilon: float = 0.5
    fallback_epsilon: float = 8.0
    relax: float = 1.0
    far: float = 1000.0
    normal_epsilon: float = 0.5
    normal_min: float = 1e-6


def gbuffer_dtypes(features: FeatureSet) -> dict[str, np.dtype]:
    return {
        "depth": np.dtype(np.float32),
        "normal": np.dtype(np.uint32),
        "id": np.dtype(np.uint8 if features.id_bits == 8 else np.uint16),
        "steps": np.dtype(np.uint16),
    }


class Trace:
    name = "trace"

    def __init__(self, context: cl.Context, features: FeatureSet, generated: dict[str, str]):
        self.features = features
        self.program = build(context, "trace", features.options(), generated)
        self.kernel = CACHE.kernel(self.program, "trace")
        self.tile = tile_of(features.pw)
        self.local = (4, 4) if features.pw > 1 else (8, 8)

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        p: TraceParams,
        out: dict,
        scene_args: list,
        wait_for=None,
    ) -> cl.Event:
        fp = cam.footprint
        self.kernel.set_args(
            np.int32(cam.width),
            np.int32(cam.height),
            cam.right,
            cam.up,
            cam.fwd,
            f4([cam.jitter[0], cam.jitter[1], 0.0, 0.0]),
            f4([p.hit_epsilon * fp, p.fallback_epsilon * fp, p.far, p.relax]),
            f4([p.normal_epsilon * fp, p.normal_min, 0.0, 0.0]),
            np.int32(p.max_steps),
            out["depth"],
            out["normal"],
            out["id"],
            out["steps"],
            *scene_args,
        )
        gsize = grid2d(cam.width, cam.height, self.tile, self.local)
        return prof.kernel(
            queue, self.kernel, gsize, self.local, name="trace", stage="trace", wait_for=wait_for
        )
