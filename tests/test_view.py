"""The viewer's server and protocol without a browser: aiohttp's test client speaks the page's protocol to a
real server that renders with PoCL; frames are decoded by OpenImageIO and compared with frames rendered
directly by clsdf.render.Renderer (the independent reference here)."""

from __future__ import annotations

import asyncio
import json
import random

import numpy as np
import pytest

pytest.importorskip("aiohttp")
pytest.importorskip("PIL")

from aiohttp.test_utils import TestClient, TestServer  # noqa: E402

from clsdf.render import Renderer  # noqa: E402
from clsdf.scene import Scene  # noqa: E402
from clsdf.settings import SPEC, Settings  # noqa: E402
from clsdf.view.colorize import id_colors  # noqa: E402
from clsdf.view.protocol import MAX_MESSAGE, ProtocolError, parse, spec_table, unpack_frame  # noqa: E402
from clsdf.view.server import Viewer  # noqa: E402
from clsdf.view.session import Options  # noqa: E402
from tests.view_util import SCENE, decode_jpeg, write_scene  # noqa: E402

CAM = {"type": "camera", "position": [2.5, 2.0, 5.0], "target": [0.0, 0.8, 0.0], "up": [0.0, 1.0, 0.0]}
CAM["fov"] = 45.0


# -- the protocol alone --------------------------------------------------------------------------------------
def test_parse_accepts_each_type():
    assert parse(json.dumps(CAM | {"stamp": 5.0}))["position"] == (2.5, 2.0, 5.0)
    assert parse('{"type": "aov", "name": "steps"}') == {"type": "aov", "name": "steps"}
    assert parse('{"type": "set", "key": "trace.max_steps", "value": 64}')["value"] == 64
    assert parse('{"type": "preset", "name": null}')["name"] is None
    assert parse('{"type": "pick", "x": 0.25, "y": 1}') == {"type": "pick", "x": 0.25, "y": 1.0}
    assert parse('{"type": "ack", "seq": 3}')["seq"] == 3


@pytest.mark.parametrize(
    "text, words",
    [
        ("not json", "not valid JSON"),
        ("[1, 2]", "JSON object"),
        ('{"type": "explode"}', "expected one of: camera"),
        ('{"type": "aov", "name": "albedo"}', "expected one of: color, depth"),
        ('{"type": "set", "key": "trace.max_stepz", "value": 1}', "unknown setting"),
        ('{"type": "set", "key": "trace.max_steps", "value": [1]}', "number or a name"),
        ('{"type": "preset", "name": "ultra"}', "expected one of: fast, balanced, reference"),
        ('{"type": "pick", "x": 2, "y": 0}', "out of range"),
        ('{"type": "pick", "x": NaN, "y": 0}', "finite"),
        ('{"type": "ack", "seq": -1}', "frame number"),
        ('{"type": "ack", "seq": true}', "frame number"),
        (json.dumps(CAM | {"position": [0, 0.8, 0]}), "same point"),
        (json.dumps(CAM | {"position": [1, 2]}), "3 numbers"),
        (json.dumps(CAM | {"fov": 0}), "out of range"),
        (json.dumps(CAM | {"up": [0, 0, 0]}), "zero vector"),
        ("x" * (MAX_MESSAGE + 1), "at most"),
        ("[" * 100000 + "]" * 100000, "at most"),
    ],
)
def test_parse_refuses_with_one_line(text, words):
    with pytest.raises(ProtocolError) as e:
        parse(text)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_spec_table_is_generated_from_spec():
    rows = {r["key"]: r for r in spec_table()}
    assert list(rows) == list(SPEC)
    for key, knob in SPEC.items():
        r = rows[key]
        if isinstance(knob.kind, tuple):
            assert r["kind"] == "choice" and r["choices"] == list(knob.kind)
        elif knob.allowed is not None:
            assert r["kind"] == "choice" and r["choices"] == list(knob.allowed)
        else:
            assert (r["kind"], r["lo"], r["hi"]) == ("int" if knob.kind is int else "float", knob.lo, knob.hi)
        assert r["default"] == knob.default


# -- the server --------------------------------------------------------------------------------------------------
class Page:
    """One WebSocket client that reads messages as the page does."""

    def __init__(self, ws, tmp):
        self.ws, self.tmp, self.texts = ws, tmp, []

    async def next_frame(self, timeout=60.0, ack=True):
        while True:
            m = await asyncio.wait_for(self.ws.receive(), timeout)
            if isinstance(m.data, bytes):
                header, data = unpack_frame(m.data)
                if header["kind"] != "frame":
                    continue
                if ack:
                    await self.ws.send_json({"type": "ack", "seq": header["seq"]})
                return header, decode_jpeg(data, self.tmp)
            assert isinstance(m.data, str), m
            self.texts.append(json.loads(m.data))

    async def next_text(self, kind, timeout=60.0):
        for i, t in enumerate(self.texts):
            if t["type"] == kind:
                return self.texts.pop(i)
        while True:
            m = await asyncio.wait_for(self.ws.receive(), timeout)
            if isinstance(m.data, bytes):
                header, _ = unpack_frame(m.data)
                if header["kind"] == "frame":
                    await self.ws.send_json({"type": "ack", "seq": header["seq"]})
                continue
            msg = json.loads(m.data)
            if msg["type"] == kind:
                return msg
            self.texts.append(msg)


def run_viewer(tmp_path, body, **options):
    path = write_scene(tmp_path)
    viewer = Viewer(path, Options(**options))

    async def main():
        async with TestClient(TestServer(viewer.app())) as client:
            await body(viewer, client, path)

    asyncio.run(main())


async def open_page(viewer, client, tmp):
    ws = await client.ws_connect(f"/ws?token={viewer.token}")
    page = Page(ws, tmp)
    hello = await page.next_text("hello")
    return page, hello


def direct(path, camera=None, aovs=("color",), **settings):
    """The reference: the same scene rendered by a Renderer of its own."""
    sc = Scene.load(path)
    if camera:
        sc = sc.with_camera(**{k: tuple(camera[k]) for k in ("position", "target", "up")}, fov=camera["fov"])
    s = Settings.build(scene_settings=sc.settings, overrides=settings)
    return Renderer(sc, settings=s).render(aovs)


def close_to(img, ref, tol=4.0):
    """JPEG at quality 85 against the exact image: mean absolute error in 8-bit levels."""
    return float(np.abs(img.astype(np.float32) - ref.astype(np.float32)).mean()) < tol


def test_token_required(tmp_path):
    async def body(viewer, client, path):
        assert (await client.get("/")).status == 403
        assert (await client.get("/?token=wrong")).status == 403
        r = await client.get(f"/?token={viewer.token}")
        assert r.status == 200 and "viewer.js" in await r.text()
        assert (await client.get("/static/viewer.js")).status == 200
        for bad in ("/static/..%2Fserver.py", "/static/session.py", "/static/index.html"):
            assert (await client.get(bad)).status == 404
        assert (await client.get("/ws")).status == 403
        r = await client.get(f"/ws?token={viewer.token}", headers={"Origin": "http://evil.example"})
        assert r.status == 403

    run_viewer(tmp_path, body)


def test_frames_camera_aov_settings_pick(tmp_path):
    async def body(viewer, client, path):
        page, hello = await open_page(viewer, client, tmp_path)
        assert hello["settings"] == dict(Settings.build())
        header, img = await page.next_frame()
        assert (header["width"], header["height"]) == (96, 54) and header["aov"] == "color"
        assert close_to(img, direct(path).rgb8())
        # A camera move: the frame shows the new view (as a renderer built there renders it).
        await page.ws.send_json(CAM | {"stamp": 123.0, "moving": False})
        header, moved = await page.next_frame()
        assert header["stamp"] == 123.0
        assert not close_to(moved, img) and close_to(moved, direct(path, CAM).rgb8())
        # An AOV: object IDs in false colour.
        await page.ws.send_json({"type": "aov", "name": "id"})
        header, ids = await page.next_frame()
        ref = direct(path, CAM, ("depth", "id"))
        want = id_colors(ref.aovs["id"])
        want[ref.aovs["depth"] < 0] = 0
        assert header["aov"] == "id" and close_to(ids, want, 6.0)
        # A setting: exposure scales the colour.
        await page.ws.send_json({"type": "aov", "name": "color"})
        await page.ws.send_json({"type": "set", "key": "shade.exposure", "value": 0.25})
        msg = await page.next_text("settings")
        assert msg["changed"] == {"shade.exposure": 0.25}
        while True:
            header, dark = await page.next_frame()
            if header["aov"] == "color":
                break
        assert close_to(dark, direct(path, CAM, **{"shade.exposure": 0.25}).rgb8())
        assert dark.mean() < moved.mean() - 20
        # Out of range: an error line, nothing changes.
        await page.ws.send_json({"type": "set", "key": "trace.max_steps", "value": 0})
        err = await page.next_text("error")
        assert "trace.max_steps" in err["message"] and "out of range" in err["message"]
        # Pick: the ball at the centre, the ground at the bottom, the sky at the top.
        ref = direct(path, CAM, ("depth", "normal", "id"))
        for x, y in ((0.5, 0.5), (0.5, 0.97), (0.02, 0.02)):
            await page.ws.send_json({"type": "pick", "x": x, "y": y})
            p = await page.next_text("pick")
            i, j = min(int(y * 54), 53), min(int(x * 96), 95)
            if ref.aovs["depth"][i, j] < 0:
                assert p["object"] is None
            else:
                name = Scene.load(path).objects[int(ref.aovs["id"][i, j])].name
                assert p["object"] == name and abs(p["depth"] - ref.aovs["depth"][i, j]) < 1e-3
        await page.ws.close()

    run_viewer(tmp_path, body)


def test_backpressure_newest_frame(tmp_path):
    async def body(viewer, client, path):
        page, _ = await open_page(viewer, client, tmp_path)
        await page.next_frame(ack=False)
        for k in range(40):  # the page is slow: it has not shown the first frame yet
            await page.ws.send_json(CAM | {"position": [2.5 - 0.05 * k, 2.0, 5.0], "stamp": float(k)})
        await asyncio.sleep(1.0)
        assert viewer.frames_sent == 1  # nothing rendered or queued while the frame is unacknowledged
        await page.ws.send_json({"type": "ack", "seq": 1})
        header, img = await page.next_frame()
        assert header["seq"] == 2 and header["stamp"] == 39.0  # the newest camera, not the next in line
        cam = CAM | {"position": [2.5 - 0.05 * 39, 2.0, 5.0]}
        assert close_to(img, direct(path, cam).rgb8())

    run_viewer(tmp_path, body)


def test_reload_error_keeps_serving_and_two_pages(tmp_path):
    async def body(viewer, client, path):
        a, _ = await open_page(viewer, client, tmp_path)
        b, _ = await open_page(viewer, client, tmp_path)
        await a.next_frame()
        await b.next_frame()
        write_scene(tmp_path, SCENE.replace("sphere = { radius", "sphre = { radius"))
        for page in (a, b):
            msg = await page.next_text("scene")
            assert msg["ok"] is False and "sphre" in msg["error"] and "scene.toml" in msg["error"]
        await a.ws.send_json(CAM | {"stamp": 1.0})
        header, img = await a.next_frame()  # the last good scene still renders
        assert close_to(img, direct(_good(tmp_path), CAM).rgb8())
        write_scene(tmp_path, SCENE.replace("radius = 1.0", "radius = 0.5"))
        msg = await a.next_text("scene")
        assert msg["ok"] is True
        while True:
            header, small = await a.next_frame()
            if header["seq"] > 2:
                break
        assert close_to(small, direct(path, CAM).rgb8())
        status = await (await client.get(f"/status?token={viewer.token}")).json()
        assert status["pages"] == 2 and status["renderers"] == 2
        await a.ws.close()
        await b.ws.close()
        for _ in range(50):
            status = await (await client.get(f"/status?token={viewer.token}")).json()
            if status["pages"] == 0 and status["renderers"] == 0:
                break
            await asyncio.sleep(0.1)
        assert status["pages"] == 0 and status["renderers"] == 0  # closing a page frees its renderer

    run_viewer(tmp_path, body)


def _good(tmp_path):
    p = tmp_path / "good.toml"
    p.write_text(SCENE)
    return p


def fuzz_messages(seed: int, n: int) -> list[str]:
    """Malformed and oversized messages (each refused by parse), reproducible from ``seed``."""
    rng = random.Random(seed)
    keys = list(SPEC)
    out: list[str] = []
    while len(out) < n:
        k = rng.randrange(8)
        if k == 0:
            s = "".join(chr(rng.randrange(1, 0x3000)) for _ in range(rng.randrange(1, 200)))
        elif k == 1:
            s = json.dumps(
                {"type": "set", "key": rng.choice(keys), "value": rng.choice([1e300, -1e300, -5, "x"])}
            )
        elif k == 2:
            s = json.dumps(
                {"type": "camera", "position": [rng.random()] * rng.randrange(5), "fov": rng.random() * 400}
            )
        elif k == 3:
            s = "x" * rng.randrange(MAX_MESSAGE + 1, 4 * MAX_MESSAGE)
        elif k == 4:
            s = json.dumps({"type": rng.choice(["pick", "aov", "ack", "scrub", "play", "preset"]), "x": "?"})
        elif k == 5:
            s = "[" * rng.randrange(1000, 5000)
        elif k == 6:
            s = json.dumps({"type": "set", "key": rng.choice(keys) + "x", "value": 1})
        else:
            s = json.dumps([rng.random() for _ in range(rng.randrange(10))])
        try:
            parse(s)
        except ProtocolError:
            out.append(s)
        else:
            continue  # a message that happens to be valid is not part of the fuzz
    return out


def test_fuzz_leaves_server_serving_and_renderer_unchanged(tmp_path):
    async def body(viewer, client, path):
        page, hello = await open_page(viewer, client, tmp_path)
        _, before = await page.next_frame()
        msgs = fuzz_messages(16, 300)
        for s in msgs:
            await page.ws.send_str(s)
        await page.ws.send_bytes(b"\x00\xff" * 100)
        errors = 0
        while errors < len(msgs) + 1:
            errors += (await page.next_text("error"))["type"] == "error"
        assert viewer.frames_sent == 1  # no message changed the view
        await page.ws.send_json({"type": "aov", "name": "color"})  # a valid one still works, same image
        _, after = await page.next_frame()
        assert close_to(after, before, 0.5)
        status = await (await client.get(f"/status?token={viewer.token}")).json()
        assert status["pages"] == 1

    run_viewer(tmp_path, body)


# -- the command ------------------------------------------------------------------------------------------------
def _start(args, tmp_path):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "clsdf.cli", "view", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=tmp_path,
    )


def test_command_prints_url_and_stops_on_ctrl_c(tmp_path):
    import signal
    import urllib.error
    import urllib.request

    path = write_scene(tmp_path)
    p = _start([str(path), "--port", "0", "--set", "trace.max_steps=64"], tmp_path)
    try:
        line = p.stdout.readline()
        assert line.startswith(f"clsdf view: {path} at http://127.0.0.1:") and "/?token=" in line, line
        url = line.split(" at ", 1)[1].strip()
        assert b"viewer.js" in urllib.request.urlopen(url, timeout=30).read()
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(url.split("?")[0], timeout=30)
        assert e.value.code == 403
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == 0 and out == "" and err.strip() == "clsdf view: stopped", err


@pytest.mark.parametrize(
    "args, words",
    [
        (["missing.toml"], "missing.toml"),
        (["scene.toml", "--set", "trace.max_stepz=3"], "unknown setting 'trace.max_stepz'"),
        (["scene.toml", "--accel", "warp"], "expected one of: naive"),
        (["scene.toml", "--port", "70000"], "expected 0 to 65535"),
    ],
)
def test_command_bad_input_one_line_exit_2(tmp_path, args, words):
    write_scene(tmp_path)
    p = _start(args, tmp_path)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 2 and out == "" and len(err.strip().splitlines()) == 1 and words in err, err


def test_measure_reports_errors_and_flip_map(tmp_path):
    async def body(viewer, client, path):
        page, _ = await open_page(viewer, client, tmp_path)
        await page.next_frame()
        await page.ws.send_json({"type": "measure"})
        msg = await page.next_text("measure", timeout=300)
        m = msg["metrics"]
        assert {"depth_px_p99", "normal_deg_p99", "psnr", "flip"} <= set(m)
        assert 0.0 <= m["flip"] < 0.5 and m["psnr"] > 15
        while True:  # then the FLIP map, as an image
            data = (await asyncio.wait_for(page.ws.receive(), 60)).data
            if isinstance(data, bytes) and unpack_frame(data)[0]["kind"] == "flip":
                break
        fmap = decode_jpeg(unpack_frame(data)[1], tmp_path)
        assert fmap.shape == (54, 96, 3)

    run_viewer(tmp_path, body)


ANIMATED = (
    SCENE.replace(
        "shape = { sphere = { radius = 1.0 } }",
        "shape = { sphere = { radius = 1.0 } }\n"
        "animation = [{ frame = 0, position = [-1.5, 1.0, 0.0] }, { frame = 10, position = [1.5, 1.0, 0.0] }]",
    )
    + "\n[timeline]\nfps = 10\nframes = [0, 10]\n"
)


def test_animation_scrub_and_play(tmp_path):
    from clsdf.animation import scene_at

    async def body(viewer, client, path):
        page, hello = await open_page(viewer, client, tmp_path)
        assert hello["timeline"] == {"fps": 10.0, "first": 0, "last": 10}
        await page.next_frame()
        await page.ws.send_json({"type": "scrub", "frame": 10})
        header, img = await page.next_frame()
        assert header["frame"] == 10.0
        ref = Renderer(scene_at(Scene.load(path), 10.0)).render(("color",)).rgb8()
        assert close_to(img, ref)
        await page.ws.send_json({"type": "scrub", "frame": 11})
        assert "outside the timeline" in (await page.next_text("error"))["message"]
        await page.ws.send_json({"type": "play", "playing": True})
        frames = [(await page.next_frame())[0]["frame"] for _ in range(4)]
        assert len(set(frames)) == 4  # it plays: each frame at a later time (modulo the loop)
        await page.ws.send_json({"type": "play", "playing": False})

    write_scene(tmp_path, ANIMATED)
    viewer = Viewer(tmp_path / "scene.toml", Options())

    async def main():
        async with TestClient(TestServer(viewer.app())) as client:
            await body(viewer, client, tmp_path / "scene.toml")

    asyncio.run(main())


def test_srgb_table_within_one_level_of_the_formula():
    from clsdf.image import linear_to_srgb8
    from clsdf.view.colorize import srgb8

    rng = np.random.default_rng(3)
    x = np.concatenate([rng.random(200000), rng.random(20000) * 0.01, [-1.0, 0.0, 1.0, 2.0, np.nan, np.inf]])
    x = x.astype(np.float32).reshape(-1, 1, 1).repeat(3, 2)
    d = np.abs(srgb8(x).astype(int) - linear_to_srgb8(x).astype(int))
    assert d.max() <= 1 and (d == 0).mean() > 0.99


def test_taa_converges_when_still_then_stops(tmp_path):
    async def body(viewer, client, path):
        page, _ = await open_page(viewer, client, tmp_path)
        await page.next_frame()
        await page.ws.send_json({"type": "set", "key": "taa.samples", "value": 4})
        await page.ws.send_json({"type": "set", "key": "taa.enabled", "value": 1})
        await page.ws.send_json(CAM | {"stamp": 9.0})
        stills = []
        while len(stills) < 4:
            header, _ = await page.next_frame()
            if header["stamp"] == 9.0:
                stills.append(header["still"])
        assert stills == [1, 2, 3, 4]  # the history fills over taa.samples frames ...
        n = viewer.frames_sent
        await asyncio.sleep(1.5)
        assert viewer.frames_sent == n  # ... and then the viewer stops rendering

    run_viewer(tmp_path, body)


def test_moving_lowers_resolution_and_frame_scene(tmp_path):
    async def body(viewer, client, path):
        page, _ = await open_page(viewer, client, tmp_path)
        await page.next_frame()
        await page.ws.send_json(CAM | {"stamp": 1.0, "moving": True})
        header, img = await page.next_frame()
        assert header["low"] and (header["width"], header["height"]) == (48, 27) and img.shape == (27, 48, 3)
        await page.ws.send_json(CAM | {"stamp": 2.0, "moving": False})
        header, _ = await page.next_frame()
        assert not header["low"] and header["width"] == 96
        await page.ws.send_json({"type": "frame"})
        cam = await page.next_text("camera")
        d = np.subtract(cam["target"], cam["position"])
        want = np.subtract(CAM["target"], CAM["position"])  # the view direction is kept
        assert np.allclose(d / np.linalg.norm(d), want / np.linalg.norm(want), atol=1e-9)
        await page.ws.send_json({"type": "reset"})
        cam = await page.next_text("camera")
        assert cam["position"] == list(Scene.load(path).camera.position)

    run_viewer(tmp_path, body, moving_divisor=2)


def test_setting_the_renderer_refuses_is_undone(tmp_path):
    async def body(viewer, client, path):
        page, _ = await open_page(viewer, client, tmp_path)
        _, before = await page.next_frame()
        await page.ws.send_json(
            {"type": "set", "key": "trace.packet", "value": 3}
        )  # in SPEC's range, refused
        assert (await page.next_text("settings"))["changed"] == {"trace.packet": 3}
        err = await page.next_text("error")
        assert "trace.packet = 3" in err["message"]
        assert (await page.next_text("settings"))["changed"] == {}  # back to the last good settings
        await page.ws.send_json({"type": "aov", "name": "color"})
        _, after = await page.next_frame()
        assert close_to(after, before, 0.5)

    run_viewer(tmp_path, body)
