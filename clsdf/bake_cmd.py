"""CLI: ``clsdf bake`` (mesh -> field file) and ``clsdf field-info`` (what a field file holds).

    clsdf bake MESH -o FIELD.npz [--resolution N | --cell SIZE] [--border CELLS] [--precision half|float]
    clsdf bake MESH_OR_FOLDER ... [--workers N | --scheduler ADDR] [...]   into the field cache
    clsdf field-info FIELD.npz

``register(subparsers)`` adds both to the main parser; each sets ``func`` to a handler that returns an exit
code. User mistakes raise :class:`clsdf.errors.UserError` (the main CLI prints the line and exits 2); nothing
is written unless the bake succeeds.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from clsdf.errors import UserError

PROGRESS_MIN_NODES = 1 << 20  # smaller bakes finish before a bar would be worth drawing


def _bar(label: str, total: int):
    """A tqdm bar over ``total`` field nodes on stderr (shown only on a terminal), as a bake() callback."""
    from clsdf.sequence import progress_bar

    bar = progress_bar(total, label, "node")

    def update(done: int, total_: int) -> None:
        bar.update(done - bar.n)
        if done >= total_:
            bar.close()

    return update


def _positive_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be >= 1")
    return v


def _positive_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{s} must be a positive number")
    return v


def register(subparsers) -> None:
    """Add the ``bake`` and ``field-info`` subcommands to an argparse ``subparsers`` object."""
    p = subparsers.add_parser("bake", help="bake a triangle mesh into a signed distance field (.npz)")
    p.add_argument(
        "mesh",
        nargs="+",
        help="mesh file (glb, gltf, obj, off, ply, stl); several, or folders of them, bake into the field "
        "cache ($CLSDF_CACHE or ~/.cache/clsdf), where scenes find them",
    )
    p.add_argument("-o", "--output", help="field file to write (.npz), for one mesh; without it: the cache")
    w = p.add_mutually_exclusive_group()
    w.add_argument(
        "--workers", type=_positive_int, metavar="N", help="bake on a local Dask cluster of N workers"
    )
    w.add_argument("--scheduler", metavar="ADDR", help="bake on the Dask cluster at tcp://HOST:PORT")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--resolution",
        type=_positive_int,
        default=None,
        help="nodes along the longest side, border included (default 64)",
    )
    g.add_argument("--cell", type=_positive_float, default=None, help="node spacing in mesh units")
    p.add_argument(
        "--border", type=_positive_int, default=3, help="cells of margin around the mesh (default 3)"
    )
    p.add_argument("--precision", choices=("half", "float"), default="half", help="storage (default half)")
    p.add_argument("--device", default=None, help="OpenCL device (see 'clsdf devices')")
    p.set_defaults(func=bake_main)

    q = subparsers.add_parser("field-info", help="show a field file's dimensions, memory and error estimate")
    q.add_argument("field", help="field file (.npz)")
    q.set_defaults(func=field_info_main)


def bake_main(args: argparse.Namespace) -> int:
    from clsdf.bake import bake, estimate_bytes
    from clsdf.fieldcache import save_field
    from clsdf.mesh import diagnose, load_mesh

    if args.output is None or len(args.mesh) > 1 or args.workers or args.scheduler:
        if args.output is not None:
            raise UserError(
                f"-o {args.output}: names one field file, for one mesh without --workers/--scheduler; "
                "leave it out to bake several meshes into the field cache"
            )
        from clsdf.dist.bake import cli_bake_many

        return cli_bake_many(args)
    args.mesh = args.mesh[0]
    out = Path(args.output)
    if out.suffix != ".npz":
        raise UserError(f"{out}: the output must be a .npz field file")
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise UserError(f"{out}: directory {out.parent} does not exist")
    mesh = load_mesh(args.mesh)
    warn = diagnose(mesh).warning(args.mesh)
    if warn:
        print(f"warning: {warn}", file=sys.stderr)
    device = None
    if args.device:
        from hostsched.device import shared_device

        device = shared_device(args.device)
    resolution = 64 if args.resolution is None and args.cell is None else args.resolution
    from clsdf.bake import grid_for

    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    _, _, dims = grid_for(lo, hi, resolution=resolution, cell=args.cell, border=args.border)
    nodes = dims[0] * dims[1] * dims[2]
    bar = _bar(f"bake {Path(args.mesh).name}", nodes) if nodes >= PROGRESS_MIN_NODES else None
    f = bake(
        mesh,
        resolution=resolution,
        cell=args.cell,
        border=args.border,
        precision=args.precision,
        device=device,
        progress=bar,
        source=args.mesh,
    )
    save_field(out, f)
    nx, ny, nz = f.dims
    print(
        f"{out}: {nx}x{ny}x{nz} nodes, cell {f.cell:.6g}, {f.precision}, {f.nbytes / 2**20:.2f} MiB, "
        f"{f.info['triangles']} triangles in {f.info['seconds']:.2f} s "
        f"(bake memory {estimate_bytes(f.dims, f.info['triangles']) / 2**20:.1f} MiB)"
    )
    return 0


def error_estimate(field) -> dict:
    """Bounds on the error of sampling ``field`` (mesh units).

    ``interpolation``: trilinear interpolation of a 1-Lipschitz function is within sqrt(3)/2 cell of it;
    ``quantization``: rounding toward zero loses less than one ulp of the largest stored magnitude (half)
    or float32's; ``bake``: float32 rounding of the exact distances, a few ulps of the field's extent.
    """
    import numpy as np

    vmax = float(np.abs(field.values).max())
    if field.precision == "half":
        quant = float(np.spacing(np.float16(vmax))) if vmax > 0 else 0.0
    else:
        quant = float(np.spacing(np.float32(vmax))) if vmax > 0 else 0.0
    lo, hi = field.bounds
    return {
        "interpolation": math.sqrt(3) / 2 * field.cell,
        "quantization": quant,
        "bake": 8 * 2.0**-24 * float((hi - lo).max()),
    }


def field_info_main(args: argparse.Namespace) -> int:
    from clsdf.fieldcache import load_field

    f = load_field(args.field)
    nx, ny, nz = f.dims
    lo, hi = f.bounds
    e = error_estimate(f)
    inside = int((f.values < 0).sum())
    lines = [
        f"field      {args.field}",
        f"dims       {nx} x {ny} x {nz} = {f.values.size} nodes",
        f"memory     {f.nbytes / 2**20:.2f} MiB on the device ({f.precision})",
        f"cell       {f.cell:.6g}",
        f"bounds     [{lo[0]:.6g}, {lo[1]:.6g}, {lo[2]:.6g}] .. [{hi[0]:.6g}, {hi[1]:.6g}, {hi[2]:.6g}]",
        f"values     {float(f.values.min()):.6g} .. {float(f.values.max()):.6g}, {inside} nodes inside",
        f"error      <= {e['interpolation']:.3g} interpolation (sqrt(3)/2 cell) + {e['quantization']:.3g} "
        f"quantization + {e['bake']:.3g} bake rounding",
        f"mesh       {f.mesh_hash[:16]}, {f.info.get('triangles', '?')} triangles",
        f"settings   {', '.join(f'{k}={v}' for k, v in sorted(f.settings.items()))}",
    ]
    print("\n".join(lines))
    return 0
