"""clsdf render --display-server: the frame reaches a TCP listener that decodes tev's IPC packets (tev's
Ipc.h: little-endian length, type, then CreateImage / UpdateImage v3 fields), and the image it assembles is
the frame a Renderer renders directly."""

from __future__ import annotations

import socket
import struct
import subprocess
import sys
import threading

import numpy as np
import pytest

pytest.importorskip("tevclient")

from clsdf.render import Renderer  # noqa: E402
from clsdf.scene import Scene  # noqa: E402
from tests.conftest import REPO  # noqa: E402
from tests.view_util import write_scene  # noqa: E402


class FakeTev:
    """Accepts one connection and rebuilds the images it is sent."""

    def __init__(self):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.images: dict[str, dict] = {}
        self.packets: list[int] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        conn, _ = self.sock.accept()
        data = b""
        with conn:
            while chunk := conn.recv(1 << 16):
                data += chunk
        off = 0
        while off + 4 <= len(data):
            (n,) = struct.unpack_from("<I", data, off)
            self._packet(data[off + 4 : off + n])
            off += n

    def _packet(self, p: bytes):
        kind = p[0]
        self.packets.append(kind)
        pos = 2  # type, grab_focus

        def cstr():
            nonlocal pos
            end = p.index(b"\0", pos)
            s = p[pos:end].decode()
            pos = end + 1
            return s

        def i32():
            nonlocal pos
            (v,) = struct.unpack_from("<i", p, pos)
            pos += 4
            return v

        name = cstr()
        if kind == 4:  # CreateImage
            w, h, nc = i32(), i32(), i32()
            chans = [cstr() for _ in range(nc)]
            self.images[name] = {"channels": chans, "px": np.full((h, w, nc), np.nan, np.float32)}
        elif kind == 6:  # UpdateImage v3
            nc = i32()
            chans = [cstr() for _ in range(nc)]
            x, y, w, h = i32(), i32(), i32(), i32()
            offsets = struct.unpack_from(f"<{nc}q", p, pos)
            strides = struct.unpack_from(f"<{nc}q", p, pos + 8 * nc)
            pos += 16 * nc
            flat = np.frombuffer(p[pos:], "<f4")
            img = self.images[name]
            for c, o, s in zip(chans, offsets, strides, strict=True):
                k = img["channels"].index(c)
                img["px"][y : y + h, x : x + w, k] = flat[o::s][: w * h].reshape(h, w)


def test_render_streams_colour_and_aovs(tmp_path):
    path = write_scene(tmp_path)
    tev = FakeTev()
    out = tmp_path / "o.exr"
    cmd = [sys.executable, "-m", "clsdf.cli", "render", str(path), "-o", str(out), "--aov", "depth", "--aov",
           "normal", "--display-server", f"127.0.0.1:{tev.port}"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    tev.thread.join(30)
    img = tev.images["scene"]
    assert img["channels"] == ["R", "G", "B", "A", "depth", "normal.X", "normal.Y", "normal.Z"]
    f = Renderer(Scene.load(path)).render(("color", "depth", "normal"))
    px = img["px"]
    assert np.allclose(px[..., :4], f.color, atol=1e-6)
    assert np.allclose(px[..., 4], f.aovs["depth"], atol=1e-6)
    assert np.allclose(px[..., 5:8], f.aovs["normal"], atol=1e-6)
    assert tev.packets[0] == 4 and set(tev.packets[1:]) == {6}


@pytest.mark.parametrize(
    "address, words", [("nowhere", "expected HOST:PORT"), ("127.0.0.1:1", "cannot connect")]
)
def test_bad_display_server_one_line(tmp_path, address, words):
    path = write_scene(tmp_path)
    out = tmp_path / "o.png"
    cmd = [
        sys.executable,
        "-m",
        "clsdf.cli",
        "render",
        str(path),
        "-o",
        str(out),
        "--display-server",
        address,
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and words in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not out.exists()


def test_sequence_updates_one_image_in_place(tmp_path):
    """--frames with --display-server: one image, created once and updated with every frame written."""
    from clsdf.image import read_image

    tev = FakeTev()
    out = tmp_path / "f_##.exr"
    cmd = [sys.executable, "-m", "clsdf.cli", "render", "scenes/animated.toml", "--frames", "0:2", "-o", str(out),
           "--width", "32", "--height", "18", "--display-server", f"127.0.0.1:{tev.port}"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    tev.thread.join(30)
    assert list(tev.images) == ["animated"]
    assert tev.packets == [4, 6, 6, 6]  # CreateImage once, then an UpdateImage per frame
    last = read_image(tmp_path / "f_02.exr")[0]
    assert np.allclose(tev.images["animated"]["px"][..., :4], last, atol=1e-6)
    first = read_image(tmp_path / "f_00.exr")[0]
    assert not np.allclose(first, last)  # the frames differ: the image really was updated


def test_display_server_refuses_workers_and_mp4(tmp_path):
    for extra in (["-o", str(tmp_path / "v.mp4")], ["-o", str(tmp_path / "f_#.png"), "--workers", "2"]):
        cmd = [sys.executable, "-m", "clsdf.cli", "render", "scenes/animated.toml", "--frames", "0:1", *extra,
               "--display-server", "127.0.0.1:1"]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=REPO)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--display-server" in r.stderr, r.stderr
        assert list(tmp_path.iterdir()) == []
