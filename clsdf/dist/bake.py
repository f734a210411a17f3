"""``clsdf bake MESH_OR_FOLDER ... [--workers N | --scheduler ADDR]``: many meshes into the field cache.

Each mesh is one task: the worker loads it, bakes it on its device with the job's settings and writes the
cache entry scenes look up (:func:`clsdf.fieldcache.get_field`), or finds it there already. The cache folder
is the driver's, passed to every task (workers elsewhere need it on a shared filesystem). Two tasks that
reach one entry at once (two files with the same content) both bake and rename whole files onto it: one
wins, neither corrupts it (clsdf/fieldcache.py). Without workers the meshes bake one after another here.
"""

from __future__ import annotations

import sys
from pathlib import Path

from clsdf.errors import UserError


def mesh_files(items: list[str]) -> list[Path]:
    """Mesh files from file and folder arguments (a folder: its files in a mesh format, sorted)."""
    from clsdf.mesh import FORMATS

    out: list[Path] = []
    for it in items:
        p = Path(it)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower().lstrip(".") in FORMATS)
            if not found:
                raise UserError(
                    f"{p}: no mesh files in this folder; expected files ending in {', '.join(FORMATS)}"
                )
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise UserError(f"{p}: no such mesh file or folder")
    seen: set[Path] = set()
    return [q for q in out if not (q.resolve() in seen or seen.add(q.resolve()))]


def bake_one(mesh: str, settings: dict, cache: str, device=None) -> dict:
    """Bake (or find) the cache entry of ``mesh``: ``entry``, ``baked``, ``dims``, ``seconds``, ``device``."""
    from clsdf.fieldcache import get_field

    if device is None:  # on a worker: its own device
        from clsdf.dist.cluster import worker_state

        st = worker_state()
        device, where = st.device, st.info["device"]
    else:
        where = f"{device.profile.name} ({device.profile.platform})"
    report: dict = {}
    f = get_field(mesh, device=device, cache=cache, report=report, **settings)
    return {
        "mesh": mesh,
        **report,
        "dims": list(f.dims),
        "seconds": float(f.info.get("seconds", 0.0)) if report["baked"] else 0.0,
        "device": where,
    }


def cli_bake_many(args) -> int:
    """The handler of ``clsdf bake`` without ``-o``."""
    from clsdf.fieldcache import cache_dir
    from clsdf.frames import progress_bar

    meshes = mesh_files(args.mesh)
    resolution = 64 if args.resolution is None and args.cell is None else args.resolution
    settings = {
        "resolution": resolution if args.cell is None else None,
        "cell": args.cell,
        "border": args.border,
        "precision": args.precision,
        "storage": getattr(args, "storage", "dense"),
        "band_cells": getattr(args, "band", None),
    }
    cache = cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    bar = progress_bar(len(meshes), "bake", "mesh")
    try:
        if args.workers or args.scheduler:
            from distributed import as_completed

            from clsdf.dist.cluster import open_client, task_resources

            with open_client(args.workers, args.scheduler, args.device) as client:
                res = task_resources(client)
                futs = [
                    client.submit(bake_one, str(m.resolve()), settings, str(cache), resources=res, pure=False)
                    for m in meshes
                ]
                for fut in as_completed(futs, loop=client.loop):
                    r = fut.result()
                    results[r["mesh"]] = r
                    bar.update(1)
        else:
            from hostsched.device import shared_device

            dev = shared_device(args.device)
            for m in meshes:
                r = bake_one(str(m.resolve()), settings, str(cache), dev)
                results[r["mesh"]] = r
                bar.update(1)
    finally:
        bar.close()
    for m in meshes:
        r = results[str(m.resolve())]
        d = "x".join(str(v) for v in r["dims"])
        how = f"baked in {r['seconds']:.2f} s on {r['device']}" if r["baked"] else "already in the cache"
        print(f"{m}: {d} nodes -> {r['entry']} ({how})")
    sys.stdout.flush()
    return 0
