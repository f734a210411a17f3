"""Sequences on Dask workers: chunked runs against one process, a worker killed mid-sequence, a driver killed
mid-job and resumed, real ``dask scheduler``/``dask worker`` processes, and an unreachable scheduler.

Every cluster here is started and stopped by its test, on 127.0.0.1 only: two worker processes, each with
PoCL's CPU device limited to one compute unit; frames are tiny. Every wait is bounded.
"""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed", reason="the dist extra (dask[distributed]) is not installed")

from distributed import WorkerPlugin  # noqa: E402

from clsdf.cli import main  # noqa: E402
from clsdf.dist.chunks import TAA_TOLERANCE, Chunk, plan_chunks, warmup_frames  # noqa: E402
from clsdf.dist.cluster import open_client  # noqa: E402
from clsdf.dist.sequence import SequenceJob, run_sequence  # noqa: E402
from clsdf.frames import frame_path  # noqa: E402
from clsdf.image import read_image  # noqa: E402
from clsdf.render import Renderer  # noqa: E402
from clsdf.scene import Scene  # noqa: E402
from clsdf.sequence import render_sequence  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
WAIT_S = 120  # the longest any wait here may take


def anim_scene(last: int, settings: str, size=(24, 16)) -> str:
    """A ball and the camera moving through frames 0..last."""
    return f"""
[camera]
position = [0, 0.3, 5]
target = [0, 0, 0]
resolution = [{size[0]}, {size[1]}]

[materials.m]
color = [0.8, 0.5, 0.3]

[[objects]]
name = "floor"
material = "m"
shape = {{ box = {{ size = [6, 0.2, 6] }} }}
position = [0, -1, 0]

[[objects]]
name = "ball"
material = "m"
shape = {{ sphere = {{ radius = 0.7 }} }}
animation = [
  {{ frame = 0, position = [-2, 0, 0] }},
  {{ frame = {last}, position = [2, 0.3, 0], rotation = [0, 90, 0] }},
]

[timeline]
fps = 12
frames = [0, {last}]
camera = [
  {{ frame = 0, position = [0, 0.3, 5] }},
  {{ frame = {last}, position = [0.8, 0.5, 4.5] }},
]

[settings]
ao.enabled = 0
{settings}
"""


BLUR = "motion_blur.enabled = 1"
TAA = "taa.enabled = 1\nmotion_blur.enabled = 1"


def _scene_file(d: Path, last: int, settings: str, size=(24, 16)) -> Path:
    p = d / "anim.toml"
    p.write_text(anim_scene(last, settings, size))
    return p


def _straight(scene_file: Path, frames: range, pattern: Path) -> None:
    """The single-process reference: one renderer through the whole range."""
    from hostsched.device import shared_device

    sc = Scene.load(scene_file)
    pattern.parent.mkdir(exist_ok=True)
    render_sequence(Renderer(sc, device=shared_device("pocl")), sc, frames, pattern, progress=False)


def _job(scene_file: Path, pattern: Path, first: int = 0) -> SequenceJob:
    import hashlib

    from clsdf.settings import Settings

    sc = Scene.load(scene_file)
    return SequenceJob(
        str(scene_file),
        hashlib.sha256(scene_file.read_bytes()).hexdigest(),
        Settings.build(scene_settings=sc.settings),
        None,
        None,
        str(pattern),
        (),
        first,
    )


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


@pytest.fixture(scope="module")
def cluster():
    with open_client(workers=2, device="pocl") as client:
        yield client


def test_plan_chunks():
    frames = range(10, 20)
    done = [False] * 10
    assert plan_chunks(frames, done, 4, 2) == [Chunk(10, 10, 13), Chunk(12, 14, 17), Chunk(16, 18, 19)]
    done[0:4] = [True] * 4  # a finished chunk is left out; a partly finished one starts at its first gap
    done[5] = done[9] = True
    assert plan_chunks(frames, done, 4, 0) == [Chunk(14, 14, 17), Chunk(18, 18, 18)]
    assert plan_chunks(frames, [True] * 10, 3, 1) == []
    from clsdf.settings import Settings

    assert warmup_frames(Settings.build()) == 0
    assert warmup_frames(Settings.build(overrides=["motion_blur.enabled=1"])) == 1
    assert warmup_frames(Settings.build(overrides=["taa.enabled=1"])) >= 1
    assert warmup_frames(Settings.build(overrides=["accel.level=world"])) >= 8


def test_chunks_match_one_process(cluster, tmp_path):
    """Motion blur only: one warm-up frame per chunk makes every frame bit-identical to one process."""
    scene_file = _scene_file(tmp_path, 9, BLUR, size=(48, 32))
    frames = range(0, 10)
    _straight(scene_file, frames, tmp_path / "one" / "f_##.exr")

    def img(d, f):
        return read_image(frame_path(tmp_path / d / "f_##.exr", f))[0]

    for warm, name in ((None, "dist"), (0, "cold")):
        (tmp_path / name).mkdir()
        bar = io.StringIO()
        s = run_sequence(cluster, _job(scene_file, tmp_path / name / "f_##.exr"), frames, 3, warm, bar)
        assert s["chunks"] == 4 and s["written"] == 10
        assert "10/10" in bar.getvalue().splitlines()[-1].split("\r")[-1]  # one bar, every frame counted
    assert s["warmup"] == 0
    assert all(np.array_equal(img("dist", f), img("one", f)) for f in frames)
    # Without the warm-up the first frame of each later chunk has no velocity, so no blur: it differs.
    assert np.array_equal(img("cold", 1), img("one", 1))
    assert np.abs(img("cold", 3) - img("one", 3)).max() > 0.01
    ws = s["workers"].values()
    assert len(ws) == 2 and all("Portable Computing Language" in w["device"] for w in ws)
    assert all(w["compute_units"] == 1 for w in ws)  # the local cluster's core share reached each worker
    assert all(w["stage_ms"]["trace"] > 0 for w in ws)


def test_taa_chunks_within_tolerance(cluster, tmp_path):
    """TAA: the default warm-up brings a chunk's frames within TAA_TOLERANCE of one process; none does not."""
    scene_file = _scene_file(tmp_path, 89, TAA)
    frames = range(0, 90)
    _straight(scene_file, frames, tmp_path / "one" / "f_##.exr")
    for warm, name in ((None, "dist"), (0, "cold")):
        (tmp_path / name).mkdir()
        s = run_sequence(cluster, _job(scene_file, tmp_path / name / "f_##.exr"), frames, 45, warm, False)
        assert s["chunks"] == 2
        diff = max(
            float(
                np.abs(
                    read_image(frame_path(tmp_path / name / "f_##.exr", f))[0]
                    - read_image(frame_path(tmp_path / "one" / "f_##.exr", f))[0]
                ).max()
            )
            for f in frames[45:]
        )
        if warm is None:
            assert 0 < s["warmup"] < 45
            assert diff <= TAA_TOLERANCE, diff
        else:
            assert diff > 10 * TAA_TOLERANCE, diff


class KillMidChunk(WorkerPlugin):
    """Test-only: SIGKILLs worker ``victim``'s process once the first frame of its second chunk is on disk."""

    name = "test-kill-mid-chunk"

    def __init__(self, pattern: str, marker: str, victim):
        self.pattern, self.marker, self.victim = pattern, marker, victim

    def setup(self, worker):
        self.worker, self.started = worker, 0

    def transition(self, key, start, finish, **kwargs):
        if finish != "executing" or not str(key).startswith("clsdf-chunk"):
            return
        if self.worker.name != self.victim or os.path.exists(self.marker):  # once, not after the restart
            return
        self.started += 1
        if self.started == 2:
            first = int(str(key).rsplit("-", 1)[1])
            threading.Thread(target=self._kill, args=(first,), daemon=True).start()

    def _kill(self, first: int):
        target = frame_path(self.pattern, first)
        deadline = time.monotonic() + WAIT_S
        while not target.exists() and time.monotonic() < deadline:
            time.sleep(0.0005)
        Path(self.marker).write_text(json.dumps(sorted(p.name for p in target.parent.iterdir())))
        os.kill(os.getpid(), signal.SIGKILL)


def test_worker_killed_mid_sequence(tmp_path):
    scene_file = _scene_file(tmp_path, 23, BLUR, size=(96, 64))
    frames = range(0, 24)
    _straight(scene_file, frames, tmp_path / "one" / "f_##.png")
    out = tmp_path / "dist"
    out.mkdir()
    marker = tmp_path / "killed.json"
    with open_client(workers=2, device="pocl") as client:
        victim = sorted(client.scheduler_info()["workers"].values(), key=lambda w: str(w["name"]))[0]["name"]
        client.register_plugin(KillMidChunk(str(out / "f_##.png"), str(marker), victim))
        s = run_sequence(client, _job(scene_file, out / "f_##.png"), frames, chunk=4, progress=False)
    on_disk = json.loads(marker.read_text())  # the kill happened, with its chunk's last frame unwritten
    assert len(on_disk) < 24
    assert _files(out) == _files(tmp_path / "one")
    # Each frame written once: the killed chunk's first frame, written before the kill and reported by
    # no task, was not written again by the chunk's re-run.
    assert 1 <= 24 - s["written"] < 4
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_driver_killed_then_resumed(tmp_path):
    scene_file = _scene_file(tmp_path, 29, BLUR, size=(64, 48))
    frames = range(0, 30)
    _straight(scene_file, frames, tmp_path / "one" / "f_##.png")
    out = tmp_path / "dist"
    out.mkdir()
    args = ["render", str(scene_file), "--frames", "0:29", "-o", str(out / "f_##.png"), "--device", "pocl"]
    cmd = [sys.executable, "-m", "clsdf.cli", *args, "--workers", "2", "--chunk", "2"]
    p = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + WAIT_S
        while len(list(out.glob("f_*.png"))) < 4 and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.005)
    finally:
        os.killpg(p.pid, signal.SIGKILL)  # the driver, its cluster and workers: one process group, ours
        p.wait(WAIT_S)
    time.sleep(0.5)  # let the killed processes' last renames settle before looking
    before = {q.name: q.stat().st_mtime_ns for q in out.glob("f_*.png")}
    assert 4 <= len(before) < 30
    assert main([*args, "--workers", "2", "--resume"]) == 0
    assert {q.name: q.stat().st_mtime_ns for q in out.glob("f_*.png") if q.name in before} == before
    names = {q.name for q in out.iterdir()}
    # a killed process may leave its temporary file: nothing else, and never under a final name
    assert {n for n in names if not n.startswith(".")} == set(_files(tmp_path / "one"))
    got = {n: (out / n).read_bytes() for n in _files(tmp_path / "one")}
    assert got == _files(tmp_path / "one")


def test_real_dask_processes(tmp_path, capsys):
    scene_file = _scene_file(tmp_path, 7, BLUR)
    _straight(scene_file, range(0, 8), tmp_path / "one" / "f_##.png")
    (tmp_path / "dist").mkdir()
    dask = str(Path(sys.executable).parent / "dask")
    sched_file = tmp_path / "scheduler.json"
    env = dict(os.environ, POCL_CPU_MAX_CU_COUNT="1", POCL_MAX_PTHREAD_COUNT="1")
    procs = [
        subprocess.Popen(
            [
                dask,
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sched_file),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
    ]
    try:
        deadline = time.monotonic() + WAIT_S
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        addr = json.loads(sched_file.read_text())["address"]
        for i in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        dask,
                        "worker",
                        "--scheduler-file",
                        str(sched_file),
                        "--nworkers",
                        "1",
                        "--nthreads",
                        "1",
                        "--resources",
                        "device=1",
                        "--host",
                        "127.0.0.1",
                        "--no-dashboard",
                        "--name",
                        f"w{i}",
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    env=env,
                )
            )
        from distributed import Client

        with Client(addr, timeout=WAIT_S) as c:
            c.wait_for_workers(2, timeout=WAIT_S)
        summary = tmp_path / "summary.json"
        rc = main(
            [
                "render",
                str(scene_file),
                "--frames",
                "0:7",
                "-o",
                str(tmp_path / "dist" / "f_##.png"),
                "--device",
                "pocl",
                "--scheduler",
                addr,
                "--chunk",
                "2",
                "--summary",
                str(summary),
            ]
        )
        assert rc == 0
        assert capsys.readouterr().out.strip().endswith("(24x16, 2 workers)")
        assert _files(tmp_path / "dist") == _files(tmp_path / "one")
        s = json.loads(summary.read_text())
        assert s["chunks"] == 4 and len(s["devices"]) == 2
        assert all(w["compute_units"] == 1 for w in s["workers"].values())
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()


def test_unreachable_scheduler(tmp_path, capsys, monkeypatch):
    import clsdf.dist.cluster

    monkeypatch.setattr(clsdf.dist.cluster, "CONNECT_TIMEOUT_S", 1.0)
    scene_file = _scene_file(tmp_path, 3, BLUR)
    (tmp_path / "o").mkdir()
    rc = main(
        [
            "render",
            str(scene_file),
            "--frames",
            "0:3",
            "-o",
            str(tmp_path / "o" / "f_##.png"),
            "--scheduler",
            "tcp://127.0.0.1:9",
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("clsdf: error: --scheduler tcp://127.0.0.1:9: cannot reach")
    assert "\n" not in err and list((tmp_path / "o").iterdir()) == []


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["-o", "{d}/f.png", "--workers", "2"], "--workers: only a sequence takes it"),
        (["-o", "{d}/f.png", "--resume"], "--resume: only a sequence takes it"),
        (["--frames", "0:3", "-o", "{d}/f_##.png", "--workers", "0"], "--workers 0: expected at least 1"),
        (
            ["--frames", "0:3", "-o", "{d}/f_##.png", "--workers", "2", "--scheduler", "tcp://x:1"],
            "not allowed",
        ),
    ],
)
def test_bad_distributed_arguments(tmp_path, capsys, args, expect):
    scene_file = _scene_file(tmp_path, 3, BLUR)
    out = tmp_path / "out"
    out.mkdir()
    assert main(["render", str(scene_file), *(a.format(d=out) for a in args)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("clsdf: error:") and expect in err and "\n" not in err
    assert list(out.iterdir()) == []


def test_mp4_on_workers_needs_imageio(tmp_path, capsys):
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("imageio-ffmpeg is installed: the error this checks cannot happen")
    scene_file = _scene_file(tmp_path, 3, BLUR)
    rc = main(["render", str(scene_file), "--frames", "0:3", "-o", str(tmp_path / "v.mp4"), "--workers", "2"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "imageio-ffmpeg" in err and "\n" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["anim.toml"]


def test_world_field_chunk_matches_with_default_warmup():
    """At a world-field level with a binding budget, a chunk with the default warm-up gives the single run's
    frames bit for bit (the budget's backlog rebuilt); with none it does not. In-process: the chunk logic
    is clsdf.dist.sequence.chunk_frames, which each worker runs."""
    from clsdf.dist.sequence import chunk_frames
    from clsdf.settings import Settings
    from hostsched.device import shared_device

    dev = shared_device("pocl")
    sc = Scene.loads(anim_scene(39, 'accel.level = "world"\nworld.budget = 3000\n' + BLUR, size=(96, 64)))
    warm = warmup_frames(Settings.build(scene_settings=sc.settings))
    straight = {
        f: fr.color.copy() for f, fr in chunk_frames(Renderer(sc, device=dev), sc, 0, 23, 0, ("color",))
    }
    for w in (warm, 0):
        got = dict(chunk_frames(Renderer(sc, device=dev), sc, 20 - w, 23, 0, ("color",)))
        same = all(np.array_equal(got[f].color, straight[f]) for f in range(20, 24))
        assert same == (w == warm), w


def test_mp4_on_workers_matches_one_process(tmp_path, capsys):
    """The workers' hidden PNG frames encode to the same MP4 as one process's (both through imageio-ffmpeg)."""
    ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="MP4 output needs imageio-ffmpeg (the video extra)")
    scene_file = _scene_file(tmp_path, 3, BLUR)
    one, dist = tmp_path / "one.mp4", tmp_path / "dist.mp4"
    assert main(["render", str(scene_file), "--frames", "0:3", "-o", str(one)]) == 0
    assert main(["render", str(scene_file), "--frames", "0:3", "-o", str(dist), "--workers", "2"]) == 0
    capsys.readouterr()
    frames = {}
    for p in (one, dist):
        reader = ffmpeg.read_frames(str(p))
        meta = next(reader)
        frames[p] = [np.frombuffer(f, np.uint8) for f in reader]
        assert meta["size"][0] > 0 and len(frames[p]) == 4  # frames 0 to 3 inclusive
    assert all(np.array_equal(a, b) for a, b in zip(frames[one], frames[dist], strict=True))
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "anim.toml",
        "dist.mp4",
        "one.mp4",
    ]  # no frames left
