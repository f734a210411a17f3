"""Sequences: frame ranges and file patterns, and an interrupted, resumed sequence giving the same files as
one run straight through (with TAA and motion blur on, so history and velocity must be carried over)."""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.cli import main
from clsdf.errors import UserError
from clsdf.frames import frame_path, parse_frames
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.sequence import render_sequence

SCENE = """
[camera]
position = [0, 0.3, 5]
target = [0, 0, 0]
resolution = [16, 12]

[materials.m]
color = [0.8, 0.5, 0.3]

[[objects]]
name = "ball"
material = "m"
shape = { sphere = { radius = 0.8 } }
animation = [
  { frame = 0, position = [-1, 0, 0] },
  { frame = 3, position = [1, 0.2, 0], rotation = [0, 60, 0] },
]

[timeline]
fps = 12
frames = [0, 3]
camera = [
  { frame = 0, position = [0, 0.3, 5] },
  { frame = 3, position = [0.5, 0.3, 5], interpolation = "smooth" },
]

[settings]
ao.enabled = 0
taa.enabled = 1
motion_blur.enabled = 1
"""


def test_frames_and_patterns(tmp_path):
    assert parse_frames("2:5") == range(2, 6) and parse_frames("7") == range(7, 8)
    assert parse_frames(" -2 : 1 ") == range(-2, 2)
    for bad in ("5:2", "a:b", "1:2:3", ""):
        with pytest.raises(UserError, match="--frames"):
            parse_frames(bad)
    assert frame_path(tmp_path / "out_####.png", 7).name == "out_0007.png"
    assert frame_path("a#/b_##.exr", 123).as_posix() == "a#/b_123.exr"  # only the file name's last run
    with pytest.raises(UserError, match="needs '#'"):
        frame_path("out.png", 1)


def _files(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


def test_resume_equals_straight_run(tmp_path, device, capsys):
    scene_file = tmp_path / "anim.toml"
    scene_file.write_text(SCENE)
    a, b = tmp_path / "straight", tmp_path / "resumed"
    a.mkdir()
    b.mkdir()
    assert main(["render", str(scene_file), "--frames", "0:3", "-o", str(a / "f_##.png")]) == 0
    assert "wrote 4 frames" in capsys.readouterr().out
    # Interrupted after its second frame is written.
    sc = Scene.load(scene_file)

    def stop(frame, path):
        if frame == 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        render_sequence(
            Renderer(sc, device=device), sc, range(0, 4), b / "f_##.png", progress=False, on_frame=stop
        )
    assert sorted(p.name for p in b.iterdir()) == ["f_00.png", "f_01.png"]  # no half-written file either
    stamp = (b / "f_00.png").stat().st_mtime_ns
    assert main(["render", str(scene_file), "--frames", "0:3", "-o", str(b / "f_##.png")]) == 0
    assert (b / "f_00.png").stat().st_mtime_ns == stamp  # finished frames are not written again
    fa, fb = _files(a), _files(b)
    assert list(fa) == ["f_00.png", "f_01.png", "f_02.png", "f_03.png"]
    assert fa == fb
    # The frames differ: something moved, with TAA and blur on.
    from clsdf.image import read_image

    imgs = [read_image(a / n)[0] for n in fa]
    assert min(np.abs(x - y).max() for x, y in zip(imgs, imgs[1:], strict=False)) > 0.02


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["--frames", "3:1", "-o", "{d}/f_##.png"], "before the first"),
        (["--frames", "0:1", "-o", "{d}/f.png"], "needs '#'"),
        (["--frames", "0:1", "-o", "{d}/f_##.png", "--aov", "depth"], "need .exr frames"),
        (["--frames", "0:1", "-o", "{d}/nodir/f_##.png"], "does not exist"),
    ],
)
def test_bad_sequence_arguments(tmp_path, capsys, args, expect):
    scene_file = tmp_path / "anim.toml"
    scene_file.write_text(SCENE)
    out = tmp_path / "out"
    out.mkdir()
    assert main(["render", str(scene_file), *(a.format(d=out) for a in args)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("clsdf: error:") and expect in err and "\n" not in err
    assert list(out.iterdir()) == []


def test_mp4(tmp_path, device):
    pytest.importorskip("imageio_ffmpeg", reason="MP4 output needs imageio-ffmpeg")
    sc = Scene.loads(SCENE)
    out = render_sequence(Renderer(sc, device=device), sc, range(0, 4), tmp_path / "seq.mp4", progress=False)
    assert out[0].stat().st_size > 0
