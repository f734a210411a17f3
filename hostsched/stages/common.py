"""Small pieces shared by the stage modules."""

from __future__ import annotations

import numpy as np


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


def tile_of(pw: int) -> tuple[int, int]:
    """Pixels per work-item for a packet width (platform.h TILE_W x TILE_H)."""
    return {1: (1, 1), 4: (2, 2), 8: (4, 2), 16: (4, 4)}[pw]


def f4(v) -> np.ndarray:
    a = np.zeros(4, np.float32)
    v = np.asarray(v, np.float32).ravel()
    a[: v.size] = v[:4]
    return a
