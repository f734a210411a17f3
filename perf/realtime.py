"""The room in real time: ms per frame per accel level and implementation, and whether the errors hold.

    python -m perf.realtime [--size 640x360] [--levels culled,undersampled,world,tight,perbox,hybrid]
                            [--device pocl --device intel] [--packets native,1,16] [--rounds 9]
                            [--error-size 320x180] [--preset P ...] [--set KEY=VALUE ...] [--json PATH]
                            [--quick]

Issue 14's target: ``scenes/room.toml`` at 640x360 with every effect at its default in at most 33 ms per frame
(30 fps) at the fastest level whose errors stay within ``balanced``'s bounds (``clsdf.settings.PRESET_BOUNDS``).
Every row (implementation x packet form x level) renders one frame per round, rows interleaved in each round
so that all see the same machine state; the figure is the median over rounds of the frame's device time
(the sum of its stages' OpenCL event times, readback excluded), with the per-stage medians. The errors are
measured once per (implementation, level) at ``--error-size`` (the presets table's size) against the exact
G-buffer and the reference image (``clsdf.measure.measure``), and checked with ``within``; ``id_mismatch`` is
the tie-aware count the bounds were measured with (``perf.tradeoff.id_wrong``; the plain count, which coplanar
faces fail at every level, is kept as ``id_mismatch_ties``).

``--packets`` lists the kernel forms per implementation: ``native`` (the device profile's width), or a width.
``--preset`` (repeatable) adds rows per preset, each measured against ``balanced``'s bounds too (the target
is met only by the defaults; the others show what a user could choose), and ``--set`` applies to every row.
Times are comparable within one run only; the JSON records the device, the CPU and the commit.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

from clsdf.errors import UserError
from clsdf.scene import Scene
from clsdf.settings import PRESET_BOUNDS, Settings
from hostsched.device import DeviceError, shared_device
from perf import round_order

REPO = Path(__file__).resolve().parent.parent
ROOM = REPO / "scenes" / "room.toml"
LEVELS = ("culled", "undersampled", "world", "tight", "perbox", "hybrid")


def _cpu() -> str:
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                return ln.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size {text!r}: expected WxH, e.g. 640x360") from None
    return w, h


def _frame_ms(f) -> float:
    return float(sum(v for k, v in f.timings.items() if k != "readback"))


def _id_wrong(scene, st, w: int, h: int, refs, dev) -> float:
    """The tie-aware ID error of one frame at (w, h) (``perf.tradeoff.id_wrong``, as PRESET_BOUNDS counts it)."""
    from clsdf.render import Renderer
    from perf.tradeoff import id_wrong

    r = Renderer(scene, device=dev, settings=st, width=w, height=h)
    f = r.render(("depth", "id"))
    return id_wrong(f.aovs["id"], f.aovs["depth"], refs, scene, r)


def _settings(scene, level: str, preset: str | None, sets: list[str]) -> Settings:
    """The settings of one row: the scene's, the preset's (None: the defaults), ``--set``, then the level."""
    return Settings.build(
        preset=preset, scene_settings=scene.settings, overrides=[*sets, f"accel.level={level}"]
    )


def run(args) -> dict:
    from clsdf.measure import measure, references, within
    from clsdf.render import Renderer

    w, h = _size(args.size)
    ew, eh = _size(args.error_size)
    scene = Scene.load(ROOM)
    rows = []
    for spec in args.device:
        for form in args.packets.split(","):
            packet = None if form == "native" else int(form)
            try:
                dev = shared_device(spec, packet=packet)
            except DeviceError as exc:
                rows.append({"device": spec, "packet": form, "skipped": str(exc)})
                continue
            for level in args.levels.split(","):
                for preset in args.preset:
                    st = _settings(scene, level, preset, args.set)
                    r = Renderer(scene, device=dev, settings=st, width=w, height=h)
                    r.render(("color",))  # warm-up: first-use costs are not the level's
                    rows.append(
                        {
                            "device": spec,
                            "impl": dev.profile.impl,
                            "packet": dev.profile.packet,
                            "level": level,
                            "preset": preset or "defaults",
                            "renderer": r,
                            "ms": [],
                            "stages": {},
                        }
                    )
    live = [r for r in rows if "renderer" in r]
    for k in range(args.rounds):
        for row in round_order(live, k):
            f = row["renderer"].render(("color",))  # the frame a user sees: no AOV stage on request
            row["ms"].append(_frame_ms(f))
            for k, v in f.timings.items():
                row["stages"].setdefault(k, []).append(v)
    bounds = PRESET_BOUNDS["balanced"]
    errors: dict[tuple, dict] = {}
    if not args.no_errors:
        refs = references(scene, Settings.build(scene_settings=scene.settings), ew, eh)
        for row in live:
            key = (row["device"], row["level"], row["preset"])
            if key in errors:
                continue
            dev = row["renderer"].device
            st = row["renderer"].settings
            m = measure(scene, st, ew, eh, refs, device=dev, frames=1)
            # PRESET_BOUNDS' id_mismatch is the tie-aware count (perf.tradeoff.id_wrong), which a scene whose
            # objects tie (a floor on another's face: the room's until 2026-12-22) needs: the plain count fails
            # every level alike there
            m["id_mismatch_ties"] = m["id_mismatch"]
            m["id_mismatch"] = _id_wrong(scene, st, ew, eh, refs, dev)
            errors[key] = {k: m[k] for k in (*bounds, "id_mismatch_ties") if k in m}
            errors[key]["within_balanced"] = within(m, bounds)
    out = []
    for row in rows:
        if "renderer" not in row:
            out.append(row)
            continue
        e = errors.get((row["device"], row["level"], row["preset"]), {})
        out.append(
            {
                "device": row["device"],
                "device_name": f"{row['renderer'].device.profile.name} ({row['renderer'].device.profile.platform})",
                # What its compiler targets where that is not the CPU's own (PoCL's LLVM CPU, or Intel's
                # CL_CONFIG_CPU_TARGET_ARCH): the ISA a row's figures are for.
                "target_isa": list(row["renderer"].device.info.target_isa),
                "target_cpu": row["renderer"].device.info.target_cpu,
                "impl": row["impl"],
                "packet": row["packet"],
                "level": row["level"],
                "preset": row["preset"],
                "ms": statistics.median(row["ms"]),
                "ms_all": row["ms"],
                "stages": {k: statistics.median(v) for k, v in row["stages"].items()},
                "errors": e,
            }
        )
    return {
        "scene": str(ROOM.relative_to(REPO)),
        "size": [w, h],
        "error_size": [ew, eh],
        "rounds": args.rounds,
        "cpu": _cpu(),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "commit": _git_state(),
        "bounds": bounds,
        "set": list(args.set),
        "rows": out,
    }


def _git_state() -> str:
    from perf.trace_bench import git_state

    return git_state()


def table(res: dict) -> str:
    stages = sorted({k for r in res["rows"] if "stages" in r for k in r["stages"] if k != "readback"})
    head = ["impl", "packet", "level", "preset", "ms"] + stages + ["within balanced"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in res["rows"]:
        if "skipped" in r:
            lines.append(f"| {r['device']} | {r['packet']} | skipped: {r['skipped']} |")
            continue
        wb = r["errors"].get("within_balanced")
        cells = [r["impl"], str(r["packet"]), r["level"], r.get("preset", "defaults"), f"{r['ms']:.1f}"]
        cells += [f"{r['stages'].get(s, 0.0):.1f}" for s in stages]
        cells.append("-" if wb is None else ("yes" if wb else "no"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.realtime", description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", default="640x360")
    ap.add_argument("--error-size", default="320x180")
    ap.add_argument("--levels", default=",".join(LEVELS))
    ap.add_argument("--device", action="append", help="repeatable; default: pocl, and intel where installed")
    ap.add_argument("--packets", default="native", help="comma-separated: native or widths (1, 4, 8, 16)")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument(
        "--preset",
        action="append",
        help="repeatable: rows per preset (fast, balanced, reference); default: the defaults",
    )
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE for every row (repeatable)")
    ap.add_argument("--no-errors", action="store_true", help="timings only")
    ap.add_argument("--quick", action="store_true", help="160x90, 3 rounds, culled and tight, no errors")
    ap.add_argument("--json", default=str(REPO / "perf" / "results" / "realtime.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.size, args.rounds, args.levels, args.no_errors = "160x90", 3, "culled,tight", True
    if not args.device:
        args.device = ["pocl", "intel"]
    args.preset = args.preset or [None]
    bad = [lv for lv in args.levels.split(",") if lv not in LEVELS + ("naive", "deferred")]
    if bad:
        print(
            f"perf.realtime: --levels: unknown level {bad[0]!r}; expected {', '.join(LEVELS)}",
            file=sys.stderr,
        )
        return 2
    try:
        res = run(args)
    except UserError as exc:
        print(f"perf.realtime: {exc}", file=sys.stderr)
        return 2
    print(
        f"{res['scene']} at {res['size'][0]}x{res['size'][1]}, {res['rounds']} rounds, {res['cpu']}, {res['commit']}"
        + (f"; every row with --set {' '.join(res['set'])}" if res["set"] else "")
    )
    print(table(res))
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(res, indent=1))
    tmp.replace(path)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
