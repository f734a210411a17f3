"""Sequences on Dask workers: warm-up frames per chunk, frames per second, and the engine's per-task cost.

    python -m perf.dist_bench [--quick] [--section warmup|fps|overhead ...] [--json PATH]

- ``warmup``: how many warm-up frames make a chunk's frames match a single run's. scenes/room.toml at 160x90
  (``--quick``: 96x54) with a camera dolly over the whole range, TAA (``taa.feedback`` 0.1, the default) and
  motion blur on: one straight run of frames 0..S+7, then for each warm-up w a fresh renderer rendering
  frames S-w..S+7 as a chunk does (clsdf.dist.sequence.chunk_frames); the largest absolute difference in
  linear colour over frames S..S+7, any pixel and channel. Without TAA (motion blur only) w = 1 must give 0.
- ``fps``: the room at 320x180 with the dolly, 48 frames (``--quick``: 16), motion blur on, PNG frames
  written: one process (PoCL, every core: one renderer through the range) against a local cluster of two
  workers (PoCL, one compute unit each; chunks as ``clsdf render --workers 2`` cuts them, a fresh renderer
  and one warm-up frame per chunk). Both warm: programs built before the timing (in this process, and by
  one frame on each worker). Medians of six runs each, interleaved ABBA.
- ``overhead``: 64 chunks of one 8x8 frame on two workers: wall time per chunk minus the frame's own render
  time, i.e. what Dask (submit, schedule, run, gather) and a fresh renderer per chunk add.

Writes JSON (default ``perf/results/dist_bench.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
ROOM = REPO / "scenes" / "room.toml"
DEFAULT_JSON = REPO / "perf" / "results" / "dist_bench.json"
REPEATS = 6


def animated_room(last: int, extra: str = "") -> str:
    """The room's text with a camera dolly from frame 0 to ``last`` (and ``extra`` settings lines)."""
    text = ROOM.read_text()
    dolly = (
        f"\n[timeline]\nfps = 24\nframes = [0, {last}]\ncamera = [\n"
        "  { frame = 0, position = [0.0, 6.0, 27.0], target = [0.0, 3.0, 0.0] },\n"
        f"  {{ frame = {last}, position = [7.0, 5.0, 20.0], target = [8.0, 3.0, 0.0] }},\n]\n"
    )
    if "[settings]" in text:
        text = text.replace("[settings]", "[settings]\n" + extra, 1)
    else:
        text += "\n[settings]\n" + extra
    return text + dolly


def _renderer(text: str, w: int, h: int, device):
    from clsdf.render import Renderer
    from clsdf.scene import Scene

    sc = Scene.loads(text, path=ROOM)
    return Renderer(sc, device=device, width=w, height=h), sc


def warmup(quick: bool) -> dict:
    from clsdf.dist.sequence import chunk_frames
    from hostsched.device import shared_device

    dev = shared_device("pocl")
    w, h = (96, 54) if quick else (160, 90)
    s = 40 if quick else 64
    ws = [0, 1, 2, 4, 8, 16, 24, 32, 40] if quick else [0, 1, 2, 4, 8, 16, 24, 32, 40, 48, 56]
    out = {"size": [w, h], "chunk_start": s, "device": None, "taa": {}, "blur_only": {}}
    for name, extra in (
        ("taa", "taa.enabled = 1\nmotion_blur.enabled = 1\n"),
        ("blur_only", "motion_blur.enabled = 1\n"),
    ):
        text = animated_room(s + 16, extra)
        r, sc = _renderer(text, w, h, dev)
        out["device"] = f"{dev.profile.name} ({dev.profile.platform})"
        straight = {f: fr.color.copy() for f, fr in chunk_frames(r, sc, 0, s + 7, 0, ("color",))}
        for k in ws if name == "taa" else [0, 1, 2]:
            r, sc = _renderer(text, w, h, dev)
            diff = 0.0
            for f, fr in chunk_frames(r, sc, max(0, s - k), s + 7, 0, ("color",)):
                if f >= s:
                    diff = max(diff, float(np.abs(fr.color - straight[f]).max()))
            out[name][k] = diff
            print(f"{name:9s} warm-up {k:3d}: max |diff| {diff:.6f} ({diff * 255:.2f}/255)", flush=True)
    return out


def _warm_workers(client, job) -> None:
    """Render one frame on every worker, so that each has built its programs before the timing."""
    from clsdf.dist.chunks import Chunk
    from clsdf.dist.sequence import render_chunk

    addrs = list(client.scheduler_info()["workers"])
    futs = [client.submit(render_chunk, job, Chunk(0, 0, 0), workers=[a], pure=False) for a in addrs]
    client.gather(futs)


def fps(quick: bool, tmp: Path) -> dict:
    """One process (PoCL, every core) against two workers (PoCL, one compute unit each), both warm."""
    import hashlib
    import shutil

    from clsdf.dist.cluster import open_client
    from clsdf.dist.sequence import SequenceJob, chunk_frames, run_sequence
    from clsdf.frames import frame_path
    from clsdf.image import write_image
    from clsdf.scene import Scene
    from hostsched.device import shared_device

    n = 16 if quick else 48
    scene = tmp / "room_dolly.toml"
    text = animated_room(n - 1, "motion_blur.enabled = 1\n").replace('"assets/', f'"{ROOM.parent}/assets/')
    scene.write_text(text)
    sc = Scene.load(scene)
    from clsdf.settings import Settings

    settings = Settings.build(scene_settings=sc.settings)
    dev = shared_device("pocl")
    from clsdf.render import Renderer

    Renderer(sc, device=dev, settings=settings, width=320, height=180).render(("color",))  # build here
    rows: dict = {"one": [], "two": []}

    def one(d: Path) -> float:
        t = time.perf_counter()
        r = Renderer(sc, device=dev, settings=settings, width=320, height=180)
        for f, fr in chunk_frames(r, sc, 0, n - 1, 0, ("color",)):
            write_image(frame_path(d / "f_####.png", f), fr.color, {})
        return time.perf_counter() - t

    with open_client(workers=2, device="pocl") as client:
        digest = hashlib.sha256(scene.read_bytes()).hexdigest()

        def job(d: Path) -> SequenceJob:
            return SequenceJob(str(scene), digest, settings, 320, 180, str(d / "f_####.png"), (), 0)

        (tmp / "warm").mkdir(exist_ok=True)
        _warm_workers(client, job(tmp / "warm"))
        info = None
        for i in range(REPEATS):
            for cfg in ("one", "two") if i % 2 == 0 else ("two", "one"):  # ABBA: drifting load hits both
                d = tmp / cfg
                shutil.rmtree(d, ignore_errors=True)
                d.mkdir()
                if cfg == "one":
                    rows[cfg].append({"s": one(d)})
                else:
                    t = time.perf_counter()
                    sm = run_sequence(client, job(d), range(0, n), progress=False)
                    row = {"s": time.perf_counter() - t, "chunks": sm["chunks"]}
                    row["setup_s"] = [x for w in sm["workers"].values() for x in w["setup_s"]]
                    rows[cfg].append(row)
                    info = {a: w["device"] + f", {w['compute_units']} CU" for a, w in sm["workers"].items()}
                print(f"fps {cfg}: {n / rows[cfg][-1]['s']:.2f} frames/s {rows[cfg][-1]}", flush=True)
    med = {k: statistics.median(r["s"] for r in v) for k, v in rows.items()}
    return {
        "frames": n,
        "size": [320, 180],
        "device_one": f"{dev.profile.name} ({dev.profile.platform}), {dev.device.max_compute_units} CU",
        "workers": info,
        "runs": rows,
        "median_s": med,
        "fps": {k: n / v for k, v in med.items()},
        "two_over_one": med["one"] / med["two"],
    }


def overhead(quick: bool, tmp: Path) -> dict:
    import hashlib

    from clsdf.dist.chunks import Chunk
    from clsdf.dist.cluster import open_client
    from clsdf.dist.sequence import SequenceJob, render_chunk
    from clsdf.settings import Settings

    n = 32 if quick else 64
    scene = tmp / "tiny.toml"
    scene.write_text(
        "[camera]\nposition = [0, 0, 4]\ntarget = [0, 0, 0]\nresolution = [8, 8]\n"
        "[materials.m]\ncolor = [0.8, 0.5, 0.3]\n"
        '[[objects]]\nname = "b"\nmaterial = "m"\nshape = { sphere = { radius = 1.0 } }\n'
    )
    (tmp / "ov").mkdir(exist_ok=True)
    job = SequenceJob(
        str(scene),
        hashlib.sha256(scene.read_bytes()).hexdigest(),
        Settings.build(),
        None,
        None,
        str(tmp / "ov" / "f_####.png"),
        (),
        0,
    )
    with open_client(workers=2, device="pocl") as client:
        client.submit(render_chunk, job, Chunk(0, 0, 0), pure=False, resources={"device": 1}).result()  # warm
        for p in (tmp / "ov").iterdir():
            p.unlink()
        t = time.perf_counter()
        futs = [
            client.submit(render_chunk, job, Chunk(i, i, i), pure=False, resources={"device": 1})
            for i in range(n)
        ]
        res = client.gather(futs)
        wall = time.perf_counter() - t
    inner = [r["setup_s"] + sum(r["frame_ms"]) / 1e3 for r in res]
    frame = [sum(r["frame_ms"]) / 1e3 for r in res]
    setup = [r["setup_s"] for r in res]
    per_task = wall * 2 / n  # two workers in parallel
    return {
        "tasks": n,
        "wall_s": wall,
        "per_task_s": per_task,
        "median_task_inner_s": statistics.median(inner),
        "median_setup_s": statistics.median(setup),
        "median_frame_s": statistics.median(frame),
        "engine_s_per_task": per_task - statistics.median(inner),
    }


def main(argv: list[str] | None = None) -> int:
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--section", action="append", choices=("warmup", "fps", "overhead"))
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON)
    a = ap.parse_args(argv)
    sections = a.section or ["warmup", "fps", "overhead"]
    from clsdf.atomic import write_bytes

    out = {"cpu_count": os.cpu_count()}
    a.json.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as d:
        for s in sections:
            if s == "warmup":
                out["warmup"] = warmup(a.quick)
            elif s == "fps":
                out["fps"] = fps(a.quick, Path(d))
            else:
                out["overhead"] = overhead(a.quick, Path(d))
            print(json.dumps(out[s], indent=1), flush=True)
            write_bytes(a.json, (json.dumps(out, indent=2) + "\n").encode())  # after each: nothing lost
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
