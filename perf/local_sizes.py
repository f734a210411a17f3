"""Work-group shapes per implementation (issue 14 item 2): the room's frame and trace at each shape, same run.

    python -m perf.local_sizes [--device pocl --device intel] [--shapes 1x1,2x2,4x4,8x2,8x4,8x8]
                               [--size 640x360] [--rounds 7] [--json PATH]

The device profile (hostsched/device.py ``decide``) launches packet stages in 4x4 work-groups and one-ray
stages in 8x8 on every implementation. This renders ``scenes/room.toml`` with every effect at its default
once per (implementation, shape) of the device's own packet form (``hostsched.stages.common.override_local``
before each renderer is built), frames interleaved in each round, and prints the medians of the frame's
device time and of its trace stages with their ratio to the profile's shape. JSON: ``perf/results/
local_sizes.json``. Times are comparable within one run only.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

from clsdf.errors import UserError
from perf import round_order, write_json

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "perf" / "results"


def _shape(text: str, flag: str = "--shapes") -> tuple[int, int]:
    try:
        x, y = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"{flag} {text!r}: expected WxH, e.g. 4x4") from None
    if x < 1 or y < 1:
        raise UserError(f"{flag} {text!r}: both sides must be at least 1")
    return x, y


def run(devices: list[str], shapes: list[tuple[int, int]], size: tuple[int, int], rounds: int) -> dict:
    from clsdf.render import Renderer
    from clsdf.scene import Scene
    from hostsched.device import DeviceError, shared_device
    from hostsched.stages.common import override_local

    scene = Scene.load(REPO / "scenes" / "room.toml")
    rows: list[dict] = []
    for spec in devices:
        try:
            dev = shared_device(spec)
        except DeviceError as exc:
            rows.append({"device": spec, "skipped": str(exc)})
            continue
        pw = dev.profile.packet
        default = dev.profile.local(pw)
        for shape in shapes:
            used = override_local(dev.context, pw, shape)
            r = Renderer(scene, device=dev, width=size[0], height=size[1])
            r.render(("color",))  # warm-up: builds and first-use costs
            rows.append(
                {
                    "device": spec,
                    "packet": pw,
                    "shape": list(used),
                    "profile": list(default),
                    "renderer": r,
                    "frame": [],
                    "trace": [],
                }
            )
        override_local(dev.context, pw, None)
    live = [r for r in rows if "renderer" in r]
    for k in range(rounds):
        for row in round_order(live, k):
            f = row["renderer"].render(("color",))
            row["frame"].append(sum(v for s, v in f.timings.items() if s != "readback"))
            row["trace"].append(sum(v for s, v in f.timings.items() if s.startswith("trace")))
    out = []
    for row in rows:
        if "renderer" not in row:
            out.append(row)
            continue
        dev = row.pop("renderer").device
        row["device_name"] = f"{dev.profile.name} ({dev.profile.platform})"
        row["frame_ms"] = statistics.median(row["frame"])
        row["trace_ms"] = statistics.median(row["trace"])
        out.append(row)
    for row in out:
        if "frame_ms" not in row:
            continue
        base = [r for r in out if r.get("device") == row["device"] and r.get("shape") == r.get("profile")]
        if base:
            row["frame_ratio"] = row["frame_ms"] / base[0]["frame_ms"]
            row["trace_ratio"] = row["trace_ms"] / base[0]["trace_ms"]
    return {
        "scene": "scenes/room.toml",
        "size": list(size),
        "rounds": rounds,
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "rows": out,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.local_sizes", description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", action="append", help="repeatable; default: pocl, and intel where installed")
    ap.add_argument("--shapes", default="1x1,2x2,4x4,8x2,8x4,8x8")
    ap.add_argument("--size", default="640x360")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--json", default=str(RESULTS / "local_sizes.json"))
    a = ap.parse_args(argv)
    try:
        shapes = [_shape(s) for s in a.shapes.split(",")]
        size = _shape(a.size, "--size")
    except UserError as exc:
        print(f"python -m perf.local_sizes: {exc}", file=sys.stderr)
        return 2
    res = run(a.device or ["pocl", "intel"], shapes, size, a.rounds)
    for r in res["rows"]:
        if "skipped" in r:
            print(f"{r['device']:6s} skipped: {r['skipped']}")
            continue
        mark = "  (the profile's)" if r["shape"] == r["profile"] else ""
        print(
            f"{r['device']:6s} p{r['packet']:<2d} {r['shape'][0]}x{r['shape'][1]:<3d} frame {r['frame_ms']:7.2f} ms "
            f"({r.get('frame_ratio', float('nan')):.3f}x)  trace {r['trace_ms']:7.2f} ms "
            f"({r.get('trace_ratio', float('nan')):.3f}x){mark}"
        )
    path = write_json(a.json, res)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
