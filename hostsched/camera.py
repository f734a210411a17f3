"""Camera frames in float64 on the host, handed to kernels as float32 vectors.

Kernels work in *camera-relative* world space (the camera at the origin), so the precision of positions near
the camera does not depend on how far the scene sits from the world origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraFrame:
    """What the kernels need of a camera for one frame.

    right, up, fwd : (4,) float32; right and up pre-scaled by tan(fov/2) (right also by the aspect ratio)
    footprint : radians one pixel subtends at the image centre (per unit of t)
    """

    width: int
    height: int
    position: np.ndarray  # (3,) float64, world
    right: np.ndarray
    up: np.ndarray
    fwd: np.ndarray
    footprint: float
    jitter: tuple[float, float] = (0.0, 0.0)

    def rays(self) -> np.ndarray:
        """Unit primary-ray directions, (height, width, 3) float64: the numpy twin of the kernels' rays."""
        xs = (np.arange(self.width) + 0.5 + self.jitter[0]) * (2.0 / self.width) - 1.0
        ys = 1.0 - (np.arange(self.height) + 0.5 + self.jitter[1]) * (2.0 / self.height)
        r, u, f = (np.asarray(v[:3], np.float64) for v in (self.right, self.up, self.fwd))
        d = f[None, None, :] + xs[None, :, None] * r[None, None, :] + ys[:, None, None] * u[None, None, :]
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def camera_frame(
    position, target, up, fov_deg: float, width: int, height: int, jitter: tuple[float, float] = (0.0, 0.0)
) -> CameraFrame:
    """Orthonormal camera basis (Y up, right-handed, looking along ``target - position``)."""
    pos = np.asarray(position, np.float64)
    f = np.asarray(target, np.float64) - pos
    n = np.linalg.norm(f)
    if not n > 0:
        raise ValueError("camera position equals target")
    f /= n
    r = np.cross(f, np.asarray(up, np.float64))
    rn = np.linalg.norm(r)
    if not rn > 1e-9:
        raise ValueError("camera looks along its up vector")
    r /= rn
    u = np.cross(r, f)
    th = math.tan(math.radians(fov_deg) * 0.5)
    aspect = width / height

    def f4(v):
        return np.array([v[0], v[1], v[2], 0.0], np.float32)

    return CameraFrame(
        width,
        height,
        pos,
        f4(r * th * aspect),
        f4(u * th),
        f4(f),
        2.0 * th / height,
        (float(jitter[0]), float(jitter[1])),
    )
