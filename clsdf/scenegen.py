"""Scene generators: mesh placement and the benchmark scene family (N objects, unique or instanced).

``family(n, unique)`` is the talk's test scene grown to ``n`` mesh objects: the analytic hall of
``scenes/room.toml`` with dragons, teapots and humans on a grid on its floor. Instanced objects share one field
per mesh; unique objects each get their own field (the same meshes baked at distinct resolutions, so memory and
sampling behave as with distinct assets).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from .scene import Scene
from .transform import rotation_matrix

ASSETS = Path(__file__).resolve().parent.parent / "scenes" / "assets"
ROOM = ASSETS.parent / "room.toml"

# mesh file, rotation that makes it Y-up and faces the camera, height in scene units, material
MESHES = {
    "dragon": ("dragon.ply", (0.0, 0.0, 0.0), 4.5, "marble"),
    "teapot": ("teapot.ply", (-90.0, 0.0, 0.0), 1.6, "gold"),
    "man": ("man.ply", (-90.0, 0.0, 0.0), 3.6, "teal"),
    "mannequin": ("mannequin.ply", (-90.0, 0.0, 0.0), 3.4, "red"),
}


def mesh_bounds(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.load(str(path), process=False)
    if isinstance(m, trimesh.Scene):
        m = m.to_geometry()
    return np.asarray(m.bounds[0], np.float64), np.asarray(m.bounds[1], np.float64)


def place_mesh(lo, hi, rotation_deg, scale: float, base) -> np.ndarray:
    """Position that puts the bounding-box bottom centre of the rotated, scaled mesh at ``base``."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    w = corners @ (rotation_matrix(rotation_deg) * scale).T
    wlo, whi = w.min(0), w.max(0)
    bottom = np.array([(wlo[0] + whi[0]) / 2, wlo[1], (wlo[2] + whi[2]) / 2])
    return np.asarray(base, np.float64) - bottom


def mesh_object(kind: str, base, yaw: float = 0.0, resolution: int = 64, name: str | None = None) -> dict:
    """A scene-file object dict for one of :data:`MESHES`, standing on ``base``, turned by ``yaw`` degrees."""
    fname, rot, height, material = MESHES[kind]
    lo, hi = mesh_bounds(ASSETS / fname)
    up = rotation_matrix(rot) @ np.eye(3)
    extent_y = np.abs(up @ (hi - lo))[1]
    scale = height / extent_y
    rotation = (rot[0], rot[1] + yaw, rot[2])
    pos = place_mesh(lo, hi, rotation, scale, base)
    return {
        "name": name or kind,
        "mesh": str(ASSETS / fname),
        "field": {"resolution": int(resolution)},
        "position": [float(v) for v in pos],
        "rotation": list(rotation),
        "scale": float(scale),
        "material": material,
    }


def family(n: int, unique: bool = False, width: int = 640, height: int = 360, analytic: bool = True) -> Scene:
    """The room with ``n`` mesh objects on a grid (kinds cycling dragon, teapot, man, mannequin)."""
    with open(ROOM, "rb") as f:
        data = tomllib.load(f)
    data["camera"]["resolution"] = [width, height]
    # Keep the hall, floor and pillars; the room's small analytic props make way for the meshes.
    data["objects"] = (
        [o for o in data["objects"] if o["name"] in ("hall", "floor", "pillars")] if analytic else []
    )
    kinds = list(MESHES)
    cols = max(1, math.ceil(math.sqrt(n * 1.5)))
    rows = max(1, math.ceil(n / cols))
    for i in range(n):
        r, c = divmod(i, cols)
        x = -16.0 + 32.0 * (c + 0.5) / cols
        z = -22.0 + 40.0 * (r + 0.5) / rows
        res = 48 + (i // len(kinds)) if unique else 48
        data["objects"].append(
            mesh_object(
                kinds[i % len(kinds)],
                (x, 0.0, z),
                yaw=(37.0 * i) % 360,
                resolution=res,
                name=f"{kinds[i % len(kinds)]}{i}",
            )
        )
    return Scene.from_dict(data, path=ROOM)
