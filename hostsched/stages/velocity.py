"""The ``velocity`` stage: per-pixel screen-space motion since the previous frame (kernels/velocity.cl).

The host keeps each object's ``world_from_object`` of the previous frame (:class:`MotionState`) and folds it,
with both camera positions, into one 3x4 map per object from this frame's camera-relative world space to the
previous frame's (:func:`motion_table`), composed in float64 so that large world coordinates cancel before
rounding to float32.

Velocity is current position minus previous position in pixels (x right, y down), of the unjittered
projection: a static scene has zero velocity whatever the jitter. ``VEL_INVALID`` (1e9) marks points that were
behind the previous camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyopencl as cl

from hostsched.camera import CameraFrame
from hostsched.features import FeatureSet
from hostsched.stages.common import KernelStage, size_args, view_args

READS = ("depth", "id")
WRITES = ("velocity",)
VEL_INVALID = 1.0e9


def world_from_object(rotation: np.ndarray, position, scale: float) -> np.ndarray:
    """(4, 4) float64 ``world = R (scale * local) + position``; ``rotation`` (3, 3) world_from_local."""
    m = np.eye(4)
    m[:3, :3] = np.asarray(rotation, np.float64) * float(scale)
    m[:3, 3] = np.asarray(position, np.float64)
    return m


def motion_table(cur: np.ndarray, prev: np.ndarray, cam_pos, prev_cam_pos) -> np.ndarray:
    """Per-object maps from this frame's camera-relative world to the previous frame's.

    Parameters
    ----------
    cur, prev : (n, 4, 4) float64 world_from_object of this frame and of the previous one
    cam_pos, prev_cam_pos : (3,) float64 world positions of the two cameras

    Returns
    -------
    (max(n, 1), 3, 4) float32 rows of ``T(-prev_cam) prev inv(cur) T(cam)``
    """
    cur = np.asarray(cur, np.float64).reshape(-1, 4, 4)
    prev = np.asarray(prev, np.float64).reshape(-1, 4, 4)
    t_cam = np.eye(4)
    t_cam[:3, 3] = np.asarray(cam_pos, np.float64)
    t_prev = np.eye(4)
    t_prev[:3, 3] = -np.asarray(prev_cam_pos, np.float64)
    out = np.zeros((max(1, len(cur)), 3, 4), np.float32)
    if len(cur):  # stacked: the same products per object as a loop, 0.8 s less a frame at 20,000 objects
        out[: len(cur)] = (t_prev @ prev @ np.linalg.inv(cur) @ t_cam)[:, :3]
    return out


@dataclass
class MotionState:
    """What the host remembers of the previous frame: its camera and every object's world_from_object.

    ``begin`` returns the previous frame's state (this frame's own on the first frame or after ``cut``, so the
    velocity is then zero); ``end`` makes this frame the previous one.
    """

    prev_cam: CameraFrame | None = None
    prev_transforms: np.ndarray | None = None
    _cur: tuple | None = None

    def begin(self, cam: CameraFrame, transforms: np.ndarray) -> tuple[CameraFrame, np.ndarray]:
        transforms = np.asarray(transforms, np.float64).reshape(-1, 4, 4)
        self._cur = (cam, transforms.copy())
        fresh = (
            self.prev_cam is None
            or self.prev_transforms is None
            or self.prev_transforms.shape != transforms.shape
            or (self.prev_cam.width, self.prev_cam.height) != (cam.width, cam.height)
        )
        if fresh:
            return cam, transforms
        return self.prev_cam, self.prev_transforms

    def end(self) -> None:
        if self._cur is not None:
            self.prev_cam, self.prev_transforms = self._cur
            self._cur = None

    def cut(self) -> None:
        """Forget the previous frame (a camera cut): the next frame has zero velocity."""
        self.prev_cam = self.prev_transforms = self._cur = None


class Velocity(KernelStage):
    name = "velocity"

    def __init__(self, context: cl.Context, features: FeatureSet):
        # One pixel per work-item everywhere: no loop for packets to help.
        super().__init__(context, features, pw=1, clsdf_builtins=0)

    def upload(self, table: np.ndarray) -> cl.Buffer:
        """A device copy of a :func:`motion_table` (kept alive by the caller until its frame completes)."""
        mf = cl.mem_flags
        return cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(table))

    def enqueue(
        self,
        prof,
        queue: cl.CommandQueue,
        cam: CameraFrame,
        prev: CameraFrame,
        gb: dict,
        motion: cl.Buffer,
        n_motion: int,
        out: cl.Buffer,
        wait_for=None,
    ) -> cl.Event:
        """``gb``: depth (H, W) float32, id (H, W) obj_id_t; ``out``: (H, W, 2) float32."""
        if (prev.width, prev.height) != (cam.width, cam.height):
            raise ValueError(
                f"velocity: previous frame {prev.width}x{prev.height}, this one "
                f"{cam.width}x{cam.height}; a resize is a cut (MotionState.cut)"
            )
        args = (
            *size_args(cam.width, cam.height),
            *view_args(cam),
            prev.right,
            prev.up,
            prev.fwd,
            gb["depth"],
            gb["id"],
            motion,
            np.int32(n_motion),
            out,
        )
        return self.launch(prof, queue, args, cam.width, cam.height, wait_for=wait_for)


class Temporal:
    """The motion chain as frame-graph passes: ``velocity``, then ``taa`` and ``motion_blur`` when enabled.

    The resolve runs before the blur, so that the history holds unblurred frames. ``frame_state`` is the
    renderer's callable returning ``(camera, profiler)`` of the frame being enqueued; call :meth:`begin` with
    this frame's camera and every object's world_from_object before the plan executes, :meth:`end` after.

    Parameters
    ----------
    taa : TaaParams or None (off)
    blur : MotionBlurParams or None (off)
    """

    def __init__(self, context: cl.Context, features: FeatureSet, taa=None, blur=None, frame_state=None):
        from hostsched.stages.motion_blur import MotionBlur
        from hostsched.stages.taa import Taa

        self.context, self.features, self.frame_state = context, features, frame_state
        self.taa = Taa(context, features, taa) if taa is not None else None
        self.blur = MotionBlur(context, features, blur) if blur is not None else None
        self._velocity: Velocity | None = None
        self.state = MotionState()
        self.frame = 0  # frames since the last cut: the jitter sequence's position
        self._prev_cam: CameraFrame | None = None
        self._table: cl.Buffer | None = None
        self._n = 0

    @property
    def active(self) -> bool:
        """Whether a post-process rewrites the shaded colour (then shade writes ``lit``, not ``color``)."""
        return self.taa is not None or self.blur is not None

    @property
    def velocity(self) -> Velocity:
        if self._velocity is None:  # built on first use: a frame without motion needs no program
            self._velocity = Velocity(self.context, self.features)
        return self._velocity

    def jitter(self) -> tuple[float, float]:
        """This frame's sub-pixel jitter in pixels: Halton (2, 3) with TAA, none without."""
        if self.taa is None:
            return 0.0, 0.0
        from hostsched.stages.taa import jitter

        return jitter(self.frame, self.taa.params.samples)

    def begin(self, cam: CameraFrame, transforms: np.ndarray) -> None:
        """transforms: (n, 4, 4) float64 world_from_object of this frame."""
        prev_cam, prev_t = self.state.begin(cam, transforms)
        self._prev_cam = prev_cam
        self._n = len(transforms)
        table = motion_table(transforms, prev_t, cam.position, prev_cam.position)
        mf = cl.mem_flags  # not Velocity.upload: a frame that does not ask for velocity builds no program
        self._table = cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=table)

    def end(self) -> None:
        self.state.end()
        self.frame += 1

    def cut(self, pool) -> None:
        """A camera cut: forget the previous frame and empty the TAA history held by ``pool``."""
        from hostsched.graph import GraphError
        from hostsched.stages.taa import HISTORY

        self.state.cut()
        self.frame = 0
        try:
            pool.reset_persistent([HISTORY])
        except GraphError:
            pass  # no history yet

    def add_passes(self, g, width: int, height: int, color_in: str) -> None:
        """Declare ``velocity`` and its pass, and the post-processes from ``color_in`` to ``color``."""
        g.resource("velocity", "float32", (height, width, 2))
        g.add_pass("velocity", reads=("depth", "id"), writes=("velocity",), run=self._run_velocity)
        prof = _LazyProfiler(self.frame_state)
        cur = color_in
        if self.taa is not None:
            out = "color" if self.blur is None else "taa_out"
            if out != "color":
                g.resource(out, "float32", (height, width, 4))
            self.taa.add_passes(g, width, height, cur, out, prof)
            cur = out
        if self.blur is not None:
            self.blur.add_passes(g, width, height, cur, "color", prof)

    def _run_velocity(self, ctx) -> cl.Event:
        cam, prof = self.frame_state()
        if self._table is None:
            raise RuntimeError("Temporal.begin was not called before the frame")
        return self.velocity.enqueue(
            prof,
            ctx.queue,
            cam,
            self._prev_cam,
            {"depth": ctx.buffer("depth"), "id": ctx.buffer("id")},
            self._table,
            self._n,
            ctx.buffer("velocity"),
            wait_for=ctx.wait_for,
        )


class _LazyProfiler:
    """The frame's profiler, looked up when a pass runs (the renderer may replace it between frames)."""

    def __init__(self, frame_state):
        self._get = frame_state

    def __getattr__(self, name):
        return getattr(self._get()[1], name)
