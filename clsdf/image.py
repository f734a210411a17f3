"""Image output and input through OpenImageIO.

The format follows the extension: ``.png``, ``.jpg``/``.jpeg``, ``.tif``/``.tiff`` get 8-bit sRGB colour;
``.exr`` gets linear float colour plus the requested AOVs as extra channels (``depth``, ``normal.X/Y/Z``,
``id``, ``steps``, ...). Every file is written to a temporary name beside the target and renamed, so a failed
write leaves nothing behind.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import UserError, choices

LDR = {".png", ".jpg", ".jpeg", ".tif", ".tiff"}
HDR = {".exr"}
FORMATS = LDR | HDR


def linear_to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Linear float RGB to 8-bit sRGB (IEC 61966-2-1 transfer function), clamped to [0, 1]."""
    c = np.clip(np.nan_to_num(rgb, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def check_output_path(path: str | os.PathLike) -> Path:
    """Validate an output path before any rendering: known extension, existing writable directory."""
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in FORMATS:
        raise UserError(f"{p}: unknown image extension '{p.suffix}'; expected one of: {choices(FORMATS)}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"{p}: directory '{parent}' does not exist")
    if not os.access(parent, os.W_OK):
        raise UserError(f"{p}: directory '{parent}' is not writable")
    if p.is_dir():
        raise UserError(f"{p}: is a directory; expected an image file name")
    return p


def _aov_channels(name: str, a: np.ndarray) -> tuple[list[str], np.ndarray]:
    a = np.asarray(a)
    if a.ndim == 2:
        return [name], a[..., None].astype(np.float32)
    names = {3: ["X", "Y", "Z"], 4: ["R", "G", "B", "A"]}.get(a.shape[2], [str(i) for i in range(a.shape[2])])
    return [f"{name}.{c}" for c in names], a.astype(np.float32)


def write_image(
    path: str | os.PathLike,
    color: np.ndarray,
    aovs: dict[str, np.ndarray] | None = None,
    attributes: dict[str, float | str] | None = None,
) -> Path:
    """Write ``color`` ((H, W, 3|4) float32, linear) and, for EXR, ``aovs`` as extra channels and
    ``attributes`` as header metadata (e.g. ``clsdf:footprint``, which ``clsdf compare`` reads)."""
    import OpenImageIO as oiio

    p = check_output_path(path)
    ext = p.suffix.lower()
    h, w = color.shape[:2]
    if ext in LDR:
        pixels = linear_to_srgb8(color[..., :3])
        spec = oiio.ImageSpec(w, h, 3, "uint8")
        spec.attribute("oiio:ColorSpace", "sRGB")
    else:
        planes = [color[..., :4].astype(np.float32)]
        names = ["R", "G", "B", "A"][: color.shape[2]]
        for k, a in (aovs or {}).items():
            n, arr = _aov_channels(k, a)
            names += n
            planes.append(arr)
        pixels = np.ascontiguousarray(np.concatenate(planes, axis=2))
        spec = oiio.ImageSpec(w, h, len(names), "float")
        spec.channelnames = tuple(names)
        spec.attribute("compression", "zip")
        for k, v in (attributes or {}).items():
            spec.attribute(k, v)
    with atomic_path(p) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None:
            raise UserError(f"{p}: OpenImageIO cannot write this format: {oiio.geterror()}")
        try:
            if not out.open(str(tmp), spec) or not out.write_image(pixels):
                raise UserError(f"{p}: write failed: {out.geterror()}")
        finally:
            out.close()
    return p


def read_image(path: str | os.PathLike) -> tuple[np.ndarray, list[str]]:
    """Read an image as (H, W, C) float32 (8-bit formats scaled to [0, 1], still sRGB) and its channel names."""
    import OpenImageIO as oiio

    p = Path(path)
    if not p.is_file():
        raise UserError(f"{p}: no such image file")
    inp = oiio.ImageInput.open(str(p))
    if inp is None:
        raise UserError(f"{p}: cannot read image: {oiio.geterror()}")
    try:
        spec = inp.spec()
        data = inp.read_image(format="float")
        names = list(spec.channelnames)
    finally:
        inp.close()
    if data is None:
        raise UserError(f"{p}: cannot read pixels")
    return np.asarray(data, np.float32).reshape(spec.height, spec.width, spec.nchannels), names
