"""CLI: ``clsdf bake`` (mesh -> field file) and ``clsdf field-info`` (what a field file holds).

    clsdf bake MESH -o FIELD.npz [--resolution N | --cell SIZE] [--border CELLS] [--precision half|float]
                                 [--storage dense|bricks] [--band CELLS]
    clsdf bake MESH_OR_FOLDER ... [--workers N | --scheduler ADDR] [...]   into the field cache
    clsdf field-info FIELD.npz | MESH [bake flags] | SCENE.toml            (the cached fields of a mesh/scene)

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
    _field_flags(p)
    p.add_argument("--device", default=None, help="OpenCL device (see 'clsdf devices')")
    p.set_defaults(func=bake_main)

    q = subparsers.add_parser(
        "field-info", help="show a field's dimensions, bricks, memory and error bounds (file, mesh or scene)"
    )
    q.add_argument(
        "field",
        help="field file (.npz); or a mesh (its cached field with the flags below, baked if absent); or a "
        "scene (.toml: every mesh object's field)",
    )
    qg = q.add_mutually_exclusive_group()
    qg.add_argument("--resolution", type=_positive_int, default=None, help="for a mesh (default 64)")
    qg.add_argument("--cell", type=_positive_float, default=None, help="for a mesh: node spacing")
    q.add_argument("--border", type=_positive_int, default=3, help="for a mesh (default 3)")
    _field_flags(q)
    q.add_argument("--device", default=None, help="OpenCL device, should a mesh's field need baking")
    q.set_defaults(func=field_info_main)


def _field_flags(p) -> None:
    p.add_argument(
        "--precision", choices=("half", "float"), default="half", help="dense storage (default half)"
    )
    p.add_argument(
        "--storage",
        choices=("dense", "bricks"),
        default="dense",
        help="dense grid, or sparse 8-bit bricks in a narrow band with a conservative coarse level (default dense)",
    )
    p.add_argument(
        "--band",
        type=_positive_float,
        default=None,
        metavar="CELLS",
        help="bricks: half width of the stored band in cells (default 3, at most 6.35)",
    )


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
    if args.band is not None and args.storage != "bricks":
        raise UserError(f"--band {args.band:g}: applies to --storage bricks only")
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
    if args.storage == "bricks":
        from clsdf.bricks import BAND_CELLS, bake_bricks

        f = bake_bricks(
            mesh,
            resolution=resolution,
            cell=args.cell,
            border=args.border,
            band_cells=BAND_CELLS if args.band is None else args.band,
            precision=args.precision,
            device=device,
            source=args.mesh,
        )
        save_field(out, f)
        bx, by, bz = f.brick_dims
        print(
            f"{out}: {f.dims[0]}x{f.dims[1]}x{f.dims[2]} nodes, cell {f.cell:.6g}, bricks {f.n_bricks} of "
            f"{bx * by * bz}, {f.nbytes / 2**20:.2f} MiB, {f.info['triangles']} triangles in "
            f"{f.info['seconds']:.2f} s"
        )
        return 0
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


def _brick_lines(f) -> list[str]:
    import numpy as np

    from clsdf.bricks import BRICK_CELLS

    bx, by, bz = f.brick_dims
    total = bx * by * bz
    codes, entries = f.codes.size, f.index.size * 8
    dense_half = 2 * int(np.prod(f.dims))
    half_diag = math.sqrt(3) * BRICK_CELLS / 2 * f.cell
    return [
        f"storage    bricks of {BRICK_CELLS} cells (9^3 byte nodes): {f.n_bricks} of {total} used "
        f"({f.n_bricks / total:.1%})",
        f"band       +-{f.band:.6g} ({f.band / f.cell:g} cells), step {f.step:.3g}",
        f"memory     {f.nbytes / 2**20:.3f} MiB on the device: bricks {codes / 2**20:.3f} MiB, indirection and "
        f"coarse level {entries / 2**20:.3f} MiB ({dense_half / max(f.nbytes, 1):.1f}x less than dense half)",
        f"error      band: <= {math.sqrt(3) / 2 * f.cell:.3g} interpolation (sqrt(3)/2 cell) + {f.step:.3g} "
        "quantization (toward zero)",
        f"           coarse: a bound, never above the truth, at most {2 * half_diag:.3g} below it "
        f"(twice the brick's half diagonal)",
    ]


def _parts_line(f) -> str:
    """Whether the field holds every part of its mesh, and so which hit band the tracer uses at it."""
    from clsdf.thin import WHOLE_SHELL

    lost = f.lost_nodes
    if f.whole:  # whole with lost nodes: a shell around them (Field.whole)
        how = "no part lost" if lost == 0 else "a shell around lost parts (field.thin)"
        return f"parts      whole ({how}): hits in trace.mesh_epsilon's band"
    return (
        f"parts      {lost} node{'s' if lost != 1 else ''} beside parts thinner than the grid resolves: hits "
        f"in trace.hit_epsilon's wider band, which shows them (field.thin >= {WHOLE_SHELL:.2f} gives them a shell)"
    )


def _describe(name: str, f) -> list[str]:
    nx, ny, nz = f.dims
    lo, hi = f.bounds
    lines = [f"field      {name}", f"dims       {nx} x {ny} x {nz} = {nx * ny * nz} nodes"]
    if getattr(f, "storage", "dense") == "bricks":
        lines += _brick_lines(f)
    else:
        e = error_estimate(f)
        inside = int((f.values < 0).sum())
        lines += [
            f"memory     {f.nbytes / 2**20:.2f} MiB on the device ({f.precision})",
            f"values     {float(f.values.min()):.6g} .. {float(f.values.max()):.6g}, {inside} nodes inside",
            f"error      <= {e['interpolation']:.3g} interpolation (sqrt(3)/2 cell) + {e['quantization']:.3g} "
            f"quantization + {e['bake']:.3g} bake rounding",
        ]
    lines.append(_parts_line(f))
    lines += [
        f"cell       {f.cell:.6g}",
        f"bounds     [{lo[0]:.6g}, {lo[1]:.6g}, {lo[2]:.6g}] .. [{hi[0]:.6g}, {hi[1]:.6g}, {hi[2]:.6g}]",
        f"mesh       {f.mesh_hash[:16]}, {f.info.get('triangles', '?')} triangles",
        f"settings   {', '.join(f'{k}={v}' for k, v in sorted(f.settings.items()))}",
    ]
    return lines


def field_info_main(args: argparse.Namespace) -> int:
    from clsdf.fieldcache import field_of, get_field, load_field
    from clsdf.mesh import FORMATS

    path = Path(args.field)
    suffix = path.suffix.lower().lstrip(".")
    if not path.is_file():
        raise UserError(f"{path}: no such field file, mesh or scene")
    device = None
    if args.device:
        from hostsched.device import shared_device

        device = shared_device(args.device)
    if suffix == "npz":
        print("\n".join(_describe(args.field, load_field(path))))
        return 0
    if suffix == "toml":
        from clsdf.scene import Scene

        sc = Scene.load(path)
        blocks = []
        for i, o in enumerate(sc.objects):
            m = o.mesh
            if m is None:
                continue
            f = field_of(m, device)
            blocks.append("\n".join(_describe(f"objects[{i}] {o.name}: {m.path}", f)))
        print("\n\n".join(blocks) if blocks else f"{path}: no mesh objects")
        return 0
    if suffix not in FORMATS:
        raise UserError(
            f"{path}: not a field file, mesh or scene; expected .npz, .toml or a mesh ({', '.join(FORMATS)})"
        )
    if args.band is not None and args.storage != "bricks":
        raise UserError(f"--band {args.band:g}: applies to --storage bricks only")
    resolution = 64 if args.resolution is None and args.cell is None else args.resolution
    f = get_field(
        path,
        resolution=resolution,
        cell=args.cell,
        border=args.border,
        precision=args.precision,
        storage=args.storage,
        band_cells=args.band,
        device=device,
    )
    print("\n".join(_describe(args.field, f)))
    return 0
