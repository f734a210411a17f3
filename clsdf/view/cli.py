"""``clsdf view SCENE``: serve an interactive view of a scene to a browser (see clsdf/view/server.py)."""

from __future__ import annotations

import asyncio
import sys

from clsdf.errors import UserError


def register(sub) -> None:
    """Add ``view`` to the ``clsdf`` command line."""
    from clsdf.cli import _add_common

    p = sub.add_parser("view", help="an interactive view of a scene in the browser (prints the URL)")
    p.add_argument("scene", help="scene file (TOML); saving it re-renders")
    p.add_argument(
        "--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)"
    )
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0 picks a free one)")
    p.add_argument(
        "--moving-divisor",
        type=int,
        default=1,
        choices=(1, 2, 4),
        help="while the camera moves, render at 1/N of the size to keep the rate up (default 1: never)",
    )
    _add_common(p)
    p.set_defaults(func=_cmd_view)


def _overrides(args) -> dict:
    out = {}
    for o in args.set or ():
        if "=" not in o:
            raise UserError(f"--set {o!r}: expected key=value, e.g. --set trace.max_steps=128")
        k, v = o.split("=", 1)
        out[k.strip()] = v.strip()
    if args.accel is not None:
        from clsdf.settings import SPEC

        levels = SPEC["accel.level"].kind
        if args.accel not in levels:
            raise UserError(f"--accel {args.accel}: unknown level; expected one of: {', '.join(levels)}")
        out["accel.level"] = args.accel
    return out


def _cmd_view(args) -> int:
    try:
        from .server import Viewer, serve
        from .session import Options
    except ImportError as exc:  # aiohttp and pillow are the view extra
        raise UserError(
            f"clsdf view needs the view extra ({exc.name} is missing): pip install 'clsdf[view]'"
        ) from None
    if not 0 <= args.port <= 65535:
        raise UserError(f"--port {args.port}: expected 0 to 65535")
    options = Options(
        device=args.device,
        preset=args.preset,
        overrides=_overrides(args),
        width=args.width,
        height=args.height,
        moving_divisor=args.moving_divisor,
    )
    viewer = Viewer(args.scene, options)

    def ready(url: str) -> None:
        print(f"clsdf view: {args.scene} at {url}", flush=True)

    try:
        asyncio.run(serve(viewer, args.host, args.port, ready))
    except KeyboardInterrupt:  # Ctrl-C is how a view ends: the server has closed every page and the renderer
        print("clsdf view: stopped", file=sys.stderr)
    return 0
