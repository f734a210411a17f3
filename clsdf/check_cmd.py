"""``clsdf render SCENE --check GOLDEN --max-error METRIC=VALUE ...``: render, then gate the frame on a golden.

    clsdf render SCENE --check GOLDEN.exr --max-error flip=0.02 [--max-error depth_px_p99=1 ...]
                 [--artifacts DIR] [--json] [-o OUT] [--width W --height H --set ... as render]
    clsdf render SCENE --check GOLDEN.exr --update-golden

Exit status 0 when every budget holds, 1 when one does not (one line names each failed metric, its value and
its budget; the rendered frame and FLIP's heat map are left as ``GOLDEN-STEM_actual.EXT`` and
``GOLDEN-STEM_err.png`` in ``--artifacts`` (default: beside the golden) for CI to keep), 2 for a user mistake
(a missing golden, an unknown metric, a budget these images cannot give). ``--update-golden`` writes the
golden instead (EXR: colour, depth, normal, id and the pixel footprint; PNG: colour), atomically: a
temporary name beside it, renamed when complete, so an interrupted update leaves the old golden in place.
"""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path

from . import gate, metrics
from .errors import UserError


def _terminate(signum, frame):  # SIGTERM as an exception, so the temporary file is removed on the way out
    raise SystemExit(128 + signum)


def check_render(args, inner) -> int:
    """The ``render`` command with ``--check``; other renders go to ``inner`` (with ``-o`` defaulted)."""
    if args.check is None:
        for flag, v in (
            ("--update-golden", args.update_golden),
            ("--max-error", args.max_error),
            ("--artifacts", args.artifacts),
            ("--json", args.json),
        ):
            if v:
                raise UserError(f"{flag}: only with --check GOLDEN")
        if args.output is None:
            args.output = "out.png"
        return inner(args)
    for flag, v in (("--frames", args.frames), ("--compare-reference", args.compare_reference)):
        if v:
            raise UserError(f"{flag}: not with --check (it checks one frame)")
    old = signal.signal(signal.SIGTERM, _terminate) if args.update_golden else None
    try:
        return _check(args)
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def _check(args) -> int:
    from .cli import _settings
    from .image import FORMATS, check_output_path, write_image
    from .render import AOVS, Renderer
    from .scene import Scene

    golden = Path(args.check)
    if golden.suffix.lower() not in FORMATS:
        check_output_path(golden)  # names the valid extensions
    budgets = gate.parse_budgets(args.max_error or [])
    if args.update_golden:
        if budgets:
            raise UserError("--update-golden writes the golden; --max-error is for checking against it")
        check_output_path(golden)
    else:
        if not golden.is_file():
            raise UserError(
                f"--check {golden}: no such golden image; write it with: clsdf render {args.scene} "
                f"--check {golden} --update-golden"
            )
        if not budgets:
            raise UserError("--check: give at least one budget, e.g. --max-error flip=0.02")
    artifacts = Path(args.artifacts) if args.artifacts else None
    if artifacts is not None and artifacts.exists() and not artifacts.is_dir():
        raise UserError(f"--artifacts {artifacts}: not a directory")
    out = check_output_path(args.output) if args.output else None
    aovs = tuple(args.aov or ())
    for a in aovs:
        if a not in AOVS or a == "color":
            raise UserError(
                f"--aov {a}: unknown AOV; expected one of: {', '.join(x for x in AOVS if x != 'color')}"
            )
    if aovs and out is not None and out.suffix.lower() != ".exr":
        raise UserError(
            f"{out}: AOVs ({', '.join(aovs)}) need an .exr output; 8-bit formats hold colour only"
        )
    scene = Scene.load(args.scene)
    r = Renderer(
        scene, device=args.device, settings=_settings(args, scene), width=args.width, height=args.height
    )
    # Golden reads before the render: a corrupt golden is the user's to fix, and costs no frame.
    want = None if args.update_golden else gate.read_images(golden)
    frame = r.render(tuple(dict.fromkeys(("color", *gate.GOLDEN_AOVS, *aovs))))
    footprint = r.camera().footprint
    if out is not None:
        write_image(out, frame.color, {k: frame.aovs[k] for k in aovs})
    if args.update_golden:
        gate.write_golden(golden, frame, footprint)
        held = "colour, depth, normal, id, footprint" if golden.suffix.lower() == ".exr" else "colour"
        print(f"wrote {golden} ({frame.width}x{frame.height}; {held})")
        return 0
    what = f"{args.scene} {frame.width}x{frame.height} against {golden}"
    actual, heat = gate.artifact_paths(golden, artifacts)
    h, w = want.color.shape[:2]
    if (h, w) != (frame.height, frame.width):
        _mkdir(artifacts)
        gate.write_golden(actual, frame, footprint)
        msg = (
            f"FAIL: {golden} is {w}x{h}, this render {frame.width}x{frame.height} (wrote {actual}); "
            "if the change is intended, rewrite the golden with --update-golden"
        )
        if args.json:
            print(json.dumps({"ok": False, "failed": ["size"], "message": msg}, indent=2))
        else:
            print(f"{what}: {msg}")
        return 1
    m, fmap = gate.measure(gate.frame_images(frame, footprint), want)
    checks = gate.check_budgets(m, budgets, where=f"--check {golden}: --max-error ")
    ok = all(c.ok for c in checks)
    if not ok:
        _mkdir(artifacts)
        gate.write_golden(actual, frame, footprint)
        write_image(heat, metrics.heatmap(fmap, vmax=1.0))
    if args.json:
        extra = {"scene": str(args.scene), "golden": str(golden)}
        if not ok:
            extra.update(actual=str(actual), heatmap=str(heat))
        print(json.dumps(gate.report(m, checks, **extra), indent=2))
    else:
        print(f"{what}: {gate.verdict_line(checks)}")
        if not ok:
            print(f"wrote {actual} (this render) and {heat} (FLIP error); if the change is intended, look at")
            print(
                f"them, then rewrite the golden: clsdf render {args.scene} --check {golden} --update-golden"
            )
    sys.stdout.flush()
    return 0 if ok else 1


def _mkdir(d: Path | None) -> None:
    if d is not None:  # a CI job names a fresh folder to upload; it exists only once there is something in it
        d.mkdir(parents=True, exist_ok=True)


def register_render(render) -> None:
    """Add ``--check``, ``--update-golden``, ``--max-error``, ``--artifacts`` and ``--json`` to ``render``."""
    render.add_argument("--check", metavar="GOLDEN", help="render, then gate the frame on this golden image")
    render.add_argument(
        "--update-golden",
        action="store_true",
        help="with --check: rewrite the golden image (atomically) instead of checking",
    )
    render.add_argument(
        "--max-error",
        action="append",
        metavar="METRIC=VALUE",
        help=f"with --check: a budget (repeatable); metrics: {', '.join(metrics.METRICS)}",
    )
    render.add_argument(
        "--artifacts",
        metavar="DIR",
        help="with --check: where a failed check leaves the render and heat map (made if missing; default: beside the golden)",
    )
    render.add_argument("--json", action="store_true", help="with --check: print the verdict as JSON")
    # -o is written only when given: a check renders for the verdict, not for a file in the working directory.
    render.set_defaults(output=None)
