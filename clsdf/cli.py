"""The ``clsdf`` command line.

    clsdf render SCENE [-o OUT] [--width W --height H] [--device D] [--preset P] [--accel LEVEL]
                 [--set key=value ...]
                 [--aov NAME ...] [--profile] [--frames A:B  (-o out_####.png|exr or out.mp4)]
    clsdf info SCENE [--device D]       what the scene needs: primitives, stages, build options, buffers
    clsdf devices [--device D]          platforms and devices; '*' marks the one that would be used
    clsdf bake MESH -o FIELD.npz ...    bake a mesh into a distance field (see clsdf bake --help)
    clsdf view SCENE [--port P] [--host H] ...   an interactive view in the browser (prints the URL)

User mistakes print one line, ``clsdf: error: ...``, and exit with status 2; nothing is written.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from dataclasses import asdict

from .errors import UserError


def _settings(args, scene):
    from .settings import SPEC, Settings

    where = f"{scene.path}: [settings]" if scene.path else "scene [settings]"
    overrides = list(args.set or ())
    accel = getattr(args, "accel", None)
    if accel is not None:  # the setting accel.level, checked here so that the message names the option
        levels = SPEC["accel.level"].kind
        if accel not in levels:
            raise UserError(f"--accel {accel}: unknown level; expected one of: {', '.join(levels)}")
        overrides.append(f"accel.level={accel}")
    return Settings.build(
        preset=args.preset, scene_settings=scene.settings, overrides=overrides, scene_where=where
    )


def _cmd_render(args) -> int:
    from .image import check_output_path, write_image
    from .render import Renderer, output_aovs
    from .scene import Scene

    if args.frames is not None:  # a sequence: clsdf/sequence.py
        from .sequence import cli_render

        return cli_render(args, _settings)
    from .sequence import check_single_frame_arguments

    check_single_frame_arguments(args)  # --workers, --chunk, ... need --frames

    out = check_output_path(args.output)
    aovs = output_aovs(out, args.aov)
    scene = Scene.load(args.scene)
    settings = _settings(args, scene)
    display = None
    if args.display_server:  # tev (clsdf/view/tev.py): connect first, so a wrong address costs no render
        from .view.tev import TevStream

        display = TevStream(args.display_server, scene.path.stem if scene.path else "clsdf")
    r = Renderer(scene, device=args.device, settings=settings, width=args.width, height=args.height)
    frame = r.render(("color", *aovs))
    write_image(out, frame.color, {k: frame.aovs[k] for k in aovs})
    if display is not None:
        display.send(frame.color, {k: frame.aovs[k] for k in aovs})
        display.close()
    if args.profile:
        total = sum(frame.timings.values())
        print(f"device: {r.device.profile.name} ({r.device.profile.platform}), packet {r.features.pw}")
        for stage, ms in frame.timings.items():
            print(f"  {stage:12s} {ms:9.3f} ms")
        print(f"  {'total':12s} {total:9.3f} ms")
    print(f"wrote {out} ({frame.width}x{frame.height})")
    return 0


def _cmd_info(args) -> int:
    from .render import Renderer
    from .scene import Scene

    scene = Scene.load(args.scene)
    r = Renderer(
        scene, device=args.device, settings=_settings(args, scene), width=args.width, height=args.height
    )
    info = r.info()
    if args.build_log:
        from hostsched.program import CACHE

        logs = list(CACHE.logs)
        if args.json:
            print(json.dumps([{**asdict(x), "warnings": x.warning_count()} for x in logs], indent=2))
            return 0
        print(f"{len(logs)} programs built on {info['device']} (packet {info['packet']}); compiler output:")
        for rec in logs:
            print(rec.format(full=args.verbose))
        return 0
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"scene:      {scene.path}")
    print(f"device:     {info['device']} (packet {info['packet']})")
    print(f"objects:    {info['objects']}")
    print(f"primitives: {', '.join(info['primitives']) or '-'}")
    print(
        f"stages:     {', '.join(info['stages'])}"
        + (f" (dropped: {', '.join(info['dropped'])})" if info["dropped"] else "")
    )
    print(f"options:    {' '.join(info['build_options'])}")
    print(f"far plane:  {info['far']:.6g}")
    print("buffers:")
    for n, b in info["buffers"].items():
        print(f"  {n:10s} {b / 1024:10.1f} KiB")
    print(f"  {'total':10s} {info['total_bytes'] / 1024:10.1f} KiB (after aliasing)")
    if info["fields"]:
        print(
            f"mesh fields ({len(info['fields'])} objects, atlas {info['atlas_bytes'] / 2**20:.2f} MiB, each "
            "distinct field stored once):"
        )
        for fd in info["fields"]:
            d = "x".join(str(v) for v in fd["dims"])
            # a brick field's nodes are 8-bit codes whatever the atlas's half/float choice (clsdf/bricks.py)
            kind = "bricks, 8-bit" if fd["storage"] == "bricks" else fd["precision"]
            print(
                f"  {fd['object']:16s} {d:>12s}  cell {fd['cell']:.4g}  {kind}  {fd['bytes'] / 1024:.1f} KiB"
            )
    return 0


def _cmd_devices(args) -> int:
    from hostsched.device import DeviceError, DeviceInfo, decide, devices_table, list_devices, select_device

    if args.device:
        select_device(args.device)  # a spec that matches nothing is an error (exit 2), not an unmarked table
    if args.json:  # the recorded-description format that hostsched.device.DeviceInfo.from_dict reads
        out = []
        for pi, di, _plat, dev in list_devices():
            info = DeviceInfo.from_cl(dev)
            try:
                prof = {"profile": asdict(decide(info))}
            except DeviceError as exc:  # listed, but no form of the kernels would run there (the reason)
                prof = {"profile": None, "profile_error": str(exc)}
            out.append({"index": f"{pi}:{di}", **info.as_dict(), **prof})
        print(json.dumps({"devices": out}, indent=2))
        return 0
    print(devices_table(args.device, verbose=args.verbose))
    return 0


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", help="PLATFORM:DEVICE, gpu, cpu, or a name (pocl, oclgrind, nvidia, ...)")
    p.add_argument("--width", type=int, help="image width (overrides the scene's camera.resolution)")
    p.add_argument("--height", type=int, help="image height")
    p.add_argument("--preset", help="named settings: fast, balanced, reference")
    p.add_argument(
        "--accel",
        help="acceleration level (setting accel.level): naive, deferred, culled (default), "
        "undersampled, world, tight, perbox, hybrid",
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="a setting, e.g. trace.max_steps=128")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, like every other user error
        raise UserError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="clsdf", description="Deferred signed-distance-field renderer on OpenCL")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("render", help="render a scene to an image")
    p.add_argument("scene", help="scene file (TOML)")
    p.add_argument("-o", "--output", default="out.png", help="output image: .png .jpg .tif (8-bit) or .exr")
    p.add_argument(
        "--aov",
        action="append",
        help="extra EXR channel (repeatable): depth, normal, id, steps, shadow, ao, thickness, velocity",
    )
    p.add_argument("--profile", action="store_true", help="print per-stage times from OpenCL events")
    p.add_argument(
        "--display-server",
        metavar="HOST:PORT",
        help="also show the frame (colour and the --aov channels) in the tev viewer listening there",
    )
    p.add_argument(
        "--frames",
        metavar="A:B",
        help="render frames A to B (inclusive) of an animated scene to "
        "-o out_####.png|exr (# is the frame number; finished frames are skipped) or out.mp4",
    )
    from .sequence import add_distributed_arguments  # --workers, --scheduler, --chunk, ...: clsdf/dist/

    add_distributed_arguments(p)
    _add_common(p)
    p.set_defaults(func=_cmd_render)
    p = sub.add_parser("info", help="what a scene needs: primitives, stages, build options, buffers")
    p.add_argument("scene")
    p.add_argument("--json", action="store_true")
    p.add_argument(
        "--build-log",
        action="store_true",
        help="build the scene's programs and show what the compiler said for each (builds print nothing)",
    )
    p.add_argument("--verbose", "-v", action="store_true", help="with --build-log: every program's whole log")
    _add_common(p)
    p.set_defaults(func=_cmd_info)
    p = sub.add_parser("devices", help="list OpenCL platforms and devices")
    p.add_argument("--device", help="mark the device this spec selects")
    p.add_argument("--verbose", "-v", action="store_true", help="add each device's profile and its reasons")
    p.add_argument("--json", action="store_true", help="what each device reports, and its profile, as JSON")
    p.set_defaults(func=_cmd_devices)
    for mod in ("clsdf.bake_cmd", "clsdf.measure_cmd", "clsdf.view.cli"):
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        m.register(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    from hostsched.device import DeviceError
    from hostsched.program import BuildError

    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except (UserError, DeviceError) as exc:
        msg = " ".join(str(exc).split("\n"))
        # A name from the user may hold control characters (str.splitlines breaks at \x1c-\x1e, \x85,
        # \u2028): escape them so the message stays one line.
        msg = "".join(c if c.isprintable() else repr(c)[1:-1] for c in msg)
        print(f"clsdf: error: {msg}", file=sys.stderr)
        return 2
    except BuildError as exc:
        print(f"clsdf: kernel build failed (a bug: please report it with this log):\n{exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("clsdf: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
