"""The viewer's WebSocket protocol: every message from a page is checked here before it reaches a renderer.

Page to server, one JSON object per text message (at most :data:`MAX_MESSAGE` bytes):

=========== ============================================================= ==========================================
type        fields                                                        effect
=========== ============================================================= ==========================================
``camera``  position, target, up: 3 finite numbers; fov: degrees in        move the camera (no rebuild)
            (0, 179]; stamp: the page's clock in ms; moving: bool
``aov``     name: one of :data:`clsdf.render.AOVS`                        show that AOV
``set``     key: a :data:`clsdf.settings.SPEC` key; value                 change one setting (checked against SPEC)
``preset``  name: a preset name or null                                   start from that preset
``reset``   -                                                             the scene file's camera
``frame``   -                                                             a camera that frames the whole scene
``pick``    x, y: the pixel's position in [0, 1) of the image             name, material, depth, normal, steps
``ack``     seq: the frame number shown                                   lets the next frame go (backpressure)
``measure`` -                                                             errors against the reference, FLIP map
``play``    playing: bool                                                 animated scenes: play or pause
``scrub``   frame: a number in the scene's timeline                       animated scenes: show that frame
=========== ============================================================= ==========================================

Server to page: text messages ``hello`` (the scene, the settings' specification, the AOVs), ``camera``,
``settings``, ``pick``, ``measure``, ``scene`` and ``error`` (one line, shown in the page), and binary frames:
a 4-byte big-endian header length, a JSON header (``kind``, ``seq``, ``stamp``, ``timings``, ...) and a JPEG.
"""

from __future__ import annotations

import json
import math
import struct
from typing import Any

from clsdf.render import AOVS
from clsdf.settings import PRESETS, SPEC

MAX_MESSAGE = 16 * 1024  # bytes; the largest real message (a camera move) is ~200
TYPES = ("camera", "aov", "set", "preset", "reset", "frame", "pick", "ack", "measure", "play", "scrub")


class ProtocolError(ValueError):
    """A message that the viewer refuses; its text is the one line shown in the page."""


def _vec3(msg: dict, name: str) -> tuple[float, float, float]:
    v = msg.get(name)
    if not isinstance(v, list) or len(v) != 3:
        raise ProtocolError(f"camera: {name} must be 3 numbers")
    return tuple(_number(msg["type"], name, x, -1e12, 1e12) for x in v)


def _number(where: str, name: str, x: Any, lo: float, hi: float) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
        raise ProtocolError(f"{where}: {name} must be a finite number")
    if not lo <= x <= hi:
        raise ProtocolError(f"{where}: {name} = {x!r} is out of range; expected {lo:g} to {hi:g}")
    return float(x)


def _bool(where: str, msg: dict, name: str) -> bool:
    v = msg.get(name, False)
    if not isinstance(v, bool):
        raise ProtocolError(f"{where}: {name} must be true or false")
    return v


def parse(data: str | bytes) -> dict:
    """A checked message from a page: a dict with ``type`` and that type's fields, coerced.

    Raises
    ------
    ProtocolError
        for anything that is not one well-formed message of :data:`TYPES` (its text names the problem and the
        valid choices). A setting's value is checked against SPEC later, by ``Settings.replace``.
    """
    if isinstance(data, bytes | bytearray):
        raise ProtocolError("binary messages are not accepted; send JSON text")
    if len(data) > MAX_MESSAGE:
        raise ProtocolError(f"message of {len(data)} bytes; at most {MAX_MESSAGE} are accepted")
    try:
        msg = json.loads(data)
    except (ValueError, RecursionError):
        raise ProtocolError("message is not valid JSON") from None
    if not isinstance(msg, dict):
        raise ProtocolError("message must be a JSON object with a 'type'")
    t = msg.get("type")
    if t not in TYPES:
        raise ProtocolError(f"unknown message type {str(t)[:40]!r}; expected one of: {', '.join(TYPES)}")
    out: dict[str, Any] = {"type": t}
    if t == "camera":
        out["position"], out["target"], out["up"] = (_vec3(msg, n) for n in ("position", "target", "up"))
        out["fov"] = _number(t, "fov", msg.get("fov"), 1e-3, 179.0)
        out["stamp"] = _number(t, "stamp", msg.get("stamp", 0.0), -1e15, 1e15)
        out["moving"] = _bool(t, msg, "moving")
        d = [a - b for a, b in zip(out["position"], out["target"], strict=True)]
        if math.hypot(*d) < 1e-9:
            raise ProtocolError("camera: position and target are the same point")
        if math.hypot(*out["up"]) < 1e-9:
            raise ProtocolError("camera: up is the zero vector")
    elif t == "aov":
        if msg.get("name") not in AOVS:
            raise ProtocolError(
                f"aov: unknown AOV {str(msg.get('name'))[:40]!r}; expected one of: {', '.join(AOVS)}"
            )
        out["name"] = msg["name"]
    elif t == "set":
        key = msg.get("key")
        if not isinstance(key, str) or key not in SPEC:
            raise ProtocolError(
                f"set: unknown setting {str(key)[:60]!r}; expected one of the keys of clsdf.settings.SPEC"
            )
        if not isinstance(msg.get("value"), str | int | float) or isinstance(msg.get("value"), bool):
            raise ProtocolError(f"set: {key} needs a number or a name as its value")
        out["key"], out["value"] = key, msg["value"]
    elif t == "preset":
        name = msg.get("name")
        if name is not None and name not in PRESETS:
            raise ProtocolError(
                f"preset: unknown preset {str(name)[:40]!r}; expected one of: {', '.join(PRESETS)}"
            )
        out["name"] = name
    elif t == "pick":
        out["x"] = _number(t, "x", msg.get("x"), 0.0, 1.0)
        out["y"] = _number(t, "y", msg.get("y"), 0.0, 1.0)
    elif t == "ack":
        seq = msg.get("seq")
        if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < 2**53:
            raise ProtocolError("ack: seq must be a frame number")
        out["seq"] = seq
    elif t == "play":
        out["playing"] = _bool(t, msg, "playing")
    elif t == "scrub":
        out["frame"] = _number(t, "frame", msg.get("frame"), -1e6, 1e6)
    return out


def spec_table() -> list[dict]:
    """Every setting of :data:`clsdf.settings.SPEC`, for the page to build its controls from: key, kind
    (``choice``, ``int``, ``float``), choices, range, default and meaning."""
    rows = []
    for key, k in SPEC.items():
        row: dict[str, Any] = {"key": key, "default": k.default, "doc": k.doc, "lossy": k.lossy}
        if isinstance(k.kind, tuple):
            row.update(kind="choice", choices=list(k.kind))
        elif k.allowed is not None:
            row.update(kind="choice", choices=list(k.allowed))
        else:
            row.update(kind="int" if k.kind is int else "float", lo=k.lo, hi=k.hi)
        rows.append(row)
    return rows


def pack_frame(header: dict, payload: bytes) -> bytes:
    """A binary frame message: 4-byte big-endian header length, the JSON header, the image bytes."""
    h = json.dumps(header, separators=(",", ":")).encode()
    return struct.pack(">I", len(h)) + h + payload


def unpack_frame(data: bytes) -> tuple[dict, bytes]:
    """The inverse of :func:`pack_frame` (for tests and benchmarks)."""
    (n,) = struct.unpack(">I", data[:4])
    return json.loads(data[4 : 4 + n]), data[4 + n :]
