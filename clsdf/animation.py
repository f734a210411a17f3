"""Animation: keyframed transforms of objects and the camera, a frame rate and a frame range.

In a scene file::

    [timeline]            fps = 24 (> 0); frames = [first, last] (integers, first <= last; default [0, 0]);
                          camera = [ KEY, ... ]
    [[objects]]           ... and animation = [ KEY, ... ]

The camera's keys live in ``[timeline]`` so that ``[camera]`` keeps describing the still camera (its keys are
unchanged).

    KEY (objects)         frame (required, a number); position; rotation (degrees, X then Y then Z);
                          scale (> 0); interpolation = "linear" | "smooth" (toward the next key)
    KEY (camera)          frame (required); position; target; up; fov; interpolation

Keys are in increasing frame order. Each part (position, rotation, ...) is its own track, made of the keys
that give it; a part no key gives keeps the object's (or camera's) static value. Before its first key a track
holds the first value, after its last key the last. Between two keys the interpolation of the earlier key
applies: ``linear``, or ``smooth`` (smoothstep: zero velocity at both keys). Rotations are interpolated as
unit quaternions along the shorter arc (slerp), then written back as X-Y-Z Euler angles; positions, targets,
up vectors and fields of view linearly; a uniform scale geometrically (so a doubling takes equal time at every
size).

:func:`moved_object` and :func:`moved_camera` back ``Renderer.set_transform`` and ``Renderer.set_camera``;
:func:`scene_at` is the scene at a frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import UserError
from .scene_check import Ctx, integer, keys, number, position, string, table, vec3
from .transform import rotation_matrix

if TYPE_CHECKING:
    from .scene import Camera, Object, Scene

INTERPOLATIONS = ("linear", "smooth")
MAX_KEYS = 100000
_OBJECT_KEY = ("frame", "interpolation", "position", "rotation", "scale")
_CAMERA_KEY = ("fov", "frame", "interpolation", "position", "target", "up")
_TIMELINE = ("camera", "fps", "frames")


@dataclass(frozen=True)
class Key:
    """One keyframe: its frame, the parts it sets (name -> value), the interpolation toward the next key."""

    frame: float
    values: tuple[tuple[str, Any], ...]
    interpolation: str = "linear"

    def get(self, name: str):
        return dict(self.values).get(name)


@dataclass(frozen=True)
class Timeline:
    fps: float = 24.0
    first: int = 0
    last: int = 0

    @property
    def frames(self) -> range:
        return range(self.first, self.last + 1)


# -- reading ---------------------------------------------------------------------------------------------
def parse_timeline(ctx: Ctx, v: Any, p: tuple) -> tuple[Timeline, tuple[Key, ...]]:
    """The ``[timeline]`` table and the camera's keys in it."""
    d = table(ctx, v, p, "a table with fps, frames = [first, last] and camera = [keys]")
    keys(ctx, d, p, _TIMELINE)
    fps = number(ctx, d.get("fps", 24.0), p + ("fps",), lo=0.0, hi=1000.0, lo_open=True)
    fr = d.get("frames", [0, 0])
    if not isinstance(fr, list | tuple) or len(fr) != 2:
        ctx.fail(p + ("frames",), "expected two frame numbers", "frames = [first, last]")
    first = integer(ctx, fr[0], p + ("frames", 0), -(10**6), 10**6)
    last = integer(ctx, fr[1], p + ("frames", 1), -(10**6), 10**6)
    if last < first:
        ctx.fail(p + ("frames",), f"last frame {last} is before the first {first}", "frames = [first, last]")
    cam = parse_keys(ctx, d["camera"], p + ("camera",), camera=True) if "camera" in d else ()
    return Timeline(fps, first, last), cam


def parse_keys(ctx: Ctx, v: Any, p: tuple, camera: bool) -> tuple[Key, ...]:
    """The ``animation`` array of an object (``camera=False``) or of the camera."""
    allowed = _CAMERA_KEY if camera else _OBJECT_KEY
    if not isinstance(v, list | tuple):
        ctx.fail(
            p, "animation is not an array of keys", "animation = [{ frame = 0, position = [x, y, z] }, ...]"
        )
    if len(v) > MAX_KEYS:
        ctx.fail(p, f"{len(v)} keys is too many", f"at most {MAX_KEYS}")
    out: list[Key] = []
    for i, kv in enumerate(v):
        kp = p + (i,)
        d = table(ctx, kv, kp, "a key { frame = F, ... }")
        keys(ctx, d, kp, allowed, required=("frame",))
        frame = number(ctx, d["frame"], kp + ("frame",), lo=-1e6, hi=1e6)
        if out and not frame > out[-1].frame:
            ctx.fail(
                kp + ("frame",),
                f"frame {frame:g} does not come after the previous key's {out[-1].frame:g}",
                "keys in increasing frame order",
            )
        vals: list[tuple[str, Any]] = []
        for name in allowed:
            if name in ("frame", "interpolation") or name not in d:
                continue
            if name == "scale":
                vals.append((name, number(ctx, d[name], kp + (name,), lo=0.0, lo_open=True)))
            elif name == "fov":
                vals.append(
                    (name, number(ctx, d[name], kp + (name,), lo=0.0, hi=180.0, lo_open=True, hi_open=True))
                )
            elif name in ("position", "target"):
                vals.append((name, position(ctx, d[name], kp + (name,))))
            else:
                vals.append((name, vec3(ctx, d[name], kp + (name,))))
        if len(vals) == 0:
            ctx.fail(
                kp, "the key sets nothing", f"one or more of: {', '.join(a for a in allowed if a != 'frame')}"
            )
        interp = string(ctx, d.get("interpolation", "linear"), kp + ("interpolation",), INTERPOLATIONS)
        out.append(Key(frame, tuple(vals), interp))
    return tuple(out)


# -- rotations -------------------------------------------------------------------------------------------
def euler_matrix(deg_xyz) -> np.ndarray:
    """(3, 3) float64 ``Rz @ Ry @ Rx``: the scene files' convention, clsdf.transform.rotation_matrix itself."""
    return rotation_matrix(deg_xyz)


def matrix_euler(r: np.ndarray) -> tuple[float, float, float]:
    """Degrees (x, y, z) with ``euler_matrix(x, y, z) == r``; y in [-90, 90] (x = 0 at the poles)."""
    sy = -float(np.clip(r[2, 0], -1.0, 1.0))
    y = math.asin(sy)
    if abs(sy) < 1.0 - 1e-12:
        x = math.atan2(r[2, 1], r[2, 2])
        z = math.atan2(r[1, 0], r[0, 0])
    else:  # gimbal lock: only x - z (or x + z) is defined; put it all in z
        x = 0.0
        z = math.atan2(-r[0, 1], r[1, 1])
    return math.degrees(x), math.degrees(y), math.degrees(z)


def matrix_quat(r: np.ndarray) -> np.ndarray:
    """(4,) float64 unit quaternion (w, x, y, z) of a rotation matrix (Shepperd: largest pivot)."""
    t = np.trace(r)
    cands = [t, r[0, 0], r[1, 1], r[2, 2]]
    i = int(np.argmax(cands))
    if i == 0:
        s = math.sqrt(1.0 + t) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif i == 1:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif i == 2:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q / np.linalg.norm(q)


def quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical interpolation of unit quaternions along the shorter arc."""
    d = float(np.dot(q0, q1))
    if d < 0.0:  # q and -q are one rotation: take the nearer
        q1, d = -q1, -d
    if d > 1.0 - 1e-9:
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(d)
    return (math.sin((1 - u) * th) * q0 + math.sin(u * th) * q1) / math.sin(th)


# -- evaluating ------------------------------------------------------------------------------------------
def _blend(name: str, a, b, u: float):
    if name == "rotation":
        q = slerp(matrix_quat(euler_matrix(a)), matrix_quat(euler_matrix(b)), u)
        return matrix_euler(quat_matrix(q))
    if name == "scale":
        return float(a) * (float(b) / float(a)) ** u
    if name == "fov":
        return float(a) + (float(b) - float(a)) * u
    return tuple(float(x) + (float(y) - float(x)) * u for x, y in zip(a, b, strict=True))


def sample(key_list: tuple[Key, ...], name: str, frame: float, default):
    """The value of part ``name`` at ``frame`` (``default`` when no key sets it)."""
    track = [k for k in key_list if k.get(name) is not None]
    if not track:
        return default
    if frame <= track[0].frame:
        return track[0].get(name)
    if frame >= track[-1].frame:
        return track[-1].get(name)
    for k0, k1 in zip(track, track[1:], strict=False):
        if k0.frame <= frame < k1.frame:
            u = (frame - k0.frame) / (k1.frame - k0.frame)
            if k0.interpolation == "smooth":
                u = u * u * (3.0 - 2.0 * u)
            return _blend(name, k0.get(name), k1.get(name), u)
    return track[-1].get(name)  # not reached: the keys are in increasing order


def object_at(obj: Object, frame: float) -> Object:
    """``obj`` placed as its keys say at ``frame`` (unchanged without keys)."""
    if not obj.animation:
        return obj
    k = obj.animation
    return replace(
        obj,
        position=sample(k, "position", frame, obj.position),
        rotation=sample(k, "rotation", frame, obj.rotation),
        scale=sample(k, "scale", frame, obj.scale),
    )


def camera_at(cam: Camera, frame: float) -> Camera:
    if not cam.animation:
        return cam
    k = cam.animation
    return moved_camera(
        cam,
        sample(k, "position", frame, cam.position),
        sample(k, "target", frame, cam.target),
        sample(k, "up", frame, cam.up),
        sample(k, "fov", frame, cam.fov),
    )


def scene_at(scene: Scene, frame: float) -> Scene:
    """The scene with every animated object and the camera placed for ``frame``."""
    return replace(
        scene,
        camera=camera_at(scene.camera, frame),
        objects=tuple(object_at(o, frame) for o in scene.objects),
    )


def is_animated(scene: Scene) -> bool:
    return bool(scene.camera.animation) or any(o.animation for o in scene.objects)


# -- moving things directly ------------------------------------------------------------------------------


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
