"""On-disk cache of baked fields, and the field file format.

A field file is a ``.npz`` (numpy zip, read with ``allow_pickle=False``) holding:

- ``meta``: () str, JSON: ``format`` (``FORMAT``, the file format's version), ``storage`` ('dense' or
  'bricks'), ``precision``, ``mesh_hash``, ``settings``, ``info``;
- ``origin``: (3,) float64; ``cell``: () float64; ``dims``: (3,) int64, (nx, ny, nz);
- dense: ``values``: (nz, ny, nx) float16 (precision 'half') or float32 ('float'), x fastest;
- bricks (:mod:`clsdf.bricks`): ``index`` (bz, by, bx) int32, ``centre`` (bz, by, bx) float32, ``codes``
  (n, 9, 9, 9) uint8, ``band`` () float64;
- ``checksum``: () str, SHA-256 over every array above (in a fixed order) and ``meta``.

Files of format ``clsdf-field-1`` (dense, before bricks; the same arrays) are still read. Any other format,
a newer one included, is refused with one line, and in the cache rebaked.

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

FORMAT = "clsdf-field-2"
READABLE = ("clsdf-field-1", FORMAT)  # format 1: dense only, the same arrays and checksum
STORAGES = ("dense", "bricks")
_COMMON = ("origin", "cell", "dims", "meta", "checksum")
_ARRAYS = {"dense": ("values",), "bricks": ("index", "centre", "codes", "band")}


class FieldFileError(UserError):
    """A field file is missing, unreadable, corrupt or not a field."""


class CacheWarning(UserWarning):
    """A cache entry was corrupt or stale and has been rebaked."""


def cache_dir() -> Path:
    """``$CLSDF_CACHE``, else ``~/.cache/clsdf``."""
    env = os.environ.get("CLSDF_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "clsdf"


def _checksum(
    values: np.ndarray | tuple, origin: np.ndarray, cell: float, dims: np.ndarray, meta: str
) -> str:
    h = hashlib.sha256()
    for a in values if isinstance(values, tuple) else (values,):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(np.asarray(origin, "<f8").tobytes())
    h.update(np.asarray(cell, "<f8").tobytes())
    h.update(np.asarray(dims, "<i8").tobytes())
    h.update(meta.encode())
    return h.hexdigest()


def save_field(path: str | os.PathLike, field) -> None:
    """Write ``field`` (a dense :class:`~clsdf.bake.Field` or a :class:`~clsdf.bricks.BrickField`) to
    ``path`` (``.npz``) atomically: the file appears whole or not at all."""
    p = Path(path)
    if p.suffix != ".npz":
        raise UserError(f"{p}: a field file must end in .npz")
    if not p.parent.is_dir():
        raise UserError(f"{p}: directory {p.parent} does not exist")
    storage = getattr(field, "storage", "dense")
    if storage == "bricks":
        arrays = {
            "index": np.ascontiguousarray(field.index, np.int32),
            "centre": np.ascontiguousarray(field.centre, np.float32),
            "codes": np.ascontiguousarray(field.codes, np.uint8),
            "band": np.float64(field.band),
        }
    else:
        arrays = {"values": field.values.astype(np.float16 if field.precision == "half" else np.float32)}
    origin = np.asarray(field.origin, np.float64)
    dims = np.array(field.dims, np.int64)
    meta = json.dumps(
        {
            "format": FORMAT,
            "storage": storage,
            "precision": field.precision,
            "mesh_hash": field.mesh_hash,
            "settings": field.settings,
            "info": field.info,
        },
        sort_keys=True,
    )
    checksum = _checksum(tuple(arrays.values()), origin, field.cell, dims, meta)
    with atomic_path(p) as tmp:
        # inside atomic_path, so the final name only ever holds a whole file
        np.savez(  # noqa: TID251
            tmp,
            **arrays,
            origin=origin,
            cell=np.float64(field.cell),
            dims=dims,
            meta=np.str_(meta),
            checksum=np.str_(checksum),
        )


def load_field(path: str | os.PathLike):
    """Read and validate a field file: a :class:`~clsdf.bake.Field` or a :class:`~clsdf.bricks.BrickField`.

    Raises
    ------
    FieldFileError : missing file, not a zip, keys missing, unknown format, wrong shapes, checksum mismatch
    """
    p = Path(path)
    if not p.is_file():
        raise FieldFileError(f"{p}: no such field file")
    try:
        # our own handle: np.load leaves its file open when a truncated zip fails to parse
        with open(p, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            missing = [k for k in _COMMON if k not in z.files]
            if missing:
                raise FieldFileError(f"{p}: not a clsdf field (missing {', '.join(missing)}); rebake it")
            meta_s = str(z["meta"])
            try:
                meta = json.loads(meta_s)
            except json.JSONDecodeError:
                raise FieldFileError(f"{p}: corrupt field metadata; rebake it") from None
            fmt = meta.get("format") if isinstance(meta, dict) else None
            if fmt not in READABLE:
                raise FieldFileError(
                    f"{p}: field format {fmt!r} is not one of {', '.join(READABLE)}; rebake it"
                )
            storage = meta.get("storage", "dense")
            if storage not in STORAGES:
                raise FieldFileError(f"{p}: storage {storage!r}; expected one of: {', '.join(STORAGES)}")
            names = _ARRAYS[storage]
            missing = [k for k in names if k not in z.files]
            if missing:
                raise FieldFileError(f"{p}: a {storage} field without {', '.join(missing)}; rebake it")
            arrays = {k: z[k] for k in (*names, *_COMMON)}
    except FieldFileError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise FieldFileError(f"{p}: unreadable field file ({type(exc).__name__}: {exc}); rebake it") from None
    origin, dims, checksum = arrays["origin"], arrays["dims"], str(arrays["checksum"])
    precision = meta.get("precision")
    if precision not in PRECISIONS:
        raise FieldFileError(f"{p}: precision {precision!r}; expected one of: {', '.join(PRECISIONS)}")
    if origin.shape != (3,) or dims.shape != (3,) or (dims < 2).any():
        raise FieldFileError(f"{p}: field arrays have inconsistent shapes or types; rebake it")
    cell = float(arrays["cell"])
    if checksum != _checksum(tuple(arrays[k] for k in names), origin, cell, dims, meta_s):
        raise FieldFileError(f"{p}: checksum mismatch (the file is corrupt); rebake it")
    if not (np.isfinite(cell) and cell > 0 and np.isfinite(origin).all()):
        raise FieldFileError(f"{p}: invalid cell or origin; rebake it")
    common = dict(
        mesh_hash=str(meta.get("mesh_hash", "")),
        settings=dict(meta.get("settings", {})),
        info=dict(meta.get("info", {})),
    )
    if storage == "bricks":
        return _bricks_from(p, arrays, origin, cell, dims, precision, common)
    values = arrays["values"]
    want_dtype = np.float16 if precision == "half" else np.float32
    if values.dtype != want_dtype or values.ndim != 3 or tuple(int(x) for x in dims) != values.shape[::-1]:
        raise FieldFileError(f"{p}: field arrays have inconsistent shapes or types; rebake it")
    return Field(values.astype(np.float32), origin.astype(np.float64), cell, precision, **common)


def _bricks_from(p: Path, a: dict, origin, cell: float, dims, precision: str, common: dict):
    from clsdf.bricks import BRICK_NODES, BrickField, brick_dims

    index, centre, codes, band = a["index"], a["centre"], a["codes"], float(a["band"])
    dims_t = tuple(int(x) for x in dims)
    want = brick_dims(dims_t)[::-1]
    ok = (
        index.dtype == np.int32
        and centre.dtype == np.float32
        and codes.dtype == np.uint8
        and index.shape == want
        and centre.shape == want
        and codes.ndim == 4
        and codes.shape[1:] == (BRICK_NODES,) * 3
        and np.isfinite(band)
        and band > 0
        and index.max(initial=-1) < len(codes)
        and index.min(initial=-1) >= -1
        and np.isfinite(centre).all()
    )
    if not ok:
        raise FieldFileError(f"{p}: brick arrays have inconsistent shapes, types or indices; rebake it")
    return BrickField(
        index, centre, codes, origin.astype(np.float64), cell, dims_t, band, precision, **common
    )


def _settings(resolution, cell, border, precision, storage="dense", band_cells=None, thin=0.0) -> dict:
    # the same normalization bake() and bake_bricks() record, so keys and stored settings compare equal
    # (dense settings carry no storage key: the entries of before bricks keep their names)
    if cell is not None:
        resolution = None
    out = {
        "resolution": resolution,
        "cell": None if cell is None else float(cell),
        "border": border,
        "precision": precision,
        "version": BAKE_VERSION,
    }
    if thin:  # clsdf.thin's shell: recorded only when on, so the entries of before it keep their names
        out["thin"] = float(thin)
    if storage == "bricks":
        from clsdf.bricks import BAND_CELLS, BRICKS_VERSION

        band = BAND_CELLS if band_cells is None else band_cells
        out.update(storage="bricks", band_cells=float(band), bricks_version=BRICKS_VERSION)
    return out


def cache_path(mesh_content_hash: str, settings: dict, cache: str | os.PathLike | None = None) -> Path:
    """Where the entry for this mesh content and these settings lives (in ``cache``, default
    :func:`cache_dir`)."""
    key = hashlib.sha256((mesh_content_hash + json.dumps(settings, sort_keys=True)).encode()).hexdigest()
    return (cache_dir() if cache is None else Path(cache)) / f"{key[:40]}.npz"


def field_of(mesh_ref, device=None):
    """The field of a scene's mesh object (a :class:`clsdf.scene.MeshRef`), with every bake setting it names:
    what the renderer, ``clsdf field-info SCENE`` and the benchmarks all look up."""
    return get_field(mesh_ref.path, device=device, **mesh_ref.bake_settings)


def get_field(
    mesh_path: str | os.PathLike,
    *,
    resolution: int | None = 64,
    cell: float | None = None,
    border: int = 3,
    precision: str = "half",
    storage: str = "dense",
    band_cells: float | None = None,
    thin: float = 0.0,
    device=None,
    progress=None,
    cache: str | os.PathLike | None = None,
    report: dict | None = None,
):
    """The field of the mesh at ``mesh_path`` with these bake settings: from the cache, or baked and cached.

    A cached entry is used only if it validates and records this mesh content and these settings; otherwise
    a :class:`CacheWarning` says why, and the field is rebaked and the entry replaced.

    Processes may bake the same entry at once (workers of one bake job, two renders): each writes its own
    temporary file and renames it onto the entry, so the entry always holds one whole, valid field (the
    last rename wins; bakes of the same mesh and settings are identical).

    Parameters
    ----------
    storage : 'dense' (a :class:`~clsdf.bake.Field`) or 'bricks' (a :class:`~clsdf.bricks.BrickField`)
    band_cells : the bricks' band half width in cells (default :data:`clsdf.bricks.BAND_CELLS`)
    thin : the shell around thin parts, in cells (:func:`clsdf.thin.thicken`; dense storage only; 0: off)
    cache : the cache folder (default :func:`cache_dir`)
    report : filled with ``entry`` (its path) and ``baked`` (False: read from the cache)
    """
    from clsdf.mesh import load_mesh

    if storage not in STORAGES:
        raise UserError(
            f"{mesh_path}: storage {storage!r} is unknown; expected one of: {', '.join(STORAGES)}"
        )
    if thin and storage != "dense":
        raise UserError(
            f"{mesh_path}: thin = {thin} needs storage 'dense' (the shell is baked into dense fields)"
        )
    mesh = load_mesh(mesh_path)
    mhash = mesh_hash(mesh.vertices, mesh.faces)
    settings = _settings(resolution, cell, border, precision, storage, band_cells, thin)
    entry = cache_path(mhash, settings, cache)
    if report is not None:
        report.update(entry=str(entry), baked=False)
    if entry.exists():
        try:
            f = load_field(entry)
        except FieldFileError as exc:
            warnings.warn(f"field cache: {exc}; rebaking {mesh_path}", CacheWarning, stacklevel=2)
        else:
            if f.mesh_hash == mhash and f.settings == settings and f.storage == storage:
                return f
            warnings.warn(
                f"field cache: {entry} is stale (another mesh or other settings); rebaking {mesh_path}",
                CacheWarning,
                stacklevel=2,
            )
    if storage == "bricks":
        from clsdf.bricks import bake_bricks

        f = bake_bricks(
            mesh,
            resolution=resolution,
            cell=cell,
            border=border,
            band_cells=settings["band_cells"],
            precision=precision,
            device=device,
            source=str(mesh_path),
        )
    else:
        f = bake(
            mesh,
            resolution=resolution,
            cell=cell,
            border=border,
            precision=precision,
            thin=thin,
            device=device,
            progress=progress,
            source=str(mesh_path),
        )
    entry.parent.mkdir(parents=True, exist_ok=True)
    save_field(entry, f)
    if report is not None:
        report["baked"] = True
    return f
