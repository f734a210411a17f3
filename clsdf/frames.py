"""Frames of a sequence: ``--frames`` ranges, output names, placing the animation at a frame, progress bars.

The pieces that the local sequence (clsdf/sequence.py), its distributed form (clsdf/dist/sequence.py), the
distributed bake and sweep, and the viewer share; they import only clsdf.errors and clsdf.animation, so none
of those modules has to import another's command module.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from .errors import UserError

_HASHES = re.compile(r"#+")


def parse_frames(text: str) -> range:
    """``"A:B"`` (inclusive, A <= B) or ``"A"`` as a range of frame numbers."""
    m = re.fullmatch(r"\s*(-?\d+)\s*(?::\s*(-?\d+)\s*)?", text or "")
    if m is None:
        raise UserError(f"--frames {text!r}: expected FIRST:LAST (inclusive integers), e.g. --frames 1:48")
    a = int(m.group(1))
    b = int(m.group(2)) if m.group(2) is not None else a
    if b < a:
        raise UserError(f"--frames {text}: last frame {b} is before the first {a}; expected FIRST <= LAST")
    if b - a >= 1_000_000:
        raise UserError(f"--frames {text}: {b - a + 1} frames; expected at most 1000000")
    return range(a, b + 1)


def frame_path(pattern: str | Path, frame: int) -> Path:
    """The output of ``frame``: the last run of ``#`` in the file name replaced by the zero-padded number."""
    p = Path(pattern)
    runs = list(_HASHES.finditer(p.name))
    if not runs:
        raise UserError(f"{p}: a sequence needs '#' in the file name for the frame number, e.g. out_####.png")
    r = runs[-1]
    num = f"{frame:0{len(r.group())}d}" if frame >= 0 else f"-{-frame:0{len(r.group())}d}"
    return p.with_name(p.name[: r.start()] + num + p.name[r.end() :])


def progress_bar(total: int, desc: str, unit: str, stream=None):
    """A tqdm bar on ``stream`` (stderr when None: shown only on a terminal); ``stream=False``: none."""
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr if stream in (None, False) else stream,
        disable=True if stream is False else (None if stream is None else False),
        dynamic_ncols=True,
        leave=True,
    )


def place(renderer, scene, frame: float) -> None:
    """Move ``renderer``'s animated objects and camera to where ``scene``'s keys put them at ``frame``."""
    from .animation import camera_at, object_at

    for i, o in enumerate(scene.objects):
        if o.animation:
            m = object_at(o, frame)
            renderer.set_transform(i, m.position, m.rotation, m.scale)
    if scene.camera.animation:
        c = camera_at(scene.camera, frame)
        renderer.set_camera(c.position, c.target, c.up, c.fov)
