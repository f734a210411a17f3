"""Bake peers: clsdf's device bake against the mesh-SDF tools a user would otherwise pick, per mesh and grid.

    python -m perf.bake_peers [--quick] [--meshes DIR] [--resolution N ...] [--repeat R] [--sample S]
                              [--json PATH]

Tools (each where installed: ``pip install 'clsdf[bakepeers]'``; one that is missing is a row saying so):

- ``clsdf``: :func:`clsdf.bake.bake` on the OpenCL device (half precision, the default), tree build included;
- ``open3d``: ``RaycastingScene.compute_signed_distance`` (signs by ray parity, one ray: its default);
- ``libigl``: ``igl.signed_distance`` with ``SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER``;
- ``pysdf``: ``pysdf.SDF`` (``robust=True``, its default), negated (it is positive inside).

Every tool computes the whole grid that clsdf bakes for the mesh (the same nodes, in mesh coordinates), its
acceleration structure included, in the same run: the tools take turns within each round (the order rotating
from round to round) and the median of ``--repeat`` rounds is reported. Each tool's signs are then checked on
the same sample of that grid's nodes (half uniform, half within two cells of the surface) against the exact
float64 generalized winding number (:func:`winding_number`, inside where it exceeds 1/2). Prints a table and
writes JSON (default ``perf/results/bake_peers.json``) with the device, the CPU and the load average.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEFAULT_MESHES = Path(__file__).resolve().parent.parent / "scenes" / "assets"
# pairs of (points x triangles) per vectorized block of the winding-number sum: about 20 float64 temporaries
# of this size live at once (512 KiB each): measured 1.5x faster than 2**20 blocks
_BLOCK = 2**16
# No sign is right on the surface, so such points are left out of the agreement (and counted): points whose
# exact distance is below ON_SURFACE x the mesh's extent (float32, which Open3D and pysdf compute in, resolves
# about 6e-8 of it; a node exactly on a face of the bowtie gets w = 0 or 1 from the sign of a zero), and ties
# |w - 1/2| <= TIE (the w = 1/2 sheet across an open mesh's hole).
ON_SURFACE = 2.0**-20
TIE = 1e-9


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalized winding number of the mesh at ``points``, exact in float64 (Jacobson et al. 2013).

    Sums every triangle's signed solid angle by Van Oosterom and Strackee's formula, vectorized over blocks
    of points x triangles; no approximation. Costs O(points x triangles): meant for a few thousand points.

    Parameters
    ----------
    vertices : (nv, 3) array_like
        Vertex positions.
    faces : (nf, 3) array_like of int
        Triangles, counter-clockwise seen from outside.
    points : (n, 3) array_like
        Query points.

    Returns
    -------
    (n,) float64
        1 inside a closed, outward-oriented mesh, 0 outside; fractional near holes and open boundaries.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    # centre on the mesh's box: differences of large coordinates lose nothing then
    centre = (v.min(axis=0) + v.max(axis=0)) / 2
    tri = v[f] - centre  # (nf, 3 corners, 3 coords)
    # one contiguous (1, nf) row per corner coordinate: the block arithmetic below is then plain
    # broadcasting over contiguous arrays, several times faster than einsum/cross on strided (b, nf, 3) views
    x0, y0, z0, x1, y1, z1, x2, y2, z2 = (np.ascontiguousarray(tri[:, k // 3, k % 3])[None] for k in range(9))
    p = p - centre
    out = np.empty(len(p))
    step = max(1, _BLOCK // max(1, len(f)))
    for s in range(0, len(p), step):
        px, py, pz = (p[s : s + step, k, None] for k in range(3))
        ax, ay, az = x0 - px, y0 - py, z0 - pz  # corner vectors from the point, each (b, nf)
        bx, by, bz = x1 - px, y1 - py, z1 - pz
        cx, cy, cz = x2 - px, y2 - py, z2 - pz
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lc = np.sqrt(cx * cx + cy * cy + cz * cz)
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = la * lb * lc
        den += (ax * bx + ay * by + az * bz) * lc
        den += (bx * cx + by * cy + bz * cz) * la
        den += (cx * ax + cy * ay + cz * az) * lb
        out[s : s + step] = np.arctan2(det, den).sum(axis=1)
    return out / (2 * np.pi)  # solid angle = 2 atan2(...); w = sum / (4 pi)


# ----------------------------------------------------------------------------------------------- the tools
@dataclass(frozen=True)
class Peer:
    """A mesh-SDF tool: ``module`` to import, ``make(vertices, faces)`` returning ``sdf(points)``.

    ``sdf`` takes (n, 3) float64 points and returns (n,) signed distances, negative inside (clsdf's sign).
    """

    name: str
    module: str
    call: str
    make: Callable[[np.ndarray, np.ndarray], Callable[[np.ndarray], np.ndarray]]

    def missing(self) -> str | None:
        """Why the tool cannot run here (None when it can)."""
        try:
            importlib.import_module(self.module)
        except ImportError as exc:
            return f"not installed ({type(exc).__name__}: {exc}); pip install 'clsdf[bakepeers]'"
        return None

    def version(self) -> str:
        """The installed package's version."""
        mod = importlib.import_module(self.module)
        ver = getattr(mod, "__version__", None)
        if ver is None:
            from importlib.metadata import PackageNotFoundError
            from importlib.metadata import version as dist_version

            for dist in (self.name, self.module):
                try:
                    return dist_version(dist)
                except PackageNotFoundError:
                    pass
        return str(ver)


def _open3d(vertices: np.ndarray, faces: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(vertices, np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(faces, np.uint32)),
    )
    return lambda pts: scene.compute_signed_distance(
        o3d.core.Tensor(np.ascontiguousarray(pts, np.float32))
    ).numpy()


def _libigl(vertices: np.ndarray, faces: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    import igl

    v = np.ascontiguousarray(vertices, np.float64)
    f = np.ascontiguousarray(faces, np.int64)
    kind = igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER
    return lambda pts: igl.signed_distance(np.ascontiguousarray(pts, np.float64), v, f, sign_type=kind)[0]


def _pysdf(vertices: np.ndarray, faces: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    import pysdf

    sdf = pysdf.SDF(np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(faces, np.uint32))
    n = os.cpu_count() or 1
    return lambda pts: -sdf(np.ascontiguousarray(pts, np.float32), n_threads=n).reshape(-1)


PEERS = (
    Peer("open3d", "open3d", "RaycastingScene.compute_signed_distance", _open3d),
    Peer("libigl", "igl", "signed_distance(FAST_WINDING_NUMBER)", _libigl),
    Peer("pysdf", "pysdf", "SDF(robust=True)", _pysdf),
)


# ------------------------------------------------------------------------------------------------ measuring
def grid_points(origin: np.ndarray, cell: float, dims: tuple[int, int, int]) -> np.ndarray:
    """(nx * ny * nz, 3) float64 positions of a field's nodes, x fastest (``Field.values.ravel()``'s order)."""
    nx, ny, nz = dims
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    ijk = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1)
    return np.asarray(origin, np.float64) + cell * ijk


def sign_sample(dist: np.ndarray, cell: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` grid nodes: half uniform, half among those within two cells of the surface.

    ``dist`` is any exact distance at every node; only its magnitude (the same for every tool) picks nodes.
    """
    n = min(n, dist.size)
    near = np.flatnonzero(np.abs(dist) < 2 * cell)
    k = min(n // 2, near.size)
    picked = rng.choice(near, size=k, replace=False) if k else np.empty(0, np.int64)
    rest = np.setdiff1d(np.arange(dist.size), picked, assume_unique=True)
    return np.concatenate([picked, rng.choice(rest, size=n - k, replace=False)])


def agreement(values: np.ndarray, w: np.ndarray, keep: np.ndarray | None = None) -> tuple[float, int]:
    """Share of the points (``keep``: those that have a sign; default all) where ``values`` (negative inside)
    has the sign of the winding numbers ``w``, and the number of disagreements.

    A distance of -0.0 counts as inside (clsdf's half rounding toward zero keeps the sign).
    """
    keep = np.ones(len(w), bool) if keep is None else np.asarray(keep, bool)
    inside = np.signbit(np.asarray(values, np.float64))[keep]
    ref = (w > 0.5)[keep]
    wrong = int(np.count_nonzero(inside != ref))
    return (1.0 - wrong / max(1, ref.size)), wrong


def _clsdf(mesh, res: int, dev) -> Callable[[], np.ndarray]:
    from clsdf.bake import bake

    return lambda: bake(mesh, resolution=res, device=dev).values.reshape(-1)


def _peer_job(peer: Peer, vertices, faces, pts) -> Callable[[], np.ndarray]:
    def job():
        return peer.make(vertices, faces)(pts)

    return job


def measure_case(
    mesh,
    res: int,
    peers: tuple[Peer, ...] | list[Peer],
    *,
    dev,
    repeat: int,
    sample: int,
    rng: np.random.Generator,
) -> list[dict]:
    """Rows for one mesh at one resolution: clsdf first, then every peer (installed or not).

    Each row: ``tool``, ``installed`` and, where it ran, ``seconds`` (median of ``repeat`` interleaved
    rounds), ``all_seconds``, ``points_per_s``, ``sign_agreement`` and ``sign_wrong`` on the shared sample;
    a tool that is missing or fails has ``installed``/``error`` and a ``note`` instead of figures.
    """
    import trimesh

    from clsdf.bake import bake

    vertices = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    ref_field = bake(mesh, resolution=res, device=dev)  # the grid every tool computes (and a warm-up)
    pts = grid_points(ref_field.origin, ref_field.cell, ref_field.dims)
    jobs: dict[str, Callable[[], np.ndarray]] = {"clsdf": _clsdf(mesh, res, dev)}
    rows: dict[str, dict] = {"clsdf": {"tool": "clsdf", "call": "clsdf.bake.bake", "installed": True}}
    rows["clsdf"]["version"] = "this checkout"
    for peer in peers:
        why = peer.missing()
        rows[peer.name] = {"tool": peer.name, "call": peer.call, "installed": why is None}
        if why:
            rows[peer.name]["note"] = why
        else:
            rows[peer.name]["version"] = peer.version()
            jobs[peer.name] = _peer_job(peer, vertices, faces, pts)
    times: dict[str, list[float]] = {name: [] for name in jobs}
    last: dict[str, np.ndarray] = {}
    order = list(jobs)
    for r in range(repeat):
        for name in order[r % len(order) :] + order[: r % len(order)]:
            if "error" in rows[name]:
                continue
            t0 = time.perf_counter()
            try:
                last[name] = np.asarray(jobs[name](), np.float64).reshape(-1)
            except Exception as exc:  # a peer's own failure is its row's result, never the run's end
                rows[name]["error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                rows[name]["note"] = "failed: " + rows[name]["error"]
                continue
            times[name].append(time.perf_counter() - t0)
    if "clsdf" not in last:
        raise RuntimeError(f"clsdf's bake failed: {rows['clsdf']['error']}")
    idx = sign_sample(last["clsdf"], ref_field.cell, sample, rng)
    w = winding_number(vertices, faces, pts[idx])
    exact = trimesh.proximity.closest_point(trimesh.Trimesh(vertices, faces, process=False), pts[idx])[1]
    extent = float((vertices.max(axis=0) - vertices.min(axis=0)).max())
    keep = (np.abs(w - 0.5) > TIE) & (exact > ON_SURFACE * extent)
    common = {
        "triangles": int(len(faces)),
        "resolution": res,
        "dims": list(ref_field.dims),
        "nodes": int(len(pts)),
        "sample": int(len(idx)),
        "no_sign": int(len(idx) - np.count_nonzero(keep)),
        "reference_inside": int(np.count_nonzero(w > 0.5 + TIE)),
    }
    out = []
    for name, row in rows.items():
        row.update(common)
        if name in last and "error" not in row:
            secs = float(np.median(times[name]))
            share, wrong = agreement(last[name][idx], w, keep)
            row.update(
                seconds=secs,
                all_seconds=times[name],
                points_per_s=len(pts) / secs,
                sign_agreement=share,
                sign_wrong=wrong,
            )
        out.append(row)
    return out


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _fmt(row: dict, mesh: str) -> str:
    head = f"{mesh:10s} {row['triangles']:6d} {'x'.join(map(str, row['dims'])):>12s} {row['tool']:7s}"
    if "seconds" not in row:
        return f"{head} {row['note']}"
    return (
        f"{head} {row['seconds']:7.3f} s {row['points_per_s'] / 1e6:7.3f} Mpt/s  "
        f"signs {100 * row['sign_agreement']:7.3f} % ({row['sign_wrong']} of {row['sample'] - row['no_sign']} wrong)"
    )


def run(
    meshes: list[Path],
    resolutions: list[int],
    *,
    repeat: int,
    sample: int,
    peers: tuple[Peer, ...] = PEERS,
    device: str | None = None,
) -> dict:
    """Measure every mesh at every resolution; returns the JSON document (see the module's docstring)."""
    from clsdf.bake import bake
    from clsdf.mesh import load_mesh
    from hostsched.device import shared_device

    dev = shared_device(device)
    rng = np.random.default_rng(0)
    load = [os.getloadavg()]
    bake(load_mesh(meshes[0]), resolution=16, device=dev)  # build the program outside every timing
    rows = []
    for path in meshes:
        mesh = load_mesh(path)
        for res in resolutions:
            case = measure_case(mesh, res, peers, dev=dev, repeat=repeat, sample=sample, rng=rng)
            for row in case:
                row["mesh"] = path.stem
                if "points_per_s" in row and "points_per_s" in case[0]:
                    row["clsdf_speedup"] = case[0]["points_per_s"] / row["points_per_s"]
                rows.append(row)
                print(_fmt(row, path.stem), flush=True)
    load.append(os.getloadavg())
    return {
        "device": dev.profile.name,
        "platform": dev.profile.platform,
        "packet": dev.profile.packet,
        "cpu": _cpu_name(),
        "cpus": os.cpu_count(),
        "loadavg_before_after": load,
        "repeat": repeat,
        "sample": sample,
        "rows": rows,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.bake_peers", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="64^3 only, one round, 1000 sign points")
    ap.add_argument(
        "--meshes", default=str(DEFAULT_MESHES), help="folder of .ply meshes (default scenes/assets)"
    )
    ap.add_argument(
        "--resolution", type=int, action="append", help="nodes along the longest side (default 64 and 128)"
    )
    ap.add_argument(
        "--device", help="clsdf's OpenCL device (as clsdf render --device; default: clsdf's pick)"
    )
    ap.add_argument(
        "--repeat", type=int, default=3, help="interleaved rounds per case; the median is reported"
    )
    ap.add_argument("--sample", type=int, default=3000, help="grid nodes whose signs are checked per case")
    ap.add_argument(
        "--json",
        default="perf/results/bake_peers.json",
        help="output JSON (default perf/results/bake_peers.json)",
    )
    args = ap.parse_args(argv)
    meshes = sorted(Path(args.meshes).glob("*.ply"))
    if not meshes:
        print(f"--meshes: {args.meshes} has no .ply meshes; expected a folder of .ply files", file=sys.stderr)
        return 2
    res = args.resolution or ([64] if args.quick else [64, 128])
    bad = [r for r in res if r < 4]
    if bad or args.repeat < 1 or args.sample < 1:
        print("--resolution must be >= 4, --repeat and --sample >= 1", file=sys.stderr)
        return 2
    from clsdf.errors import UserError
    from hostsched.device import DeviceError

    try:
        result = run(
            meshes,
            res,
            repeat=1 if args.quick else args.repeat,
            sample=1000 if args.quick else args.sample,
            device=args.device,
        )
    except (UserError, DeviceError) as exc:  # a bad --device or mesh: its one line, no traceback
        print(exc, file=sys.stderr)
        return 2
    print(
        f"device: {result['device']} ({result['platform']}), packet {result['packet']}; "
        f"CPU: {result['cpu']} x{result['cpus']}; load average "
        f"{result['loadavg_before_after'][0][0]:.1f} -> {result['loadavg_before_after'][1][0]:.1f}"
    )
    from clsdf.atomic import write_bytes

    write_bytes(args.json, json.dumps(result, indent=2).encode())
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
