"""Helpers for building small scenes in tests."""

from __future__ import annotations

from clsdf.scene import Scene

# Settings for the tests that hold two paths to the same hits ("lossless": tile lists, the world field, a moved
# camera against a fresh renderer). Those claims are the march's: hit refinement (trace.refine, on by default)
# starts from the march's last two samples, so a march that takes other steps within the hit band can refine to
# a point farther away, measured up to 5.8 hit bands at 18 of 5,184 pixels (room 96x54, deferred against
# culled; 0.98 bands without refinement). Refinement itself is tested against exact depth in test_refine.py.
MARCH_ONLY = {"trace.refine": 0}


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
