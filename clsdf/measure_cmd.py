"""Measuring commands: error against references, per-stage profiles, and a search for the fastest settings.

clsdf compare A B [--max-error METRIC=VALUE ...] [--heatmap OUT.png] [--json] [--footprint RAD]
    A is the reference, B the test: two images of one size (PNG, JPEG, TIFF or EXR). Prints PSNR and FLIP
    (on sRGB values: EXR colour is encoded first) and, when both are EXRs with AOV channels, depth (relative,
    and in pixel footprints where the EXR carries ``clsdf:footprint``), normal angle, ID mismatch and
    silhouette; writes FLIP's per-pixel error as a heat map (default: B's name with ``_err.png``). With
    budgets (clsdf/gate.py) it exits 1 when one is exceeded, naming each on one line; ``--json`` gives the
    metrics and the verdict as data.
clsdf render SCENE ... --compare-reference
    also renders the reference (the ``reference`` preset with float fields at twice the resolution) and the
    exact ray-intersection G-buffer, and prints the frame's error against both.
clsdf profile SCENE [--frames N] [--trace OUT.json] [--json [FILE.json]] [--baseline BASE.json]
              [--max-slowdown 1.10] [--ab OTHER_CHECKOUT]
    per-stage device times (median over N frames, from OpenCL event timestamps), field samples per pixel
    and memory per buffer; ``--trace`` writes every enqueue as a Chrome/Perfetto trace; ``--json FILE``
    records every frame's stage times, ``--baseline`` gates on such a record and ``--ab`` on another
    checkout run now, interleaved (exit 1 when a stage is slower beyond the threshold and the noise:
    clsdf/perfgate.py states the statistic).
clsdf tune SCENE --max-error METRIC=VALUE [...] [--evals N]
    the fastest settings found whose error on this scene stays within every budget, printed as ``--set``
    options. Metrics: see ``clsdf.metrics.METRICS`` (``psnr`` is a lower bound, in dB; the rest upper).
"""

from __future__ import annotations

import contextlib
import json
import math
import statistics
from pathlib import Path

from . import metrics, perfgate
from .errors import UserError
from .measure import Refs, measure, mesh_cell, references, srgb, within

DEFAULT_SLOWDOWN = 1.10

# ---- the commands ------------------------------------------------------------------------------------------


def _cmd_compare(args) -> int:
    from . import gate
    from .image import check_output_path, write_image

    a_path, b_path = Path(args.reference), Path(args.test)
    budgets = gate.parse_budgets(args.max_error or [])
    if args.footprint is not None and not (math.isfinite(args.footprint) and args.footprint > 0):
        raise UserError(f"--footprint {args.footprint}: expected radians per pixel, a number above 0")
    a = gate.read_images(a_path)
    b = gate.read_images(b_path)
    if a.color.shape[:2] != b.color.shape[:2]:
        raise UserError(
            f"{b_path}: {b.color.shape[1]}x{b.color.shape[0]} pixels but {a_path} has "
            f"{a.color.shape[1]}x{a.color.shape[0]}; expected images of one size"
        )
    if args.footprint is not None:
        b.footprint = args.footprint
    heat = check_output_path(args.heatmap or b_path.with_name(b_path.stem + "_err.png"))
    m, fmap = gate.measure(b, a)
    checks = gate.check_budgets(m, budgets, where="--max-error ")
    write_image(heat, metrics.heatmap(fmap, vmax=1.0))
    if args.json:
        rep = gate.report(m, checks, reference=str(a_path), test=str(b_path), heatmap=str(heat))
        print(json.dumps(rep, indent=2))
    else:
        print(f"{b_path} against {a_path}:")
        print(metrics.format_metrics(m))
        print(f"wrote {heat} (FLIP error, black 0 to white 1)")
        if checks:
            print(gate.verdict_line(checks))
    return 0 if all(c.ok for c in checks) else 1


def _compare_reference(args, render_cmd) -> int:
    """``clsdf render --compare-reference``: the render, then its error against the references."""
    if not args.compare_reference:
        return render_cmd(args)
    from .cli import _settings
    from .image import check_output_path, write_image
    from .render import Renderer, output_aovs
    from .scene import Scene

    out = check_output_path(args.output)
    aovs = output_aovs(out, args.aov)
    scene = Scene.load(args.scene)
    settings = _settings(args, scene)
    r = Renderer(scene, device=args.device, settings=settings, width=args.width, height=args.height)
    refs = references(scene, settings, args.width, args.height, r.device)
    f = r.render(("color", "depth", "normal", "id", "steps"))
    write_image(out, f.color, {k: f.aovs[k] for k in aovs})
    m = metrics.geometry_metrics(f.aovs, refs.geometry.aovs(), refs.footprint, mesh_cell(r))
    m.update(metrics.image_metrics(srgb(f.color), refs.image))
    print(f"wrote {out} ({f.width}x{f.height}); {sum(f.timings.values()):.3f} ms on the device")
    print("error against the exact G-buffer and the reference preset's image:")
    print(metrics.format_metrics(m))
    return 0


def _cmd_profile(args) -> int:
    from .cli import _settings
    from .render import Renderer
    from .scene import Scene

    trace = Path(args.trace) if args.trace else None
    if trace is not None:
        parent = trace.parent if str(trace.parent) else Path(".")
        if trace.suffix.lower() != ".json":
            raise UserError(f"--trace {trace}: expected a .json file name")
        if not parent.is_dir():
            raise UserError(f"--trace {trace}: directory '{parent}' does not exist")
    if args.frames < 1:
        raise UserError(f"--frames {args.frames}: expected at least 1")
    if args.ab:
        from .ab import cmd_profile_ab

        return cmd_profile_ab(args)
    json_file = perfgate.check_json_path(args.json) if args.json not in (None, "-") else None
    base = perfgate.load_profile(args.baseline) if args.baseline else None
    slowdown = perfgate.check_slowdown(args.max_slowdown)
    if args.max_slowdown != DEFAULT_SLOWDOWN and base is None:
        raise UserError("--max-slowdown: only with --baseline BASE.json or --ab OTHER_CHECKOUT")
    scene = Scene.load(args.scene)
    r = Renderer(
        scene, device=args.device, settings=_settings(args, scene), width=args.width, height=args.height
    )
    r.render(("color", "steps"))  # warm-up
    r.profiler.reset()
    steps = []
    for _ in range(args.frames):
        f = r.render(("color", "steps", "depth"))
        steps.append(float(f.aovs["steps"].mean()))
    info = r.info()
    n = len(scene.objects)
    # Estimate: in the deferred tracer every step evaluates every object (the culled level evaluates a tile's
    # list, so this is its upper bound); shadow, AO and normal samples are not counted.
    spp = statistics.median(steps) * n
    buffers = dict(info["buffers"])
    if info["atlas_bytes"]:
        buffers["field atlas"] = info["atlas_bytes"]
    buffers.update(info["stage_bytes"])
    result = {
        "device": info["device"],
        "packet": info["packet"],
        "width": r.width,
        "height": r.height,
        "frames": args.frames,
        "stages": r.profiler.to_json()["stages"],
        "steps_per_pixel": statistics.median(steps),
        "objects": n,
        "field_samples_per_pixel_estimate": spp,
        "buffers": buffers,
        "format": perfgate.FORMAT,
        "scene": str(scene.path),
        "frame_ms": r.profiler.frames(),
    }
    rows = []
    if base is not None:
        perfgate.check_comparable(base, result, args.baseline)
        rows = perfgate.compare(base["frame_ms"], result["frame_ms"], slowdown)
        result["gate"] = perfgate.gate_json(rows, slowdown)
    status = 1 if any(x.slower for x in rows) else 0
    if trace is not None:
        r.profiler.write_chrome_trace(trace)
    if json_file is not None:
        perfgate.write_json(json_file, result)
    if args.json == "-":
        print(json.dumps(result, indent=2))
        return status
    print(
        f"{scene.path}: {r.width}x{r.height}, {info['device']}, packet {info['packet']}, "
        f"accel {r.accel_level}"
    )
    print(r.profiler.table())
    print(f"primary steps per pixel: {result['steps_per_pixel']:.2f} (median over frames of the mean)")
    print(
        f"field samples per pixel: {spp:.1f} (estimate: steps x {n} objects, each step evaluating every "
        "object; normal, shadow and AO samples not counted)"
    )
    print("memory:")
    for k, b in buffers.items():
        print(f"  {k:12s} {b / 1024:10.1f} KiB")
    total = info["total_bytes"] + info["atlas_bytes"] + sum(info["stage_bytes"].values())
    print(f"  {'total':12s} {total / 1024:10.1f} KiB (after aliasing)")
    if trace is not None:
        print(f"wrote {trace} (open in https://ui.perfetto.dev or chrome://tracing)")
    if json_file is not None:
        print(f"wrote {json_file} ({args.frames} frames; compare a later run with --baseline {json_file})")
    if base is not None:
        print(f"against {args.baseline} ({perfgate.statistic(False)}):")
        print(perfgate.table(rows, "base", "this"))
        print(perfgate.verdict_line(rows, slowdown))
    return status


# The knobs tune walks, each from its most accurate value to its cheapest; the defaults are in the lists.
TUNE_SPACE: dict[str, list] = {
    "trace.max_steps": [250, 160, 112, 80, 56],
    "trace.hit_epsilon": [0.5, 0.75, 1.0, 1.5, 2.0],
    "trace.relax": [1.0, 1.2, 1.4],
    "shadow.divisor": [1, 2, 4],
    "shadow.max_steps": [64, 48, 32, 16],
    "ao.divisor": [1, 2, 4],
    "ao.taps": [4, 3, 2],
    "ao.dirs": [5, 3],
}


def _budget(items: list[str]) -> dict[str, float]:
    from .gate import parse_budgets

    return parse_budgets(items)


def tune(
    scene,
    budget: dict[str, float],
    width: int | None,
    height: int | None,
    device=None,
    evals: int = 24,
    frames: int = 3,
    log=print,
    mapper=None,
) -> tuple[dict, dict, list[dict]]:
    """Greedy search of :data:`TUNE_SPACE` from the defaults (or the ``reference`` preset when the defaults
    miss the budget): at each round every knob moves one value cheaper, and the fastest candidate that stays
    within ``budget`` is taken if it saves at least 3 %; it ends when none does or after ``evals``
    measurements.

    ``mapper(base, refs)``, if given, returns a function that measures a list of settings elsewhere (Dask
    workers: :func:`clsdf.dist.sweep.tune_mapper`), each as a ratio ``x_default`` to the defaults timed on
    the same worker; those times are put on this process's scale (``x_default`` times the defaults' ms here).

    Returns (best settings diff, its measurement, every measurement as {"settings", "ms", metrics...}).
    """
    from .settings import PRESETS, Settings

    base = Settings.build(scene_settings=scene.settings)
    refs = references(scene, base, width, height, device)
    history: list[dict] = []

    def run(vals: dict, m: dict | None = None) -> dict:
        if m is None:
            m = measure(scene, Settings({**dict(base), **vals}), width, height, refs, device, frames)
        history.append({"settings": dict(vals), **{k: v for k, v in m.items() if k != "steps"}})
        log(f"  {m['ms']:8.2f} ms  {'ok ' if within(m, budget) else 'no '} {_fmt_set(vals) or '(defaults)'}")
        return m

    remote = None if mapper is None else mapper(base, refs)

    def run_all(batch: list[dict]) -> list[dict]:
        if remote is None:
            return [run(c) for c in batch]
        ms = remote([Settings({**dict(base), **c}) for c in batch])
        for m in ms:  # the same-worker ratio, on the scale of the defaults timed here
            m["ms"] = m["x_default"] * history[0]["ms"]
        return [run(c, m) for c, m in zip(batch, ms, strict=True)]

    cur: dict = {}
    best = run(cur)
    if not within(best, budget):
        cur = dict(PRESETS["reference"])
        best = run(cur)
        if not within(best, budget):
            raise UserError(
                f"{scene.path}: even the reference preset misses the budget "
                f"({', '.join(f'{k} = {best[k]:.4g}' for k in budget)})"
            )
    while len(history) < evals:
        cands = []
        for k, vals in TUNE_SPACE.items():
            v = cur.get(k, base[k])
            nxt = next((x for x in vals if _cheaper(k, x, v, vals)), None)
            if nxt is not None:
                cands.append({**cur, k: nxt})
        found = None
        batch = cands[: max(0, evals - len(history))]
        for c, m in zip(batch, run_all(batch), strict=True):
            if (
                within(m, budget)
                and m["ms"] < 0.97 * best["ms"]
                and (found is None or m["ms"] < found[1]["ms"])
            ):
                found = (c, m)
        if found is None:
            break
        cur, best = found
    return cur, best, history


def _cheaper(k: str, x, v, vals: list) -> bool:
    """Whether ``x`` comes after the current value ``v`` in the knob's list (v may be off the list)."""
    if v in vals:
        return vals.index(x) == vals.index(v) + 1
    # Off the list (a preset's value): the first listed value cheaper than it, by the list's direction.
    inc = vals[-1] > vals[0]
    return (x > v) if inc else (x < v)


def _fmt_set(vals: dict) -> str:
    return " ".join(f"--set {k}={v}" for k, v in sorted(vals.items()))


def _cmd_tune(args) -> int:
    from .scene import Scene

    budget = _budget(args.max_error or [])
    if not budget:
        raise UserError("tune: give at least one --max-error METRIC=VALUE, e.g. --max-error depth_px_p99=2")
    scene = Scene.load(args.scene)
    goals = [f"{k} {'<=' if metrics.METRICS[k][1] else '>='} {v:g}" for k, v in budget.items()]
    print(f"tuning {scene.path} for {', '.join(goals)}:")
    with contextlib.ExitStack() as stack:
        mapper = None
        if getattr(args, "workers", None) is not None or getattr(args, "scheduler", None) is not None:
            from .dist.cluster import open_client
            from .dist.sweep import tune_mapper

            client = stack.enter_context(open_client(args.workers, args.scheduler, args.device))
            mapper = tune_mapper(client, scene, args.width, args.height, args.frames)
        cur, best, hist = tune(
            scene, budget, args.width, args.height, args.device, args.evals, args.frames, mapper=mapper
        )
    print(
        f"fastest within the budget: {best['ms']:.2f} ms ({hist[0]['ms']:.2f} ms with the defaults), "
        + ", ".join(f"{k} = {best[k]:.4g}" for k in budget)
    )
    print(_fmt_set(cur) or "(the defaults)")
    return 0


def register(sub) -> None:
    """Add ``compare``, ``profile`` and ``tune``, and ``--compare-reference`` to ``render``."""
    from .cli import _add_common

    p = sub.add_parser("compare", help="error of one image against a reference image (PSNR, FLIP, AOVs)")
    p.add_argument("reference", help="the reference image (PNG, JPEG, TIFF, EXR)")
    p.add_argument("test", help="the image to measure")
    p.add_argument("--heatmap", help="where to write the error heat map (default: TEST_err.png beside TEST)")
    p.add_argument(
        "--max-error",
        action="append",
        metavar="METRIC=VALUE",
        help="a budget (repeatable): exit 1 when it is exceeded (psnr: when below it); metrics: "
        f"{', '.join(metrics.METRICS)}",
    )
    p.add_argument(
        "--footprint",
        type=float,
        help="radians per pixel, for depth_px_* between EXRs that lack the clsdf:footprint attribute",
    )
    p.add_argument("--json", action="store_true", help="print the metrics and the verdict as JSON")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("profile", help="per-stage times, field samples per pixel, memory per buffer")
    p.add_argument("scene")
    p.add_argument("--frames", type=int, default=10, help="frames to time after one warm-up (default 10)")
    p.add_argument("--trace", help="write a Chrome/Perfetto trace of every enqueue to this .json file")
    p.add_argument(
        "--json",
        nargs="?",
        const="-",
        metavar="FILE",
        help="write the profile (with every frame's stage times) to FILE.json, or print it when no FILE",
    )
    p.add_argument("--baseline", metavar="BASE.json", help="gate on a profile recorded with --json BASE.json")
    p.add_argument(
        "--max-slowdown",
        type=float,
        default=DEFAULT_SLOWDOWN,
        help="with --baseline or --ab: exit 1 when a stage's median ratio and its whole 95%% bootstrap "
        f"interval exceed this (default {DEFAULT_SLOWDOWN})",
    )
    p.add_argument(
        "--ab",
        metavar="CHECKOUT",
        help="time another checkout's build (A) and this one (B) interleaved frame by frame on one device",
    )
    _add_common(p)
    p.set_defaults(func=_cmd_profile)

    p = sub.add_parser("tune", help="the fastest settings within an error budget, as --set options")
    p.add_argument("scene")
    p.add_argument(
        "--max-error",
        action="append",
        metavar="METRIC=VALUE",
        help=f"an error budget (repeatable); metrics: {', '.join(metrics.METRICS)}",
    )
    p.add_argument("--evals", type=int, default=24, help="most settings to measure (default 24)")
    p.add_argument("--frames", type=int, default=3, help="timed frames per setting (default 3)")
    p.add_argument("--device", help="PLATFORM:DEVICE, gpu, cpu, or a name")
    p.add_argument("--width", type=int, help="image width (default: the scene's)")
    p.add_argument("--height", type=int, help="image height")
    w = p.add_mutually_exclusive_group()  # clsdf/dist/sweep.py
    w.add_argument("--workers", type=int, metavar="N", help="measure on a local Dask cluster of N workers")
    w.add_argument("--scheduler", metavar="ADDR", help="measure on the Dask cluster at tcp://HOST:PORT")
    p.set_defaults(func=_cmd_tune)

    render = sub.choices.get("render")
    if render is not None:
        render.add_argument(
            "--compare-reference",
            action="store_true",
            help="also render the reference and print this frame's error against it",
        )
        from . import check_cmd

        check_cmd.register_render(render)
        inner = render.get_default("func")
        render.set_defaults(
            func=lambda args: check_cmd.check_render(args, lambda a: _compare_reference(a, inner))
        )


__all__ = ["Refs", "TUNE_SPACE", "measure", "references", "register", "tune", "within"]
