"""What the stage modules share: the build-once, launch-many pattern (:class:`KernelStage`), launch sizes and
the argument forms every kernel takes (the image size, the camera's basis and jitter).

Each stage (kernels/<name>.cl with hostsched/stages/<name>.py) builds its program once per device and feature
set through the process-wide cache, keeps its ``cl.Kernel`` objects (a ``program.name`` lookup would make a new
kernel each time), and enqueues with :meth:`KernelStage.launch`, which names the launch for the profiler.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyopencl as cl

from hostsched.features import FeatureSet
from hostsched.program import CACHE, build


def pad(n: int, local: int) -> int:
    """``n`` rounded up to a multiple of ``local`` (PoCL and OpenCL 1.2 need uniform work-groups)."""
    return (n + local - 1) // local * local


def grid2d(width: int, height: int, tile: tuple[int, int], local: tuple[int, int]) -> tuple[int, int]:
    """Padded global size for one work-item per ``tile`` of pixels."""
    gx = (width + tile[0] - 1) // tile[0]
    gy = (height + tile[1] - 1) // tile[1]
    return pad(gx, local[0]), pad(gy, local[1])


_local: dict[tuple[int, int], tuple[int, int]] = {}


def local_for(context, pw: int) -> tuple[int, int]:
    """The 2-D work-group shape for a stage built with ``pw`` rays per work-item on ``context``'s device.

    From the device profile (:func:`hostsched.device.decide`): 4x4 packets, 8x8 single rays, each clamped to
    the device's ``max_work_group_size``.
    """
    from hostsched.device import profile_of

    dev = context.devices[0]
    key = (dev.int_ptr, pw)
    if key not in _local:
        _local[key] = profile_of(dev, 1 if pw == 1 else None).local(pw)
    return _local[key]


def override_local(context, pw: int, shape: tuple[int, int] | None) -> tuple[int, int]:
    """Set the work-group shape that stages built from now on for ``context``'s device at ``pw`` use (None: the
    device profile's again), clamped to the device's ``max_work_group_size``; returns the shape in force.
    For benchmarks that compare shapes (perf/local_sizes.py); stages already built keep theirs."""
    dev = context.devices[0]
    key = (dev.int_ptr, pw)
    _local.pop(key, None)
    if shape is None:
        return local_for(context, pw)
    from hostsched.device import fit_work_group

    _local[key] = fit_work_group((max(1, int(shape[0])), max(1, int(shape[1]))), dev.max_work_group_size)
    return _local[key]


def tile_of(pw: int) -> tuple[int, int]:
    """Pixels per work-item for a packet width (platform.h TILE_W x TILE_H)."""
    return {1: (1, 1), 4: (2, 2), 8: (4, 2), 16: (4, 4)}[pw]


def f4(v) -> np.ndarray:
    a = np.zeros(4, np.float32)
    v = np.asarray(v, np.float32).ravel()
    a[: v.size] = v[:4]
    return a


def view_args(cam) -> tuple:
    """The camera as the kernels take it, after the image size: ``right, up, fwd`` (float4, camera-relative
    basis scaled to the image plane) and the sub-pixel jitter ``(jx, jy, 0, 0)`` in pixels."""
    return (cam.right, cam.up, cam.fwd, f4([cam.jitter[0], cam.jitter[1], 0.0, 0.0]))


def size_args(width: int, height: int) -> tuple[np.int32, np.int32]:
    """The image size, the first two arguments of every per-pixel kernel."""
    return np.int32(width), np.int32(height)


class KernelStage:
    """A stage's program, built once, its kernels and its 2-D launches.

    Parameters
    ----------
    context : the device's context
    features : the scene's feature set (its ``options()`` are the build's defines); ``changes`` adjusts it for
        this stage, e.g. ``pw=1`` for stages that are one pixel per work-item everywhere
    source : kernels/<source>.cl (default: the stage's ``name``)
    kernels : the kernel names to keep (default: the stage's ``name``); the first is ``self.kernel``
    generated : the generated headers (scene.h, ...) the source includes, if any
    options : build options beyond the features' own
    local : the work-group shape (default: the device profile's for the packet width, :func:`local_for`)
    """

    name = ""

    def __init__(
        self,
        context: cl.Context,
        features: FeatureSet,
        *,
        source: str | None = None,
        kernels: Sequence[str] | None = None,
        generated: dict[str, str] | None = None,
        options: Sequence[str] = (),
        local: tuple[int, int] | None = None,
        **changes,
    ):
        self.context = context
        self.features = features.with_(**changes) if changes else features
        self.program = build(context, source or self.name, self.features.options() + list(options), generated)
        names = tuple(kernels) if kernels else (self.name,)
        self.kernels = {k: CACHE.kernel(self.program, k) for k in names}
        self.kernel = self.kernels[names[0]]
        self.tile = tile_of(self.features.pw)
        self.local = local if local is not None else local_for(context, self.features.pw)

    def launch(
        self,
        prof,
        queue: cl.CommandQueue,
        args: Sequence,
        width: int,
        height: int,
        *,
        kernel: cl.Kernel | None = None,
        tile: tuple[int, int] | None = None,
        local: tuple[int, int] | None = None,
        name: str | None = None,
        wait_for=None,
    ) -> cl.Event:
        """Set ``args`` and enqueue ``kernel`` (default ``self.kernel``) over ``width`` x ``height`` items of
        ``tile`` pixels (default the packet's) in work-groups of ``local`` (default the stage's); the profiler
        names it ``name`` (default the stage's) in this stage. Never blocks."""
        k = self.kernel if kernel is None else kernel
        k.set_args(*args)
        lc = self.local if local is None else local
        gsize = grid2d(width, height, self.tile if tile is None else tile, lc)
        return prof.kernel(queue, k, gsize, lc, name=name or self.name, stage=self.name, wait_for=wait_for)
