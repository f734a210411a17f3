"""Moving scenes: new placements of objects and of the camera, checked like the scene file's own values.

:func:`moved_object` and :func:`moved_camera` back ``Renderer.set_transform`` and ``Renderer.set_camera``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .errors import UserError
from .scene import Camera, Object


def _vec3(value, what: str) -> tuple[float, float, float]:
    a = np.asarray(value, np.float64).ravel()
    if a.size != 3 or not np.all(np.isfinite(a)):
        raise UserError(f"{what} = {value!r}; expected three finite numbers")
    return float(a[0]), float(a[1]), float(a[2])


def moved_object(obj: Object, position=None, rotation=None, scale: float | None = None) -> Object:
    """``obj`` with a new position, rotation (degrees, X then Y then Z) and uniform scale; None keeps one."""
    where = f"object '{obj.name}'"
    changes: dict = {}
    if position is not None:
        changes["position"] = _vec3(position, f"{where}: position")
    if rotation is not None:
        changes["rotation"] = _vec3(rotation, f"{where}: rotation")
    if scale is not None:
        s = float(scale)
        if not (math.isfinite(s) and s > 0.0):
            raise UserError(f"{where}: scale = {scale!r}; expected a finite number above 0")
        changes["scale"] = s
    return replace(obj, **changes)


def moved_camera(cam: Camera, position=None, target=None, up=None, fov: float | None = None) -> Camera:
    """``cam`` with new parts (None keeps one); the same checks as the scene file's ``[camera]``."""
    pos = _vec3(position, "camera: position") if position is not None else cam.position
    tgt = _vec3(target, "camera: target") if target is not None else cam.target
    upv = _vec3(up, "camera: up") if up is not None else cam.up
    f = cam.fov if fov is None else float(fov)
    if not (math.isfinite(f) and 0.0 < f < 180.0):
        raise UserError(f"camera: fov = {fov!r}; expected degrees between 0 and 180 (exclusive)")
    d = np.subtract(tgt, pos)
    if not np.linalg.norm(d) > 0:
        raise UserError("camera: position equals target; expected a camera that looks somewhere")
    if not np.linalg.norm(np.cross(d / np.linalg.norm(d), upv)) > 1e-9:
        raise UserError("camera: looks along its up vector; expected an up vector off the view direction")
    return replace(cam, position=pos, target=tgt, up=upv, fov=f)
