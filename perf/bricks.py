"""Brick fields against dense ones (issue 18 parts 1-2): device memory, primary trace time, bake time.

    ./run python -m perf.bricks [--size 320x180] [--rounds 9] [--family 20] [--mem-res 256 512]
                                [--bake-mesh MESH] [--bake-res 128 256 512] [--no-trace] [--no-bake] [--json PATH]

- Memory: the room's mesh fields (each distinct field once) as bricks against dense half, at the same cell:
  the room's own resolutions, then every field at each ``--mem-res`` (nodes along the longest side).
- Trace: the room and ``family(N)`` (N mesh objects on the room's floor) rendered on both storages by one
  process, frames interleaved; the median of the trace stages and its bricks/dense ratio; the depth of mesh
  hits compared (p99 in cells) and the share of pixels whose object ID differs.
- Bound: how small any narrow-band storage of the room's fields could be (``band_bound``): the share of each
  field's nodes within the band, the ratio to dense half if each of those took one byte and nothing else did,
  and the ratio the brick layout (clsdf/bricks.py: (b + 1)^3 bytes a stored brick, an 8-byte entry for every
  brick cell) would give at 2, 4 and 8 cells a brick, counted from the dense bake's values.
- Bake: the dragon (``--bake-mesh``) at each ``--bake-res`` (128, 256, 512), dense (``clsdf.bake.bake``) and bricks
  (``clsdf.bricks.bake_bricks``) alternately, best of ``--repeat``; the program is built before timing.

Prints the figures and writes JSON (default ``perf/results/bricks.json``). Timings on a shared machine:
quote the same-run ratios.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from perf import write_json

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "perf" / "results"


def with_storage(scene, storage: str, resolution: int | None = None):
    """``scene`` with every mesh object's field in ``storage`` (and at ``resolution`` if given), without the
    thin-part shell (``field.thin``: dense fields only), so that both storages hold the same distances."""
    objs = []
    for o in scene.objects:
        if o.mesh is not None:
            m = dataclasses.replace(o.mesh, storage=storage, thin=0.0)
            if resolution is not None:
                m = dataclasses.replace(m, resolution=resolution, cell=None)
            o = dataclasses.replace(o, mesh=m)
        objs.append(o)
    return dataclasses.replace(scene, objects=tuple(objs))


def _distinct_fields(scene, device) -> list:
    from clsdf.fieldcache import field_of

    seen, out = set(), []
    for o in scene.objects:
        m = o.mesh
        if m is None:
            continue
        key = (str(m.path), *m.bake_settings.values())
        if key in seen:
            continue
        seen.add(key)
        f = field_of(m, device)
        out.append((Path(m.path).name, f))
    return out


def memory(scene, device, resolutions: list[int | None]) -> list[dict]:
    """Bricks' device bytes against dense half's: 2 bytes a node of the same grid (the dense atlas holds
    exactly that), so only the bricks need baking."""
    rows = []
    for res in resolutions:
        bricks = _distinct_fields(with_storage(scene, "bricks", res), device)
        per = [
            {
                "mesh": name,
                "dims": list(fb.dims),
                "dense_half_bytes": 2 * int(np.prod(fb.dims)),
                "brick_bytes": fb.nbytes,
                "bricks": fb.n_bricks,
                "brick_cells": int(fb.index.size),
            }
            for name, fb in bricks
        ]
        d_half = sum(p["dense_half_bytes"] for p in per)
        b = sum(p["brick_bytes"] for p in per)
        rows.append(
            {
                "resolution": res or "scene",
                "dense_half_bytes": d_half,
                "brick_bytes": b,
                "ratio": d_half / b,
                "fields": per,
            }
        )
        occ = ", ".join(f"{p['mesh']} {p['bricks']}/{p['brick_cells']}" for p in per)
        print(
            f"memory  res {str(res or 'scene'):>5s}: dense half {d_half / 2**20:8.3f} MiB, bricks "
            f"{b / 2**20:8.3f} MiB: {d_half / b:5.2f}x smaller  (bricks used: {occ})"
        )
    return rows


def field_bound(values: np.ndarray, cell: float, sizes: tuple[int, ...] = (2, 4, 8)) -> dict:
    """What a narrow band allows for one dense field (``values`` (nz, ny, nx), node spacing ``cell``): the
    share of nodes within clsdf.bricks' band, dense half's bytes (2 a node) over one byte a band node, and per
    brick size b the bricks that the brick bake's rule stores (a node within the band plus half a cell's
    diagonal) with the ratio of dense half's bytes to theirs ((b + 1)^3 a stored brick, an entry a brick cell)."""
    from clsdf.bricks import BAND_CELLS, ENTRY_BYTES

    v = np.abs(values) / cell
    share = float(np.mean(v <= BAND_CELLS))
    row: dict = {"dims": list(v.shape[::-1]), "band_share": share, "one_byte_ratio": 2.0 / share}
    reach = BAND_CELLS + math.sqrt(3.0) / 2.0
    for b in sizes:
        near = v <= reach
        # brick k along an axis holds nodes [k b, k b + b] (the shared border included)
        for ax in range(3):
            n = near.shape[ax]
            near = np.stack(
                [
                    np.take(near, range(k * b, min(k * b + b + 1, n)), axis=ax).any(axis=ax)
                    for k in range(-(-(n - 1) // b))
                ],
                axis=ax,
            )
        stored = int(near.sum())
        nbytes = stored * (b + 1) ** 3 + near.size * ENTRY_BYTES
        row[f"bricks_{b}"] = {
            "stored": stored,
            "cells": int(near.size),
            "bytes": nbytes,
            "ratio": 2 * v.size / nbytes,
        }
    return row


def band_bound(scene, device, sizes: tuple[int, ...] = (2, 4, 8)) -> dict:
    """``field_bound`` for each of the scene's distinct mesh fields (dense bakes), and for all of them."""
    from clsdf.bricks import BAND_CELLS

    per = []
    for name, f in _distinct_fields(with_storage(scene, "dense"), device):
        row = {"mesh": name, **field_bound(f.values, f.cell, sizes)}
        per.append(row)
        print(
            f"bound   {name:14s} {'x'.join(map(str, row['dims']))}: {100 * row['band_share']:.1f} % of nodes "
            f"within {BAND_CELLS:g} cells, one byte each: {row['one_byte_ratio']:.2f}x smaller; bricks "
            + ", ".join(f"{b}: {row[f'bricks_{b}']['ratio']:.2f}x" for b in sizes)
        )
    nodes = sum(int(np.prod(r["dims"])) for r in per)
    band = sum(r["band_share"] * int(np.prod(r["dims"])) for r in per)
    out = {
        "band_cells": BAND_CELLS,
        "band_share": band / nodes,
        "one_byte_ratio": 2 * nodes / band,
        "bricks_ratio": {str(b): 2 * nodes / sum(r[f"bricks_{b}"]["bytes"] for r in per) for b in sizes},
        "fields": per,
    }
    print(
        f"bound   all fields: {100 * out['band_share']:.1f} % of nodes within the band; one byte each "
        f"{out['one_byte_ratio']:.2f}x smaller at best; bricks "
        + ", ".join(f"{b}: {r:.2f}x" for b, r in out["bricks_ratio"].items())
    )
    return out


def trace(name: str, scene, size: tuple[int, int], rounds: int) -> dict:
    from clsdf.render import Renderer

    rs = {}
    for storage in ("dense", "bricks"):
        r = Renderer(with_storage(scene, storage), width=size[0], height=size[1])
        r.render()  # warm-up: builds, fields, first-frame work
        rs[storage] = r
    times: dict[str, list[float]] = {k: [] for k in rs}
    order = list(rs)
    for k in range(rounds):
        for storage in order[k % 2 :] + order[: k % 2]:
            f = rs[storage].render(("depth",))
            times[storage].append(sum(v for s, v in f.timings.items() if s.startswith("trace")))
    med = {k: statistics.median(v) for k, v in times.items()}
    aov = {k: r.render(("depth", "id")).aovs for k, r in rs.items()}
    d, b = aov["dense"], aov["bricks"]
    r0 = rs["dense"]
    # each mesh pixel's error in its own object's cells (world units: the field's cell times the scale)
    cell_of = np.full(len(r0.scene.objects), np.inf)
    for i in r0.fields:
        cell_of[i] = r0.fields[i].cell * r0.scene.objects[i].scale
    ids = list(r0.fields)
    mesh_px = np.isin(d["id"], ids) & (d["depth"] >= 0) & (b["depth"] >= 0)
    err = np.abs(d["depth"] - b["depth"])[mesh_px] / cell_of[d["id"][mesh_px]]
    # against exact ray-mesh intersection (clsdf.reference): the share of mesh hits within one cell
    from clsdf.measure import mesh_hit_cells
    from clsdf.reference import reference_frame

    ref = reference_frame(r0)
    exact = {}
    for k, a_ in aov.items():
        e = mesh_hit_cells(r0, a_["depth"], ref)
        exact[k] = {
            "within_one_cell": float(np.mean(e <= 1.0)) if e.size else None,
            "p99_cells": float(np.quantile(e, 0.99)) if e.size else None,
        }
    row = {
        "scene": name,
        "size": list(size),
        "rounds": rounds,
        "dense_trace_ms": med["dense"],
        "bricks_trace_ms": med["bricks"],
        "ratio": med["bricks"] / med["dense"],
        "mesh_pixels": int(mesh_px.sum()),
        "depth_p99_cells": float(np.quantile(err, 0.99)) if err.size else None,
        "id_differs": float(np.mean(d["id"] != b["id"])),
        "atlas_bytes": {k: int(r.atlas.nbytes) for k, r in rs.items()},
        "exact": exact,
        "device": r0.device.profile.name,
    }
    print(
        f"trace   {name:10s} {size[0]}x{size[1]}: dense {med['dense']:7.2f} ms, bricks {med['bricks']:7.2f} ms: "
        f"{row['ratio']:.3f}x  (mesh depth p99 {row['depth_p99_cells']:.3f} cells, ID differs "
        f"{100 * row['id_differs']:.2f} %, atlas {row['atlas_bytes']['dense'] / 2**20:.2f} -> "
        f"{row['atlas_bytes']['bricks'] / 2**20:.2f} MiB)\n"
        f"        {'':10s} mesh hits within one cell of exact ray-mesh: dense "
        f"{100 * exact['dense']['within_one_cell']:.2f} %, bricks {100 * exact['bricks']['within_one_cell']:.2f} %"
    )
    return row


def bake_times(mesh_path: Path, resolutions: list[int], repeat: int, device) -> list[dict]:
    from clsdf.bake import bake
    from clsdf.bricks import bake_bricks
    from clsdf.mesh import load_mesh

    mesh = load_mesh(mesh_path)
    bake(mesh, resolution=16, device=device)  # build the program outside the timings
    rows = []
    for res in resolutions:
        t = {"dense": [], "bricks": []}
        for _ in range(repeat):
            t0 = time.perf_counter()
            fd = bake(mesh, resolution=res, device=device)
            t["dense"].append(time.perf_counter() - t0)
            nodes = fd.values.size
            del fd
            t0 = time.perf_counter()
            fb = bake_bricks(mesh, resolution=res, device=device)
            t["bricks"].append(time.perf_counter() - t0)
        row = {
            "mesh": mesh_path.name,
            "resolution": res,
            "dense_s": min(t["dense"]),
            "bricks_s": min(t["bricks"]),
            "speedup": min(t["dense"]) / min(t["bricks"]),
            "dense_nodes": int(nodes),
            "brick_points": int(fb.info["points"]),
            "bricks": fb.n_bricks,
            "brick_cells": int(fb.index.size),
            "device": device.profile.name,
        }
        rows.append(row)
        print(
            f"bake    {mesh_path.name} {res}^3: dense {row['dense_s']:6.2f} s ({nodes / 1e6:.1f} M nodes), bricks "
            f"{row['bricks_s']:6.2f} s ({row['brick_points'] / 1e6:.2f} M points, {fb.n_bricks}/{fb.index.size} "
            f"bricks): {row['speedup']:.2f}x faster"
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    from clsdf.scene import Scene
    from clsdf.scenegen import family
    from hostsched.device import shared_device

    ap = argparse.ArgumentParser(prog="python -m perf.bricks", description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="320x180")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--family", type=int, default=20, help="mesh objects of the many-mesh scene")
    ap.add_argument(
        "--mem-res", nargs="*", type=int, default=[256, 512], help="memory at these resolutions too"
    )
    ap.add_argument("--bake-mesh", default=str(REPO / "scenes" / "assets" / "dragon.ply"))
    ap.add_argument("--bake-res", nargs="*", type=int, default=[128, 256, 512])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--no-trace", action="store_true")
    ap.add_argument("--no-bake", action="store_true")
    ap.add_argument("--json", default=str(RESULTS / "bricks.json"))
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    dev = shared_device()
    room = Scene.load(REPO / "scenes" / "room.toml")
    out: dict = {"device": f"{dev.profile.name} ({dev.profile.platform})", "packet": dev.profile.packet}
    print(f"device {out['device']}, PW {dev.profile.packet}")
    out["memory"] = memory(room, dev, [None, *a.mem_res])
    out["bound"] = band_bound(room, dev)
    if not a.no_trace:
        out["trace"] = [
            trace("room", room, (w, h), a.rounds),
            trace(f"family({a.family})", family(a.family, width=w, height=h), (w, h), a.rounds),
        ]
    if not a.no_bake:
        out["bake"] = bake_times(Path(a.bake_mesh), a.bake_res, a.repeat, dev)
    path = write_json(a.json, out)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
