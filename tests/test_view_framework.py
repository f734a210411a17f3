"""perf/view_framework's two frame servers (aiohttp; Starlette on uvicorn), each a real process on a real
socket: frames arrive byte for byte as the viewer's Session encoded them, camera stamps come back on the frame
that answers them, and the backpressure rule holds (no frame before the last one's ack; camera moves coalesce).
The benchmark's figures mean nothing unless both servers do this."""

from __future__ import annotations

import asyncio
import json
import signal
import time

import pytest

pytest.importorskip("aiohttp", reason="the view extra (aiohttp) is not installed")
pytest.importorskip("PIL", reason="the view extra (pillow) is not installed")

import aiohttp  # noqa: E402

from clsdf.view.protocol import unpack_frame  # noqa: E402
from perf import view_framework as vf  # noqa: E402
from tests.view_util import decode_jpeg, write_scene  # noqa: E402

SIZE = "96x54"


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    """The small scene rendered once through the viewer's code path: (frames directory, JPEG bytes)."""
    d = tmp_path_factory.mktemp("frames")
    scene = write_scene(tmp_path_factory.mktemp("scene"))
    enc = vf.render_frames(scene, [(96, 54)], d, frames=1)
    data = (d / f"{SIZE}.jpg").read_bytes()
    assert enc[SIZE]["jpeg_bytes"] == len(data) and enc[SIZE]["encode_ms"] > 0
    return d, data


@pytest.fixture(scope="module", params=vf.FRAMEWORKS)
def server(request, frames):
    if request.param == "starlette":
        for m in ("starlette", "uvicorn", "websockets"):
            pytest.importorskip(
                m, reason="the viewbench extra (starlette, uvicorn, websockets) is not installed"
            )
    s = vf.start_server(request.param, frames[0])
    yield s
    s.stop()
    err = s.proc.stderr.read()
    # uvicorn shuts down gracefully on SIGTERM and then re-raises it, so its process ends "killed by SIGTERM".
    assert s.proc.returncode in (0, -signal.SIGTERM) and "Traceback" not in err, err


def _run(coro, timeout: float = 60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout))


def test_the_frame_is_a_real_picture(frames, tmp_path):
    img = decode_jpeg(frames[1], tmp_path)
    assert img.shape == (54, 96, 3)
    r, g, b = (float(v) for v in img[27, 48])  # the red ball fills the centre
    assert r > 1.5 * g and r > 1.5 * b


@pytest.mark.parametrize("deflate", [True, False], ids=["deflate", "plain"])
def test_two_pages_get_intact_frames(server, frames, deflate):
    r = _run(vf.stream(server, SIZE, 2, 0.3, deflate, warmup=0.1, expect=frames[1]))
    assert r["bad_frames"] == []
    assert all(f > 0 for f in r["fps_per_client"]), r["fps_per_client"]
    assert len(r["deflate_negotiated"]) == 2  # both servers accept deflate when offered, as Chromium does
    assert all((bits > 0) == deflate for bits in r["deflate_negotiated"]), r["deflate_negotiated"]
    assert r["cpu_ms_per_frame"] > 0


def test_camera_stamps_come_back(server, frames):
    r = _run(vf.camera(server, SIZE, 4, deflate=False, expect=frames[1]))
    assert len(r["latency_ms"]) == 4 and all(x > 0 for x in r["latency_ms"])
    assert r["bad_frames"] == []


async def _backpressure(server) -> None:
    async with aiohttp.ClientSession() as http:
        # Streaming: frame 1 comes unasked, frame 2 only after its ack.
        ws = await vf._connect(http, server.url, SIZE, "stream", False)
        h, _ = unpack_frame((await ws.receive(timeout=30)).data)
        assert h["seq"] == 1
        with pytest.raises(asyncio.TimeoutError):
            await ws.receive(timeout=0.3)
        await ws.send_str(json.dumps({"type": "ack", "seq": 1}))
        h, _ = unpack_frame((await ws.receive(timeout=30)).data)
        assert h["seq"] == 2
        await ws.close()
        # At rest: two moves before the ack give one frame, stamped with the newer move.
        ws = await vf._connect(http, server.url, SIZE, "camera", False)
        h, _ = unpack_frame((await ws.receive(timeout=30)).data)
        for stamp in (1.0, 2.0):
            await ws.send_str(json.dumps(dict(vf.CAMERA, fov=45.0, stamp=stamp, moving=True)))
        await asyncio.sleep(0.2)
        await ws.send_str(json.dumps({"type": "ack", "seq": h["seq"]}))
        h, _ = unpack_frame((await ws.receive(timeout=30)).data)
        assert (h["seq"], h["stamp"]) == (2, 2.0)
        await ws.send_str(json.dumps({"type": "ack", "seq": 2}))
        with pytest.raises(asyncio.TimeoutError):
            await ws.receive(timeout=0.3)
        await ws.close()


def test_backpressure_newest_frame_never_a_queue(server):
    _run(_backpressure(server))


def test_cpu_time_is_the_servers_own(server):
    """The server's CPU clock (asked for with SIGUSR1) grows with the frames it sends, not with the client's."""
    a = server.cpu_s()
    t0 = time.process_time()
    while time.process_time() - t0 < 0.2:  # the client burns CPU; the idle server should not
        pass
    b = server.cpu_s()
    _run(vf.stream(server, SIZE, 1, 0.3, False, warmup=0.05))
    c = server.cpu_s()
    assert 0 < a <= b and b - a < 0.1 and c - b > b - a


def test_the_viewer_refuses_deflate(tmp_path):
    """clsdf view's own server turns permessage-deflate down when a page offers it (as Chromium does): its
    JPEG frames do not shrink and deflating them was most of the server's CPU per frame (perf/view_framework);
    the frame still arrives and decodes to the scene's size."""
    from tests.test_view import Page, run_viewer

    async def body(viewer, client, path):
        ws = await client.ws_connect(f"/ws?token={viewer.token}", compress=vf.DEFLATE)
        assert ws.compress == 0
        header, img = await Page(ws, tmp_path).next_frame()
        assert img.shape == (54, 96, 3) and header["width"] == 96
        await ws.close()

    run_viewer(tmp_path, body)
