"""Bake speed: clsdf's device bake against ``trimesh.proximity.signed_distance``, per mesh and resolution.

    python -m perf.bake [--quick] [--json PATH] [--meshes DIR] [--peers]

For each mesh the repository ships (``scenes/assets``; ``--meshes`` another folder) at 64^3 and 128^3
(``--quick``: 64^3 only, smaller trimesh sample): the bake's wall time (warm: the program is built once before
timing; best of ``--repeat``), nodes per second, and trimesh's time on a random sample of the same grid's
nodes, extrapolated per point. Prints a table and writes JSON (default ``perf/results/bake.json``).
``--peers`` adds the rows of :mod:`perf.bake_peers` (Open3D, libigl, pysdf where installed, each on the whole
grid, interleaved with clsdf, signs against an exact winding number) for the same meshes and resolutions,
under ``"peers"`` in the JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

DEFAULT_MESHES = Path(__file__).resolve().parent.parent / "scenes" / "assets"


def _node_sample(field, n: int, rng) -> np.ndarray:
    nx, ny, _ = field.dims
    idx = rng.choice(field.values.size, size=min(n, field.values.size), replace=False)
    ijk = np.stack([idx % nx, (idx // nx) % ny, idx // (nx * ny)], axis=1)
    return field.origin + field.cell * ijk


def run(meshes: list[Path], resolutions: list[int], sample: int, repeat: int) -> dict:
    import trimesh

    from clsdf.bake import bake
    from clsdf.mesh import load_mesh
    from hostsched.device import shared_device

    dev = shared_device()
    rng = np.random.default_rng(0)
    rows = []
    warm = load_mesh(meshes[0])
    bake(warm, resolution=16, device=dev)  # build the program outside the timings
    for path in meshes:
        mesh = load_mesh(path)
        for res in resolutions:
            times = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                f = bake(mesh, resolution=res, device=dev)
                times.append(time.perf_counter() - t0)
            secs = min(times)
            nodes = f.values.size
            pts = _node_sample(f, sample, rng)
            t0 = time.perf_counter()
            trimesh.proximity.signed_distance(mesh, pts)
            tm = time.perf_counter() - t0
            row = {
                "mesh": path.stem,
                "triangles": int(len(mesh.faces)),
                "resolution": res,
                "dims": list(f.dims),
                "nodes": int(nodes),
                "seconds": secs,
                "points_per_s": nodes / secs,
                "refined_points": int(f.info["refined_points"]),
                "trimesh_points": int(len(pts)),
                "trimesh_seconds": tm,
                "trimesh_points_per_s": len(pts) / tm,
                "trimesh_seconds_extrapolated": tm * nodes / len(pts),
            }
            row["speedup_per_point"] = row["points_per_s"] / row["trimesh_points_per_s"]
            rows.append(row)
            print(
                f"{row['mesh']:10s} {row['triangles']:6d} {res:4d}^3 {'x'.join(map(str, f.dims)):>12s} "
                f"{secs:7.2f} s {row['points_per_s'] / 1e6:6.2f} Mpt/s | "
                f"trimesh {row['trimesh_points_per_s']:9.0f} "
                f"pt/s ({len(pts)} pts, ~{row['trimesh_seconds_extrapolated']:7.0f} s for the grid) "
                f"x{row['speedup_per_point']:.0f}",
                flush=True,
            )
    return {
        "device": dev.profile.name,
        "platform": dev.profile.platform,
        "packet": dev.profile.packet,
        "repeat": repeat,
        "rows": rows,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.bake", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64^3 only, smaller trimesh sample")
    ap.add_argument(
        "--json", default="perf/results/bake.json", help="output JSON (default perf/results/bake.json)"
    )
    ap.add_argument(
        "--meshes", default=str(DEFAULT_MESHES), help="folder of .ply meshes (default scenes/assets)"
    )
    ap.add_argument("--repeat", type=int, default=3, help="bakes per case; the best is reported")
    ap.add_argument(
        "--peers", action="store_true", help="also the mesh-SDF tools' rows (perf.bake_peers), same grids"
    )
    args = ap.parse_args(argv)
    meshes = sorted(Path(args.meshes).glob("*.ply"))
    if not meshes:
        print(f"--meshes: {args.meshes} has no .ply meshes; expected a folder of .ply files", file=sys.stderr)
        return 2
    res = [64] if args.quick else [64, 128]
    result = run(meshes, res, sample=300 if args.quick else 1000, repeat=1 if args.quick else args.repeat)
    print(f"device: {result['device']} ({result['platform']}), packet {result['packet']}")
    if args.peers:
        from perf import bake_peers

        result["peers"] = bake_peers.run(
            meshes, res, repeat=1 if args.quick else args.repeat, sample=1000 if args.quick else 3000
        )
    from clsdf.atomic import write_bytes

    write_bytes(args.json, json.dumps(result, indent=2).encode())
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
