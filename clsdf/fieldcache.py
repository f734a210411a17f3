"""On-disk cache of baked fields, and the field file format.

A field file is a ``.npz`` (numpy zip, read with ``allow_pickle=False``) holding:

- ``values``: (nz, ny, nx) float16 (precision 'half') or float32 ('float'), x fastest;
- ``origin``: (3,) float64; ``cell``: () float64; ``dims``: (3,) int64, (nx, ny, nz);
- ``meta``: () str, JSON: ``format`` (``FORMAT``), ``precision``, ``mesh_hash``, ``settings``, ``info``;
- ``checksum``: () str, SHA-256 over the values' bytes, origin, cell, dims and ``meta``.

The cache lives in ``$CLSDF_CACHE`` or ``~/.cache/clsdf``; an entry is named by a hash of the mesh's content
and the bake settings. Every read is validated (:func:`load_field`); a corrupt or stale entry is reported with
a :class:`CacheWarning`, rebaked and replaced, never used. Writes are atomic.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
import zipfile
from pathlib import Path

import numpy as np

from clsdf.atomic import atomic_path
from clsdf.bake import BAKE_VERSION, PRECISIONS, Field, bake, mesh_hash
from clsdf.errors import UserError

FORMAT = "clsdf-field-1"
_KEYS = ("values", "origin", "cell", "dims", "meta", "checksum")


class FieldFileError(UserError):
    """A field file is missing, unreadable, corrupt or not a field."""


class CacheWarning(UserWarning):
    """A cache entry was corrupt or stale and has been rebaked."""


def cache_dir() -> Path:
    """``$CLSDF_CACHE``, else ``~/.cache/clsdf``."""
    env = os.environ.get("CLSDF_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "clsdf"


def _checksum(values: np.ndarray, origin: np.ndarray, cell: float, dims: np.ndarray, meta: str) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(values).tobytes())
    h.update(np.asarray(origin, "<f8").tobytes())
    h.update(np.asarray(cell, "<f8").tobytes())
    h.update(np.asarray(dims, "<i8").tobytes())
    h.update(meta.encode())
    return h.hexdigest()


def save_field(path: str | os.PathLike, field: Field) -> None:
    """Write ``field`` to ``path`` (``.npz``) atomically: the file appears whole or not at all."""
    p = Path(path)
    if p.suffix != ".npz":
        raise UserError(f"{p}: a field file must end in .npz")
    if not p.parent.is_dir():
        raise UserError(f"{p}: directory {p.parent} does not exist")
    values = field.values.astype(np.float16 if field.precision == "half" else np.float32)
    origin = np.asarray(field.origin, np.float64)
    dims = np.array(field.dims, np.int64)
    meta = json.dumps(
        {
            "format": FORMAT,
            "precision": field.precision,
            "mesh_hash": field.mesh_hash,
            "settings": field.settings,
            "info": field.info,
        },
        sort_keys=True,
    )
    checksum = _checksum(values, origin, field.cell, dims, meta)
    with atomic_path(p) as tmp:
        # inside atomic_path, so the final name only ever holds a whole file
        np.savez(  # noqa: TID251
            tmp,
            values=values,
            origin=origin,
            cell=np.float64(field.cell),
            dims=dims,
            meta=np.str_(meta),
            checksum=np.str_(checksum),
        )


def load_field(path: str | os.PathLike) -> Field:
    """Read and validate a field file.

    Raises
    ------
    FieldFileError : missing file, not a zip, keys missing, wrong format or shapes, checksum mismatch
    """
    p = Path(path)
    if not p.is_file():
        raise FieldFileError(f"{p}: no such field file")
    try:
        with np.load(p, allow_pickle=False) as z:
            missing = [k for k in _KEYS if k not in z.files]
            if missing:
                raise FieldFileError(f"{p}: not a clsdf field (missing {', '.join(missing)}); rebake it")
            arrays = {k: z[k] for k in _KEYS}
    except FieldFileError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise FieldFileError(f"{p}: unreadable field file ({type(exc).__name__}: {exc}); rebake it") from None
    values, origin, dims = arrays["values"], arrays["origin"], arrays["dims"]
    meta_s, checksum = str(arrays["meta"]), str(arrays["checksum"])
    try:
        meta = json.loads(meta_s)
    except json.JSONDecodeError:
        raise FieldFileError(f"{p}: corrupt field metadata; rebake it") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        fmt = meta.get("format") if isinstance(meta, dict) else None
        raise FieldFileError(f"{p}: field format {fmt!r} is not {FORMAT!r}; rebake it")
    precision = meta.get("precision")
    if precision not in PRECISIONS:
        raise FieldFileError(f"{p}: precision {precision!r}; expected one of: {', '.join(PRECISIONS)}")
    want_dtype = np.float16 if precision == "half" else np.float32
    if (
        values.dtype != want_dtype
        or values.ndim != 3
        or origin.shape != (3,)
        or dims.shape != (3,)
        or tuple(int(x) for x in dims) != values.shape[::-1]
    ):
        raise FieldFileError(f"{p}: field arrays have inconsistent shapes or types; rebake it")
    cell = float(arrays["cell"])
    if checksum != _checksum(values, origin, cell, dims, meta_s):
        raise FieldFileError(f"{p}: checksum mismatch (the file is corrupt); rebake it")
    if not (np.isfinite(cell) and cell > 0 and np.isfinite(origin).all()):
        raise FieldFileError(f"{p}: invalid cell or origin; rebake it")
    return Field(
        values.astype(np.float32),
        origin.astype(np.float64),
        cell,
        precision,
        str(meta.get("mesh_hash", "")),
        dict(meta.get("settings", {})),
        dict(meta.get("info", {})),
    )


def _settings(resolution, cell, border, precision) -> dict:
    # the same normalization bake() records, so keys and stored settings compare equal
    if cell is not None:
        resolution = None
    return {
        "resolution": resolution,
        "cell": None if cell is None else float(cell),
        "border": border,
        "precision": precision,
        "version": BAKE_VERSION,
    }


def cache_path(mesh_content_hash: str, settings: dict, cache: str | os.PathLike | None = None) -> Path:
    """Where the entry for this mesh content and these settings lives (in ``cache``, default
    :func:`cache_dir`)."""
    key = hashlib.sha256((mesh_content_hash + json.dumps(settings, sort_keys=True)).encode()).hexdigest()
    return (cache_dir() if cache is None else Path(cache)) / f"{key[:40]}.npz"


def get_field(
    mesh_path: str | os.PathLike,
    *,
    resolution: int | None = 64,
    cell: float | None = None,
    border: int = 3,
    precision: str = "half",
    device=None,
    progress=None,
    cache: str | os.PathLike | None = None,
    report: dict | None = None,
) -> Field:
    """The field of the mesh at ``mesh_path`` with these bake settings: from the cache, or baked and cached.

    A cached entry is used only if it validates and records this mesh content and these settings; otherwise
    a :class:`CacheWarning` says why, and the field is rebaked and the entry replaced.

    Processes may bake the same entry at once (workers of one bake job, two renders): each writes its own
    temporary file and renames it onto the entry, so the entry always holds one whole, valid field (the
    last rename wins; bakes of the same mesh and settings are identical).

    Parameters
    ----------
    cache : the cache folder (default :func:`cache_dir`)
    report : filled with ``entry`` (its path) and ``baked`` (False: read from the cache)
    """
    from clsdf.mesh import load_mesh

    mesh = load_mesh(mesh_path)
    mhash = mesh_hash(mesh.vertices, mesh.faces)
    settings = _settings(resolution, cell, border, precision)
    entry = cache_path(mhash, settings, cache)
    if report is not None:
        report.update(entry=str(entry), baked=False)
    if entry.exists():
        try:
            f = load_field(entry)
        except FieldFileError as exc:
            warnings.warn(f"field cache: {exc}; rebaking {mesh_path}", CacheWarning, stacklevel=2)
        else:
            if f.mesh_hash == mhash and f.settings == settings:
                return f
            warnings.warn(
                f"field cache: {entry} is stale (another mesh or other settings); rebaking {mesh_path}",
                CacheWarning,
                stacklevel=2,
            )
    f = bake(
        mesh,
        resolution=resolution,
        cell=cell,
        border=border,
        precision=precision,
        device=device,
        progress=progress,
        source=str(mesh_path),
    )
    entry.parent.mkdir(parents=True, exist_ok=True)
    save_field(entry, f)
    if report is not None:
        report["baked"] = True
    return f
