"""Shared by the viewer's tests: a small scene file and JPEG decoding through OpenImageIO."""

from __future__ import annotations

from pathlib import Path

import numpy as np

# A sphere "ball" over a plane "ground", lit; at 96x54 the ball fills the centre and the ground the bottom rows.
SCENE = """\
[camera]
position = [0.0, 1.5, 6.0]
target = [0.0, 0.8, 0.0]
up = [0.0, 1.0, 0.0]
fov = 45.0
resolution = [96, 54]

[[lights]]
position = [3.0, 6.0, 4.0]
color = [1.0, 1.0, 1.0]
intensity = 1.5

[materials.white]
color = [0.85, 0.85, 0.85]

[materials.red]
color = [0.8, 0.2, 0.15]

[[objects]]
name = "ground"
material = "white"
position = [0.0, 0.0, 0.0]
shape = { plane = { normal = [0.0, 1.0, 0.0], offset = 0.0 } }

[[objects]]
name = "ball"
material = "red"
position = [0.0, 1.0, 0.0]
shape = { sphere = { radius = 1.0 } }
"""


def write_scene(directory: Path, text: str = SCENE) -> Path:
    p = directory / "scene.toml"
    tmp = directory / "scene.toml.tmp"
    tmp.write_text(text)
    tmp.replace(p)  # one change for the watcher, never a half-written file
    return p


def decode_jpeg(data: bytes, directory: Path) -> np.ndarray:
    """(H, W, 3) uint8 from JPEG bytes, read by OpenImageIO."""
    import OpenImageIO as oiio

    p = directory / "frame.jpg"
    p.write_bytes(data)
    buf = oiio.ImageBuf(str(p))
    px = buf.get_pixels(oiio.UINT8)
    assert px is not None and px.size, buf.geterror()
    return np.asarray(px)[..., :3]
