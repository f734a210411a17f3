"""Cutting a frame range into chunks, and the warm-up frames that start each chunk.

A chunk renders its frames on one worker with one fresh renderer. What a frame depends on from the frames
before it is rebuilt by rendering some of them first, without writing them (the chunk's *warm-up*):

- nothing carries over (no TAA, no motion blur): no warm-up; the frames are byte-identical to a
  single-process run;
- velocity and motion blur need the frame just before: one warm-up frame, and byte-identical again;
- TAA's history is a running blend of every frame since the start (weight ``1 - taa.feedback`` per frame,
  bounded by the neighbourhood clamp): ``TAA_WARMUP`` frames bring a chunk within ``TAA_TOLERANCE`` of the
  single-process frame (measured: ``python -m perf.dist_bench --warmup``, perf/README.md "Distributed").
  The chunk's renderer starts the jitter sequence at the phase the single run has there, so only the
  history's depth differs.

- the world field (levels ``world``, ``tight``, ``hybrid``) under a binding ``world.budget`` carries a
  backlog of cells to recompute from frame to frame, which a fresh renderer does not have (it builds its
  field whole): ``WORLD_WARMUP`` frames. Measured on tests/test_dist.py's scene at 96x64 (a ball moving
  every frame, motion blur on), chunk at frame 20: at the default budget one warm-up frame is bit-identical;
  at ``world.budget = 3000`` the largest difference is 1.0 with none, 0.0103 with 1 to 4, 0 with 8. A
  larger scene or a smaller budget drains its backlog more slowly: ``--warmup`` sets more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TAA_WARMUP = 40
"""Warm-up frames before a TAA chunk (measured against TAA_TOLERANCE at taa.feedback = 0.1)."""
WORLD_WARMUP = 8
"""Warm-up frames before a chunk at a world-field level (the budget's backlog; see the module docstring)."""
TAA_TOLERANCE = 1.0 / 255.0
"""Largest absolute difference in linear colour, any pixel and channel, allowed against a single run."""


@dataclass(frozen=True)
class Chunk:
    """Frames ``first..last`` (inclusive) are this chunk's; rendering starts at ``start`` (<= first)."""

    start: int
    first: int
    last: int

    @property
    def warmup(self) -> int:
        return self.first - self.start


def warmup_frames(settings) -> int:
    """Warm-up frames a chunk needs with these settings (see the module docstring)."""
    from clsdf.accel import WORLD

    w = 0
    if int(settings["taa.enabled"]):
        # History weight (1 - feedback) per frame: a deeper history for a smaller feedback.
        fb = float(settings["taa.feedback"])
        scale = math.log(0.9) / math.log(max(1e-6, 1.0 - fb)) if fb < 1.0 else 0.0
        w = max(1, math.ceil(TAA_WARMUP * scale))
    elif int(settings["motion_blur.enabled"]):
        w = 1
    if str(settings["accel.level"]) in WORLD:
        w = max(w, WORLD_WARMUP)
    return w


def default_chunk(n_frames: int, n_workers: int) -> int:
    """Frames per chunk: about two chunks per worker (a killed worker loses half its share, and the second
    round balances the load), at least 8 frames: each chunk pays a fresh renderer and its warm-up frames
    (0.2-0.9 s and one frame for the room at 320x180 on a loaded 2-core CPU: perf/README.md "Distributed")."""
    return max(8, math.ceil(n_frames / max(1, 2 * n_workers)))


def plan_chunks(frames: range, done: list[bool], chunk: int, warmup: int) -> list[Chunk]:
    """Chunks of at most ``chunk`` frames covering ``frames``, leaving out those whose frames are all done.

    Parameters
    ----------
    frames : the whole sequence (warm-up never starts before ``frames.start``)
    done : per frame of ``frames``, whether its output already exists
    chunk : frames per chunk (>= 1)
    warmup : warm-up frames before each chunk
    """
    out = []
    a = frames.start
    for i in range(0, len(frames), chunk):
        todo = [j for j in range(i, min(i + chunk, len(frames))) if not done[j]]
        if not todo:
            continue
        first = frames[todo[0]]
        last = frames[todo[-1]]
        start = max(a, first - warmup)
        out.append(Chunk(start, first, last))
    return out
