"""view_framework: the viewer's frame server on aiohttp against Starlette on uvicorn (issue 16 item 1).

    ./run python -m perf.view_framework [--scene scenes/room.toml] [--sizes 640x360,1280x720] [--reps 5]
                                        [--seconds 1.5] [--shots 100] [--device D] [--quick] [--json PATH]

Needs the ``viewbench`` extra (starlette, uvicorn, websockets) besides ``view``. The same minimal frame server
is written twice, once per framework, and both share everything but the framework: the viewer's own message
checks (:func:`clsdf.view.protocol.parse`) and frame packing (:func:`clsdf.view.protocol.pack_frame`), and the
viewer's backpressure rule (:class:`Pump`: the next frame goes only once the page acknowledged the last one,
and it is the newest, so nothing queues). The frames are real: the scene rendered once per size through the
viewer's own code path (:meth:`clsdf.view.session.Session.render`: colorize + Pillow JPEG), so the render is
not in the figures; the encode cost that path measures is reported beside them.

Each server runs as its own process on 127.0.0.1 (``python -m perf.view_framework --serve FRAMEWORK``); one
client (aiohttp's, the same for both) measures, per size and per framework:

* **stream**: frames/s delivered to one page and to two at once, each frame acknowledged on arrival (the page's
  ``ack``), and the server process's CPU time (``time.process_time`` of every thread, asked for by
  SIGUSR1) per frame delivered;
* **camera**: ``--shots`` camera messages, each stamped with the client's clock and sent from rest; the latency
  is the stamp to the arrival of the frame that carries it back (p50, p95), and the server's CPU per frame;
* **memory**: the server's resident set at start, after the runs and its peak (VmHWM), and what importing the
  framework added.

Every phase runs twice: with the client offering permessage-deflate as Chromium does (both servers accept it by
default, so a browser gets deflated JPEGs) and without. Repetitions interleave the frameworks (the order
alternates), each with a fresh server process; the table gives medians over the repetitions and, per metric, the
median and range of the same-repetition ratio Starlette / aiohttp, which is the figure that holds under load.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from clsdf.view.protocol import pack_frame, parse, unpack_frame

FRAMEWORKS = ("aiohttp", "starlette")
MAX_WS_MESSAGE = 1 << 20  # as clsdf.view.server
DEFLATE = 15  # what the client offers when it acts like Chromium: permessage-deflate, 2^15-byte window
CAMERA = {"type": "camera", "position": [0.0, 1.5, 6.0], "target": [0.0, 0.8, 0.0], "up": [0.0, 1.0, 0.0]}


# -- the server side, shared by both frameworks --------------------------------------------------------------
class Pump:
    """One page's frame state, as clsdf.view.session.Session keeps it for the server's pump.

    Parameters
    ----------
    jpeg : the pre-encoded frame (the render is not timed here)
    stream : True: a frame is due whenever the last one was acknowledged (the viewer while TAA converges or an
        animation plays); False: only after a camera message (the viewer at rest)
    """

    def __init__(self, jpeg: bytes, stream: bool):
        self.jpeg, self.stream = jpeg, stream
        self.seq = self.acked = 0
        self.version, self.shown = 0, -1
        self.stamp = 0.0

    def message(self, data: str) -> None:
        """A page's text message, checked by the viewer's own parser."""
        msg = parse(data)
        if msg["type"] == "camera":
            self.stamp = msg["stamp"]
            self.version += 1
        elif msg["type"] == "ack":
            self.acked = max(self.acked, msg["seq"])

    def due(self) -> bool:
        if self.acked < self.seq:  # backpressure: the page has not shown the last frame yet
            return False
        return self.stream or self.version != self.shown

    def frame(self) -> bytes:
        self.seq += 1
        self.shown = self.version
        header = {"kind": "frame", "seq": self.seq, "stamp": self.stamp, "sent": time.time() * 1e3}
        return pack_frame(header, self.jpeg)


def _pump_for(frames: dict[str, bytes], query) -> Pump:
    return Pump(frames[query.get("size", next(iter(frames)))], query.get("mode", "stream") == "stream")


def _aiohttp_app(frames: dict[str, bytes]):
    from aiohttp import WSMsgType, web

    async def ws_handler(request: web.Request) -> web.StreamResponse:
        ws = web.WebSocketResponse(max_msg_size=MAX_WS_MESSAGE, heartbeat=30.0)  # as clsdf.view.server
        await ws.prepare(request)
        pump, wake, lock = _pump_for(frames, request.query), asyncio.Event(), asyncio.Lock()

        async def send_frames() -> None:
            while not ws.closed:
                await wake.wait()
                wake.clear()
                while not ws.closed and pump.due():
                    async with lock:
                        await ws.send_bytes(pump.frame())

        task = asyncio.create_task(send_frames())
        wake.set()
        try:
            async for m in ws:
                if m.type == WSMsgType.TEXT:
                    pump.message(m.data)
                    wake.set()
                elif m.type == WSMsgType.ERROR:
                    break
        finally:
            task.cancel()
        return ws

    app = web.Application(client_max_size=64 * 1024)
    app.router.add_get("/ws", ws_handler)
    return app


def _starlette_app(frames: dict[str, bytes]):
    from starlette.applications import Starlette
    from starlette.routing import WebSocketRoute
    from starlette.websockets import WebSocket, WebSocketDisconnect

    async def ws_handler(websocket: WebSocket) -> None:
        await websocket.accept()
        pump, wake, lock = _pump_for(frames, websocket.query_params), asyncio.Event(), asyncio.Lock()

        async def send_frames() -> None:
            while True:
                await wake.wait()
                wake.clear()
                while pump.due():
                    async with lock:
                        await websocket.send_bytes(pump.frame())

        task = asyncio.create_task(send_frames())
        wake.set()
        try:
            while True:
                pump.message(await websocket.receive_text())
                wake.set()
        except WebSocketDisconnect:
            pass
        finally:
            task.cancel()

    return Starlette(routes=[WebSocketRoute("/ws", ws_handler)])


def _rss() -> int:
    import psutil

    return psutil.Process().memory_info().rss


async def _serve(framework: str, frames: dict[str, bytes], sock: socket.socket, info: dict) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    if framework == "aiohttp":
        from aiohttp import web

        info["rss_imported"] = _rss()
        runner = web.AppRunner(_aiohttp_app(frames), handle_signals=False, access_log=None)
        await runner.setup()
        await web.SockSite(runner, sock).start()
        for s in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(s, stop.set)
        print(json.dumps(info), flush=True)
        await stop.wait()
        await runner.cleanup()
    else:
        import uvicorn

        info["rss_imported"] = _rss()
        config = uvicorn.Config(
            _starlette_app(frames),
            lifespan="off",
            log_level="warning",
            access_log=False,
            ws_max_size=MAX_WS_MESSAGE,
            ws_ping_interval=30.0,
        )
        server = uvicorn.Server(config)  # it handles SIGTERM and SIGINT itself: a graceful shutdown
        task = asyncio.create_task(server.serve(sockets=[sock]))
        while not server.started:
            await asyncio.sleep(0.01)
        info["uvicorn"] = {"http": config.http_protocol_class.__name__, "ws": config.ws}
        info["uvicorn"]["ws_impl"] = config.ws_protocol_class.__module__.rsplit(".", 1)[-1]
        print(json.dumps(info), flush=True)
        await task


def serve_main(framework: str, frames_dir: str) -> int:
    """The server process: load the frames (``WxH.jpg``), listen on a free port, print a JSON line with it."""
    info = {"rss_start": _rss()}
    # The client asks for this process's CPU time (every thread, ns) with SIGUSR1; the answer is one line.
    signal.signal(signal.SIGUSR1, lambda *_: os.write(1, b"%d\n" % time.process_time_ns()))
    frames = {p.stem: p.read_bytes() for p in sorted(Path(frames_dir).glob("*.jpg"))}
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    sock.listen(128)
    info["port"] = sock.getsockname()[1]
    asyncio.run(_serve(framework, frames, sock, info))
    return 0


@dataclass
class Server:
    """A running server process."""

    framework: str
    proc: subprocess.Popen
    info: dict = field(default_factory=dict)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.info['port']}/ws"

    def cpu_s(self) -> float:
        """The server process's CPU time (all threads), read by the server itself: psutil's user + system
        here tick in 10 ms, a few frames' worth."""
        self.proc.send_signal(signal.SIGUSR1)
        return int(self.proc.stdout.readline()) / 1e9

    def memory(self) -> dict:
        import psutil

        rss = psutil.Process(self.proc.pid).memory_info().rss
        hwm = 0
        for ln in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if ln.startswith("VmHWM:"):
                hwm = int(ln.split()[1]) * 1024
        return {"rss": rss, "peak": hwm}

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def start_server(framework: str, frames_dir: Path, timeout: float = 60.0) -> Server:
    """Start ``python -m perf.view_framework --serve FRAMEWORK`` and wait for its port."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "perf.view_framework", "--serve", framework, "--frames", str(frames_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parent.parent,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    t0 = time.monotonic()
    line = proc.stdout.readline()
    if not line.startswith("{"):
        proc.kill()
        raise RuntimeError(
            f"view_framework: the {framework} server did not start: {proc.stderr.read().strip()}"
        )
    if time.monotonic() - t0 > timeout:
        proc.kill()
        raise RuntimeError(f"view_framework: the {framework} server took over {timeout:g} s to start")
    return Server(framework, proc, json.loads(line))


# -- the client, the same for both ---------------------------------------------------------------------------
async def _connect(http, url: str, size: str, mode: str, deflate: bool):
    return await http.ws_connect(
        url, params={"size": size, "mode": mode}, compress=DEFLATE if deflate else 0, max_msg_size=1 << 24
    )


async def stream(
    server: Server, size: str, clients: int, seconds: float, deflate: bool, warmup: float = 0.3, expect=None
) -> dict:
    """Frames/s to ``clients`` pages that acknowledge each frame on arrival, and the server's CPU per frame.

    ``expect``: the frame's bytes; every payload is compared with it (else only its length is checked)."""
    import aiohttp

    counts = [0] * clients
    bad = []
    negotiated = []
    async with aiohttp.ClientSession() as http:
        sockets = [await _connect(http, server.url, size, "stream", deflate) for _ in range(clients)]
        negotiated = [ws.compress for ws in sockets]
        length = None if expect is None else len(expect)

        async def page(i: int, ws) -> None:
            nonlocal length
            async for m in ws:
                if m.type != aiohttp.WSMsgType.BINARY:
                    break
                header, payload = unpack_frame(m.data)
                if length is None:
                    length = len(payload)
                if len(payload) != length or (expect is not None and payload != expect):
                    bad.append(header["seq"])
                counts[i] += 1
                await ws.send_str(json.dumps({"type": "ack", "seq": header["seq"]}))

        tasks = [asyncio.create_task(page(i, ws)) for i, ws in enumerate(sockets)]
        await asyncio.sleep(warmup)
        c0, cpu0, t0 = list(counts), server.cpu_s(), time.perf_counter()
        await asyncio.sleep(seconds)
        c1, cpu1, t1 = list(counts), server.cpu_s(), time.perf_counter()
        for ws in sockets:
            await ws.close()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    per = [(b - a) / (t1 - t0) for a, b in zip(c0, c1, strict=True)]
    frames = sum(c1) - sum(c0)
    return {
        "fps_per_client": per,
        "fps_total": sum(per),
        "cpu_ms_per_frame": 1e3 * (cpu1 - cpu0) / max(frames, 1),
        "frames": frames,
        "bad_frames": bad,
        "deflate_negotiated": negotiated,
    }


async def camera(server: Server, size: str, shots: int, deflate: bool, seed: int = 0, expect=None) -> dict:
    """``shots`` camera messages from rest: stamp to the frame that carries it back, and the server's CPU."""
    import aiohttp

    rng = random.Random(seed)
    lat, bad = [], []
    async with aiohttp.ClientSession() as http:
        ws = await _connect(http, server.url, size, "camera", deflate)
        negotiated = ws.compress
        m = await ws.receive()  # the first frame goes unasked, as the viewer's
        header, _ = unpack_frame(m.data)
        await ws.send_str(json.dumps({"type": "ack", "seq": header["seq"]}))
        await asyncio.sleep(0.05)
        cpu0 = server.cpu_s()
        for i in range(shots):
            stamp = time.perf_counter() * 1e3
            msg = dict(CAMERA, fov=40.0 + i % 10, stamp=stamp, moving=True)
            await ws.send_str(json.dumps(msg))
            while True:
                m = await ws.receive()
                if m.type != aiohttp.WSMsgType.BINARY:
                    raise RuntimeError(f"view_framework: the {server.framework} server sent {m.type!r}")
                header, payload = unpack_frame(m.data)
                if header["stamp"] == stamp:
                    break
            lat.append(time.perf_counter() * 1e3 - stamp)
            if expect is not None and payload != expect:
                bad.append(header["seq"])
            await ws.send_str(json.dumps({"type": "ack", "seq": header["seq"]}))
            await asyncio.sleep(rng.uniform(0.002, 0.008))  # from rest: nothing in flight at the next move
        cpu1 = server.cpu_s()
        await ws.close()
    return {
        "latency_ms": lat,
        "p50_ms": float(np.percentile(lat, 50)),
        "p95_ms": float(np.percentile(lat, 95)),
        "cpu_ms_per_frame": 1e3 * (cpu1 - cpu0) / shots,
        "bad_frames": bad,
        "deflate_negotiated": negotiated,
    }


# -- the frames, through the viewer's own code path ----------------------------------------------------------
def render_frames(scene_path: str | Path, sizes, out_dir: Path, device=None, frames: int = 3) -> dict:
    """Render the scene ``frames`` times per size with the viewer's Session (render, colorize, JPEG), write
    the last JPEG to ``out_dir/WxH.jpg`` and return, per size, the headers' medians (render, colorize, encode
    ms) and the JPEG's size. The viewer's encode cost per frame is these figures."""
    from clsdf.scene import Scene
    from clsdf.view.session import Options, Session

    scene = Scene.load(scene_path)
    out = {}
    for w, h in sizes:
        s = Session(scene, Options(device=device, width=w, height=h))
        heads, data = [], b""
        for _ in range(frames):
            snap = s.snapshot()
            header, data = s.render(snap)
            s.rendered(snap)
            heads.append(header)
        s.close()
        name = f"{w}x{h}"
        tmp = out_dir / f"{name}.jpg.tmp"
        tmp.write_bytes(data)
        tmp.replace(out_dir / f"{name}.jpg")
        z = zlib.compressobj(wbits=-15)  # permessage-deflate as the servers run it (zlib's default level)
        out[name] = {
            "jpeg_bytes": len(data),
            "deflated_bytes": len(z.compress(data) + z.flush(zlib.Z_SYNC_FLUSH)),
            "frames": frames,
            **{
                k: statistics.median(hd[k] for hd in heads) for k in ("render_ms", "colorize_ms", "encode_ms")
            },
        }
    return out


# -- the run ---------------------------------------------------------------------------------------------------
METRICS = (  # (key, label, which is better)
    ("fps1", "fps, 1 page", "higher"),
    ("fps2", "fps, 2 pages (sum)", "higher"),
    ("p50", "latency p50 ms", "lower"),
    ("p95", "latency p95 ms", "lower"),
    ("cpu_stream", "server CPU ms/frame, stream", "lower"),
    ("cpu_camera", "server CPU ms/frame, camera", "lower"),
)


async def one_server(framework: str, frames_dir: Path, sizes: list[str], args, rep: int) -> dict:
    server = start_server(framework, frames_dir)
    try:
        rec = {"framework": framework, "rep": rep, "info": server.info, "cells": {}}
        for size in sizes:
            for deflate in (True, False):
                s1 = await stream(server, size, 1, args.seconds, deflate)
                s2 = await stream(server, size, 2, args.seconds, deflate)
                cam = await camera(server, size, args.shots, deflate, seed=rep)
                bad = s1["bad_frames"] + s2["bad_frames"] + cam["bad_frames"]
                if bad:
                    raise RuntimeError(
                        f"view_framework: {framework} {size}: frames {bad[:5]} arrived damaged"
                    )
                rec["cells"][f"{size} {'deflate' if deflate else 'plain'}"] = {
                    "fps1": s1["fps_total"],
                    "fps2": s2["fps_total"],
                    "fps2_per_page": s2["fps_per_client"],
                    "p50": cam["p50_ms"],
                    "p95": cam["p95_ms"],
                    "cpu_stream": s1["cpu_ms_per_frame"],
                    "cpu_stream2": s2["cpu_ms_per_frame"],
                    "cpu_camera": cam["cpu_ms_per_frame"],
                    "deflate_negotiated": [s1["deflate_negotiated"], s2["deflate_negotiated"]],
                }
        rec["memory"] = server.memory()
        return rec
    finally:
        server.stop()


def summarize(recs: list[dict]) -> dict:
    """Medians per framework and cell, and the same-repetition ratios starlette / aiohttp."""
    cells = list(recs[0]["cells"])
    out = {"median": {}, "ratio": {}, "memory": {}}
    for fw in FRAMEWORKS:
        mine = [r for r in recs if r["framework"] == fw]
        out["median"][fw] = {
            c: {k: statistics.median(r["cells"][c][k] for r in mine) for k, _, _ in METRICS} for c in cells
        }
        out["memory"][fw] = {
            "rss_start_mib": statistics.median(r["info"]["rss_start"] for r in mine) / 2**20,
            "import_mib": statistics.median(r["info"]["rss_imported"] - r["info"]["rss_start"] for r in mine)
            / 2**20,
            "rss_end_mib": statistics.median(r["memory"]["rss"] for r in mine) / 2**20,
            "peak_mib": statistics.median(r["memory"]["peak"] for r in mine) / 2**20,
        }
    reps = sorted({r["rep"] for r in recs})
    by = {(r["framework"], r["rep"]): r for r in recs}
    for c in cells:
        out["ratio"][c] = {}
        for k, _, _ in METRICS:
            q = [by["starlette", i]["cells"][c][k] / by["aiohttp", i]["cells"][c][k] for i in reps]
            out["ratio"][c][k] = {"median": statistics.median(q), "min": min(q), "max": max(q)}
    return out


def table(summary: dict) -> str:
    lines = []
    for c, ratios in summary["ratio"].items():
        lines.append(f"{c}:")
        lines.append(f"  {'':30s} {'aiohttp':>9s} {'starlette':>10s}   starlette/aiohttp (range over reps)")
        for k, label, better in METRICS:
            a = summary["median"]["aiohttp"][c][k]
            s = summary["median"]["starlette"][c][k]
            r = ratios[k]
            lines.append(
                f"  {label:30s} {a:9.2f} {s:10.2f}   {r['median']:5.2f} ({r['min']:.2f}-{r['max']:.2f}),"
                f" {better} is better"
            )
    lines.append("server memory, MiB (median):  start  +framework import  after the runs  peak")
    for fw in FRAMEWORKS:
        m = summary["memory"][fw]
        lines.append(
            f"  {fw:26s} {m['rss_start_mib']:7.1f} {m['import_mib']:12.1f} {m['rss_end_mib']:15.1f}"
            f" {m['peak_mib']:6.1f}"
        )
    return "\n".join(lines)


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for p in ("aiohttp", "starlette", "uvicorn", "websockets", "pillow"):
        try:
            out[p] = version(p)
        except PackageNotFoundError:
            out[p] = None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.view_framework")
    ap.add_argument("--scene", default="scenes/room.toml")
    ap.add_argument("--sizes", default="640x360,1280x720")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=1.5, help="each stream phase's counted time")
    ap.add_argument("--shots", type=int, default=100, help="camera messages per repetition and cell")
    ap.add_argument("--device", help="the device that renders the frames (default: the viewer's default)")
    ap.add_argument("--quick", action="store_true", help="2 repetitions, 0.5 s streams, 30 shots, 160x90")
    ap.add_argument("--json", default="perf/results/view_framework.json")
    ap.add_argument("--serve", choices=FRAMEWORKS, help=argparse.SUPPRESS)
    ap.add_argument("--frames", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.serve:
        return serve_main(args.serve, args.frames)
    if args.quick:
        args.reps, args.seconds, args.shots, args.sizes = 2, 0.5, 30, "160x90"
    try:
        import starlette  # noqa: F401
        import uvicorn  # noqa: F401
        import websockets  # noqa: F401
    except ImportError as exc:
        print(f"view_framework: needs the viewbench extra (pip install -e '.[view,viewbench]'): {exc}")
        return 2
    from clsdf.errors import UserError
    from hostsched.device import DeviceError
    from perf.realtime import _cpu
    from perf.trace_bench import git_state

    sizes = []
    for text in args.sizes.split(","):
        try:
            w, h = (int(v) for v in text.lower().split("x"))
        except ValueError:
            print(f"view_framework: --sizes {text!r}: expected WxH[,WxH...], e.g. 640x360,1280x720")
            return 2
        if w < 1 or h < 1:
            print(f"view_framework: --sizes {text!r}: width and height must be at least 1")
            return 2
        sizes.append((w, h))
    for name, value in (("--reps", args.reps), ("--shots", args.shots), ("--seconds", args.seconds)):
        if not value > 0:
            print(f"view_framework: {name} {value}: must be positive")
            return 2
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="clsdf-view-framework-") as tmp:
        frames_dir = Path(tmp)
        try:
            encode = render_frames(args.scene, sizes, frames_dir, device=args.device)
        except (UserError, DeviceError) as exc:  # the scene file or the device: its one line
            print(f"view_framework: {exc}")
            return 2
        names = [f"{w}x{h}" for w, h in sizes]
        recs = []
        for rep in range(args.reps):
            order = FRAMEWORKS if rep % 2 == 0 else FRAMEWORKS[::-1]
            for fw in order:
                recs.append(asyncio.run(one_server(fw, frames_dir, names, args, rep)))
    summary = summarize(recs)
    where = f"host {_cpu()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
    load1 = os.getloadavg()
    print(f"{args.scene}: frames rendered once by clsdf view's Session, sent pre-encoded; {where}")
    print(f"load average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end; {args.reps} repetitions")
    for name, e in encode.items():
        print(
            f"{name}: JPEG {e['jpeg_bytes'] / 1024:.1f} KiB ({e['deflated_bytes'] / 1024:.1f} deflated);"
            f" viewer encode {e['encode_ms']:.1f} ms"
            f" (colorize {e['colorize_ms']:.1f} + JPEG {e['encode_ms'] - e['colorize_ms']:.1f}),"
            f" render {e['render_ms']:.0f} ms (median of {e['frames']})"
        )
    uv = next((r["info"].get("uvicorn") for r in recs if r["info"].get("uvicorn")), None)
    print(f"versions {_versions()}; uvicorn protocols {uv}")
    print(table(summary))
    result = {
        "scene": args.scene,
        "where": where,
        "git": git_state(),
        "load_average": [load0, load1],
        "versions": _versions(),
        "uvicorn": uv,
        "args": {k: getattr(args, k) for k in ("sizes", "reps", "seconds", "shots", "device")},
        "encode": encode,
        "summary": summary,
        "runs": recs,
    }
    tmp_json = out.with_suffix(".json.tmp")
    tmp_json.write_text(json.dumps(result, indent=1))
    tmp_json.replace(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
