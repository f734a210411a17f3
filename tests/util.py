"""Helpers for building small scenes in tests."""

from __future__ import annotations

from clsdf.scene import Scene


def scene(
    objects: list[dict],
    camera: dict | None = None,
    lights: list[dict] | None = None,
    materials: dict | None = None,
    settings: dict | None = None,
    sky: dict | None = None,
) -> Scene:
    """A scene from plain dicts, with a default camera, one grey material ``m`` and no lights."""
    cam = {
        "position": [0.0, 0.0, 5.0],
        "target": [0.0, 0.0, 0.0],
        "up": [0.0, 1.0, 0.0],
        "fov": 40.0,
        "resolution": [32, 24],
    }
    cam.update(camera or {})
    data = {"camera": cam, "materials": materials or {"m": {"color": [0.8, 0.8, 0.8]}}}
    objs = []
    for o in objects:
        o = dict(o)
        o.setdefault("material", next(iter(data["materials"])))
        objs.append(o)
    data["objects"] = objs
    if lights:
        data["lights"] = lights
    if settings:
        nested: dict = {}
        for k, v in settings.items():  # "trace.far" -> {"trace": {"far": ...}}, as TOML's dotted keys read
            head, _, tail = k.partition(".")
            nested.setdefault(head, {})[tail] = v
        data["settings"] = nested
    if sky:
        data["sky"] = sky
    return Scene.from_dict(data)
