"""The ``taa`` stage: temporal anti-aliasing (kernels/taa.cl) and its Halton (2, 3) sub-pixel jitter.

Each frame is rendered with the projection shifted by a sub-pixel jitter (:func:`jitter`, in pixels, cycling
through ``samples`` points of the Halton (2, 3) sequence); the resolve reprojects last frame's history by the
velocity, limits it to the current 3x3 neighbourhood in YCoCg (clamp or variance clip) and blends.

Frame-graph resources (:meth:`Taa.add_passes`): ``taa_history`` (H, W, 4) float32 is *persistent*: the pool
keeps it across frames and zero-fills it on a resize; zeros mean "no history", so a reset (a camera cut:
``BufferPool.reset_persistent(["taa_history"])``) restarts the accumulation. ``taa_next`` is this frame's new
history, copied into ``taa_history`` by the ``taa_store`` pass that runs after the resolve has read it.
"""

from __future__ import annotations

from dataclasses import dataclass

import pyopencl as cl

from hostsched.features import FeatureSet
from hostsched.graph import FrameGraph
from hostsched.stages.common import KernelStage, f4, size_args

MODES = ("clamp", "clip")
HISTORY = "taa_history"


def halton(index: int, base: int) -> float:
    """The radical inverse of ``index`` (>= 1) in ``base``: the Halton sequence's point in [0, 1)."""
    if index < 1:
        raise ValueError(f"halton index {index}; expected 1 or more")
    f, r = 1.0, 0.0
    while index > 0:
        f /= base
        r += f * (index % base)
        index //= base
    return r


def jitter(frame: int, samples: int = 16) -> tuple[float, float]:
    """Sub-pixel offset in pixels, in [-0.5, 0.5)^2, for frame ``frame`` (0-based) of a ``samples`` cycle."""
    k = frame % max(1, samples) + 1
    return halton(k, 2) - 0.5, halton(k, 3) - 0.5


@dataclass(frozen=True)
class TaaParams:
    """feedback: weight of the current frame once the history is full (0.1: about 19 frames' memory);
    mode: "clamp" (3x3 min/max box) or "clip" (variance clip, box mean +- gamma sigma);
    samples: length of the jitter cycle."""

    feedback: float = 0.1
    mode: str = "clip"
    gamma: float = 1.0
    samples: int = 16


class Taa(KernelStage):
    name = "taa"

    def __init__(self, context: cl.Context, features: FeatureSet, params: TaaParams = TaaParams()):
        if params.mode not in MODES:
            raise ValueError(f"taa mode {params.mode!r}; expected one of {', '.join(MODES)}")
        self.params = params
        super().__init__(context, features, pw=1, clsdf_builtins=0)

    def add_passes(self, g: FrameGraph, width: int, height: int, color_in: str, color_out: str, prof) -> None:
        """Declare ``taa_history`` (persistent), ``taa_next`` and the ``taa`` and ``taa_store`` passes.

        ``color_in`` (the shaded, jittered frame), ``velocity`` and ``depth`` must be declared by the caller;
        ``color_out`` (H, W, 4) float32 too.
        """
        g.resource(HISTORY, "float32", (height, width, 4), persistent=True)
        g.resource("taa_next", "float32", (height, width, 4))

        def run(ctx) -> cl.Event:
            b = {k: ctx.buffer(k) for k in (color_in, "velocity", "depth", HISTORY, color_out, "taa_next")}
            return self.enqueue(
                prof,
                ctx.queue,
                width,
                height,
                b[color_in],
                b["velocity"],
                b["depth"],
                b[HISTORY],
                b[color_out],
                b["taa_next"],
                wait_for=ctx.wait_for,
            )

        def store(ctx) -> cl.Event:
            # Profiler.copy passes is_blocking, which a buffer-to-buffer copy does not take.
            ev = cl.enqueue_copy(
                ctx.queue, ctx.buffer(HISTORY), ctx.buffer("taa_next"), wait_for=ctx.wait_for
            )
            prof.record("taa_store", "taa", ev)
            return ev

        # Added before taa_store, the resolve reads the previous frame's history (hostsched/graph.py).
        g.add_pass(
            "taa", reads=(color_in, "velocity", "depth", HISTORY), writes=(color_out, "taa_next"), run=run
        )
        g.add_pass("taa_store", reads=("taa_next",), writes=(HISTORY,), run=store)

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        width: int,
        height: int,
        color: cl.Buffer,
        vel: cl.Buffer,
        depth: cl.Buffer,
        hist: cl.Buffer,
        out: cl.Buffer,
        nxt: cl.Buffer,
        wait_for=None,
    ) -> cl.Event:
        """color, hist, out, nxt: (H, W, 4) float32; vel: (H, W, 2) float32; depth: (H, W) float32."""
        p = self.params
        args = (
            *size_args(width, height),
            f4([p.feedback, MODES.index(p.mode), p.gamma, 0.0]),
            color,
            vel,
            depth,
            hist,
            out,
            nxt,
        )
        return self.launch(prof, queue, args, width, height, wait_for=wait_for)
