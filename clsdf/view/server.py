"""The viewer's web server (aiohttp): the page, its static files, and one WebSocket per open page.

Safe by default: it binds 127.0.0.1 unless told otherwise; the page and the WebSocket need the random token
printed in the URL (compared in constant time), and a WebSocket from another site's page (its Origin is not
this server) is refused; static files come from a fixed list, never from a path in the request; the scene file
and the meshes it names are the only other files read. Every message is checked (clsdf.view.protocol); a bad
one is answered with one line for the page and changes nothing.

Backpressure: a page acknowledges each frame it has shown, and the next frame is rendered only then, from the
newest state (camera moves in between are coalesced), so a slow page gets fewer, newer frames and nothing
queues. Renders run on one thread, so pages take turns on the device.

Why aiohttp (issue 16 item 1, ``python -m perf.view_framework``): the same frame server on Starlette with
uvicorn, timed in one interleaved run (5 repetitions, the room's JPEGs at 640x360 and 1280x720, the shared
2-core EPYC), spent 1.2-1.7x aiohttp's server CPU per frame (same-repetition ratios; aiohttp 0.16-0.42 ms at
640x360 without deflate), its camera-to-frame latency and frames/s were within the run's noise or worse, and it
used 7 MiB less memory (1.9 against 9.3 MiB imported), which a renderer's buffers dwarf. Nothing here pays for a
switch: the framework's 0.2-0.7 ms a frame is small beside the viewer's 9 ms encode and 100+ ms render; aiohttp
stays (perf/README, "Viewer: web framework").
"""

from __future__ import annotations

import asyncio
import hmac
import secrets
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from importlib import resources
from pathlib import Path
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from clsdf.errors import UserError
from clsdf.scene import Scene

from .protocol import ProtocolError, pack_frame, parse
from .session import Options, Session, one_line

STATIC = {  # name -> content type: the only files the server serves from its package
    "index.html": "text/html",
    "viewer.js": "text/javascript",
    "viewer.css": "text/css",
}
WATCH_S = 0.25  # how often the scene file (and its meshes) are checked for a change
MAX_WS_MESSAGE = 1 << 20  # aiohttp closes a connection above this; protocol.MAX_MESSAGE refuses above 16 KiB


def _static(name: str) -> bytes:
    return resources.files(__package__).joinpath("static", name).read_bytes()


class Viewer:
    """The server's state: the scene (the last one that loaded), the open pages, the render thread.

    Parameters
    ----------
    scene_path : the scene file, re-read whenever it (or a mesh it names) changes
    options : the command line's device, preset, settings and size for every page
    token : the secret the page and the WebSocket must present; random when None
    """

    def __init__(self, scene_path: str | Path, options: Options, token: str | None = None):
        self.scene_path = Path(scene_path)
        self.scene = Scene.load(self.scene_path)
        self.options = options
        self.token = token or secrets.token_urlsafe(24)
        self.sessions: set[Session] = set()
        self.sockets: dict[Session, tuple[web.WebSocketResponse, asyncio.Lock]] = {}
        self.executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="clsdf-render")
        self.scene_error: str | None = None
        self._stamp = self._watch_stamp()
        self.frames_sent = 0
        # The first renderer is built before the URL is printed: bad settings or a bad device fail the command
        # (exit 2), and the first page's first frame needs no build.
        probe = Session(self.scene, options)
        self._spare = probe._renderer(probe.snapshot())

    # -- the app ----------------------------------------------------------------------------------------------
    def app(self) -> web.Application:
        app = web.Application(client_max_size=64 * 1024)
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._file)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/status", self._status)
        app.on_startup.append(self._start_watch)
        app.on_cleanup.append(self._cleanup)
        return app

    def _authorized(self, request: web.Request) -> bool:
        given = request.query.get("token", "")
        return hmac.compare_digest(given.encode(), self.token.encode())

    def _refuse(self) -> web.Response:
        return web.Response(
            status=403,
            text="clsdf view: this page needs the token from the URL that clsdf view printed\n",
        )

    async def _index(self, request: web.Request) -> web.Response:
        if not self._authorized(request):
            return self._refuse()
        return web.Response(body=_static("index.html"), content_type="text/html")

    async def _file(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC or name == "index.html":
            raise web.HTTPNotFound()
        return web.Response(body=_static(name), content_type=STATIC[name])

    async def _status(self, request: web.Request) -> web.Response:
        """How many pages are open and how many hold a renderer (the tests read it)."""
        if not self._authorized(request):
            return self._refuse()
        return web.json_response(
            {
                "pages": len(self.sessions),
                "renderers": sum(len(s.renderers) for s in self.sessions) + (self._spare is not None),
                "frames": self.frames_sent,
                "scene_error": self.scene_error,
            }
        )

    # -- one page ---------------------------------------------------------------------------------------------
    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if not self._authorized(request):
            return self._refuse()
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            return web.Response(status=403, text="clsdf view: WebSocket from another site refused\n")
        # No permessage-deflate: Chromium offers it and aiohttp accepts it by default, but JPEG frames do not
        # shrink (the room at 640x360: 53.0 -> 52.6 KiB) and deflating them cost the server 2.0 against 0.16 ms
        # of CPU per frame (1280x720: 6.0 against 0.18 ms; python -m perf.view_framework).
        ws = web.WebSocketResponse(max_msg_size=MAX_WS_MESSAGE, heartbeat=30.0, compress=False)
        await ws.prepare(request)
        spare, self._spare = self._spare, None
        session = Session(self.scene, self.options, renderer=spare)
        session.wake = asyncio.Event()
        lock = asyncio.Lock()
        self.sessions.add(session)
        self.sockets[session] = (ws, lock)
        pump = asyncio.create_task(self._pump(session, ws, lock))
        loop = asyncio.get_running_loop()
        try:
            await self._send(session, session.hello())
            if self.scene_error:
                await self._send(session, {"type": "scene", "ok": False, "error": self.scene_error})
            session.wake.set()
            async for m in ws:
                if m.type == WSMsgType.TEXT:
                    await self._message(session, m.data)
                elif m.type == WSMsgType.BINARY:
                    await self._send(
                        session, {"type": "error", "message": "binary messages are not accepted"}
                    )
                elif m.type == WSMsgType.ERROR:
                    break
        finally:
            pump.cancel()
            self.sessions.discard(session)
            self.sockets.pop(session, None)
            try:
                await pump
            except BaseException:  # cancelled, or the socket went away mid-send
                pass
            # The render thread may be using the renderers: free them there, after it.
            await loop.run_in_executor(self.executor, session.close)
        return ws

    async def _send(self, session: Session, obj: dict | bytes) -> None:
        ws, lock = self.sockets.get(session, (None, None))
        if ws is None or ws.closed:
            return
        async with lock:  # one writer at a time: the pump, the message handler, the scene watcher
            if isinstance(obj, bytes):
                await ws.send_bytes(obj)
            else:
                await ws.send_json(obj)

    async def _message(self, session: Session, data: str) -> None:
        try:
            msg = parse(data)
            replies = session.handle(msg)
        except (ProtocolError, UserError) as exc:
            await self._send(session, {"type": "error", "message": one_line(exc)})
            return
        for r in replies:
            await self._send(session, r)
        if msg["type"] == "measure":
            asyncio.create_task(self._measure(session))
        elif msg["type"] == "pick":
            asyncio.create_task(self._pick(session, msg["x"], msg["y"]))
        session.wake.set()

    async def _pick(self, session: Session, x: float, y: float) -> None:
        loop = asyncio.get_running_loop()
        try:
            reply = await loop.run_in_executor(self.executor, session.pick, x, y)
        except (ProtocolError, UserError) as exc:
            reply = {"type": "error", "message": one_line(exc)}
        await self._send(session, reply)

    async def _measure(self, session: Session) -> None:
        loop = asyncio.get_running_loop()
        try:
            values, flip_map = await loop.run_in_executor(self.executor, session.measure)
        except (ProtocolError, UserError, ImportError) as exc:
            await self._send(session, {"type": "error", "message": f"measure: {one_line(exc)}"})
            return
        await self._send(session, {"type": "measure", "metrics": values})
        await self._send(session, pack_frame({"kind": "flip"}, flip_map))

    async def _pump(self, session: Session, ws: web.WebSocketResponse, lock: asyncio.Lock) -> None:
        """Render and send frames while the page wants them and has shown the last one."""
        loop = asyncio.get_running_loop()
        while not ws.closed:
            await session.wake.wait()
            session.wake.clear()
            while not ws.closed and session.wants_frame():
                snap = session.snapshot()
                stamp = session.stamp
                try:
                    header, data = await loop.run_in_executor(self.executor, session.render, snap)
                except UserError as exc:  # the renderer refused a setting or the reloaded scene
                    session.undo()
                    await self._send(session, {"type": "error", "message": one_line(exc)})
                    await self._send(session, session.settings_message())
                    continue
                except Exception as exc:  # a bug: say so in the page and on stderr, keep serving the others
                    print(f"clsdf view: render failed: {one_line(exc)}", file=sys.stderr)
                    await self._send(session, {"type": "error", "message": f"render failed: {one_line(exc)}"})
                    session.rendered(snap)
                    session.acked = session.seq
                    break
                session.rendered(snap)
                header.update(seq=session.seq, stamp=stamp, sent=time.time() * 1e3, still=session.still)
                await self._send(session, pack_frame(header, data))
                self.frames_sent += 1

    # -- the scene file ---------------------------------------------------------------------------------------
    def _watched(self) -> list[Path]:
        paths = [self.scene_path]
        for o in self.scene.objects:
            if o.mesh is not None:
                paths.append(Path(o.mesh.path))
        return paths

    def _watch_stamp(self) -> tuple:
        out = []
        for p in self._watched():
            try:
                st = p.stat()
                out.append((str(p), st.st_mtime_ns, st.st_size))
            except OSError:
                out.append((str(p), None, None))
        return tuple(out)

    async def _start_watch(self, app: web.Application) -> None:
        self._watch_task = asyncio.create_task(self._watch())

    async def _watch(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(WATCH_S)
            stamp = self._watch_stamp()
            if stamp == self._stamp:
                continue
            self._stamp = stamp
            await self.reload(loop)

    async def reload(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        """Re-read the scene; a broken file leaves the last good scene running and tells every page why."""
        loop = loop or asyncio.get_running_loop()
        try:
            scene = await loop.run_in_executor(self.executor, Scene.load, self.scene_path)
        except UserError as exc:
            self.scene_error = one_line(exc)
            for s in list(self.sessions):
                await self._send(s, {"type": "scene", "ok": False, "error": self.scene_error})
            return
        self.scene, self.scene_error = scene, None
        self._stamp = self._watch_stamp()  # the meshes it names now
        for s in list(self.sessions):
            try:
                s.set_scene(scene)
            except UserError as exc:
                await self._send(s, {"type": "scene", "ok": False, "error": one_line(exc)})
                continue
            hello = s.hello()
            hello["type"] = "scene"
            hello["ok"] = True
            await self._send(s, hello)
            s.wake.set()

    async def _cleanup(self, app: web.Application) -> None:
        self._watch_task.cancel()
        for ws, _ in list(self.sockets.values()):
            await ws.close()
        self.executor.shutdown(wait=True, cancel_futures=True)


async def serve(viewer: Viewer, host: str, port: int, ready=None) -> None:
    """Serve until cancelled. ``ready(url)`` is called once the socket listens (the URL holds the token)."""
    runner = web.AppRunner(viewer.app(), handle_signals=False, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    try:
        await site.start()
    except OSError as exc:
        await runner.cleanup()
        raise UserError(
            f"--host {host} --port {port}: cannot listen ({exc.strerror}); --port 0 picks a free port"
        ) from None
    sock = site._server.sockets[0]
    real_port = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    if ready is not None:
        ready(f"http://{shown}:{real_port}/?token={viewer.token}")
    try:
        await asyncio.Event().wait()
    finally:
        await runner.cleanup()
