"""view_bench: the viewer's input-to-frame latency and frame rate, measured in a real browser (issue 16).

    ./run python -m perf.view_bench [--scene scenes/room.toml] [--size 640x360] [--levels culled,tight]
                                    [--seconds 10] [--shots 15] [--quick] [--json PATH]

For each level it starts ``clsdf view SCENE --accel LEVEL`` and opens the page in headless Chromium (Debian's
chromium and chromium-driver, as the tests), then

* **moving**: the page orbits the camera every 16 ms (as a drag does) for ``--seconds``; each frame that
  reflects a camera message newer than the last one shown gives a latency: the message's timestamp to the
  frame drawn on the canvas (the page's clock: ``performance.now()``), and the frame rate is counted;
* **shots**: ``--shots`` single camera moves from rest, each waited for: the latency of one input with nothing
  queued in front of it.

Each frame's header carries the server's render and encode times; the page adds transfer (server send to
receive, wall clocks of one machine) and page time (receive to drawn). The viewer's share of a frame is
(encode + transfer + page) / the frame interval, medians over the moving run; encode includes the AOV's false
colour or the sRGB conversion. The page's screenshot goes to ``perf/results/view_LEVEL.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _pct(xs, q):
    return float(np.percentile(np.asarray(xs, np.float64), q)) if xs else float("nan")


def run_level(args, level: str, out_dir: Path) -> dict:
    from selenium import webdriver

    w, h = (int(v) for v in args.size.split("x"))
    cmd = [
        sys.executable,
        "-m",
        "clsdf.cli",
        "view",
        args.scene,
        "--port",
        "0",
        "--accel",
        level,
        "--width",
        str(w),
        "--height",
        str(h),
    ]
    if args.device:
        cmd += ["--device", args.device]
    p = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    line = p.stdout.readline()
    if " at http://" not in line:
        p.kill()
        raise SystemExit(f"view_bench: clsdf view did not start: {p.stderr.read().strip()}")
    url = line.split(" at ", 1)[1].strip()
    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,900"):
        opts.add_argument(a)
    drv = webdriver.Chrome(
        service=webdriver.ChromeService(executable_path=shutil.which("chromedriver")), options=opts
    )
    try:
        drv.get(url)
        t0 = time.time()
        while not drv.execute_script("return window.clsdfView && window.clsdfView.frames >= 1"):
            if time.time() - t0 > 300:
                raise SystemExit("view_bench: no first frame in 300 s")
            time.sleep(0.05)
        # Back and forth over 40 degrees about the scene camera's target (the room's camera stays inside the hall).
        js_move = (
            "let k = 15; window.__bench = setInterval(() => {"
            " orbit((Math.floor(k / 30) % 2 ? -2 : 2), 0); k++; cameraChanged(); }, 16);"
        )
        drv.execute_script(js_move)
        time.sleep(1.0)  # warm-up
        drv.execute_script("window.clsdfView.records = []; window.clsdfView.latencies = [];")
        time.sleep(args.seconds)
        moving = drv.execute_script("return JSON.parse(JSON.stringify(window.clsdfView.records));")
        drv.execute_script("clearInterval(window.__bench);")
        time.sleep(1.0)
        shots = []
        for _ in range(args.shots):
            n = drv.execute_script("return window.clsdfView.latencies.length")
            drv.execute_script("orbit(arguments[0], 0); sendCamera();", 8 if len(shots) % 2 else -8)
            t1 = time.time()
            while (
                drv.execute_script("return window.clsdfView.latencies.length") == n and time.time() - t1 < 30
            ):
                time.sleep(0.005)
            shots.append(drv.execute_script("return window.clsdfView.latencies.slice(-1)[0]"))
            time.sleep(0.3)
        drv.save_screenshot(str(out_dir / f"view_{level}.png"))
    finally:
        drv.quit()
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=60)
    recs = [r for r in moving if r.get("seq")]
    lat = [r["latency_ms"] for r in recs if "latency_ms" in r]
    shown = [r["shown"] for r in recs]
    interval = statistics.median(np.diff(shown)) if len(shown) > 2 else float("nan")
    enc = statistics.median(r["encode_ms"] for r in recs)
    colorize = statistics.median(r["colorize_ms"] for r in recs)
    tra = statistics.median(r["transfer_ms"] for r in recs)
    page = statistics.median(r["page_ms"] for r in recs)
    rend = statistics.median(r["render_ms"] for r in recs)
    return {
        "level": level,
        "frames": len(recs),
        "fps": (len(shown) - 1) * 1e3 / (shown[-1] - shown[0]) if len(shown) > 1 else float("nan"),
        "moving_latency_p50_ms": _pct(lat, 50),
        "moving_latency_p95_ms": _pct(lat, 95),
        "shot_latency_p50_ms": _pct(shots, 50),
        "shot_latency_p95_ms": _pct(shots, 95),
        "interval_ms": interval,
        "render_ms": rend,
        "encode_ms": enc,
        "colorize_ms": colorize,
        "transfer_ms": tra,
        "page_ms": page,
        "viewer_share": (enc + tra + page) / interval,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.view_bench")
    ap.add_argument("--scene", default="scenes/room.toml")
    ap.add_argument("--size", default="640x360")
    ap.add_argument("--levels", default="culled,tight")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--shots", type=int, default=15)
    ap.add_argument("--device", help="the device spec for clsdf view (default: its default choice)")
    ap.add_argument("--quick", action="store_true", help="3 s of motion, 5 shots, 160x90")
    ap.add_argument("--json", default="perf/results/view_bench.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.seconds, args.shots, args.size = 3.0, 5, "160x90"
    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        print(
            "view_bench: needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)"
        )
        return 2
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    import platform

    from hostsched.device import shared_device

    dev = shared_device(args.device).profile
    cpu = next(
        (ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), ""
    )
    where = f"{dev.name} ({dev.platform}); host {cpu or platform.machine()}, {os.cpu_count()} CPUs"
    rows = [run_level(args, lv, out.parent) for lv in args.levels.split(",")]
    print(f"{args.scene} at {args.size} on {where}")
    print(
        "level     fps   moving p50/p95 ms   shot p50/p95 ms   render  encode  transfer  page   viewer share"
    )
    for r in rows:
        print(
            f"{r['level']:8s} {r['fps']:5.1f}   {r['moving_latency_p50_ms']:6.0f} /{r['moving_latency_p95_ms']:6.0f}"
            f"     {r['shot_latency_p50_ms']:6.0f} /{r['shot_latency_p95_ms']:5.0f}   {r['render_ms']:6.1f}"
            f"  {r['encode_ms']:5.1f}  {r['transfer_ms']:7.1f}  {r['page_ms']:5.1f}"
            f"   {100 * r['viewer_share']:5.1f} %"
        )
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(
        json.dumps({"scene": args.scene, "size": args.size, "device": where, "rows": rows}, indent=2)
    )
    tmp.replace(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
