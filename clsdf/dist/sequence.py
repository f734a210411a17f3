"""``clsdf render SCENE --frames A:B -o out_####.exr --workers N | --scheduler ADDR``.

The driver cuts the range into chunks (:mod:`clsdf.dist.chunks`), leaves out those whose frames all exist
already, and submits one task per chunk, each asking for the worker resource ``device``. A task renders its
warm-up frames, then its own, writing each frame that does not exist yet atomically under its final name
(so a chunk that re-runs after its worker died, or a resumed job, writes only what is missing and never
leaves a partial file). Dask re-runs the chunks of a worker that dies on another worker.

An ``.mp4`` is rendered as PNG frames in a hidden folder beside it (``.NAME.mp4.frames/``), encoded at the
end and the folder removed; an interrupted job resumes from the frames there.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from clsdf.dist.chunks import Chunk, default_chunk, plan_chunks, warmup_frames
from clsdf.errors import UserError


@dataclass(frozen=True)
class SequenceJob:
    """What every chunk of one sequence shares (sent to the workers)."""

    scene_path: str
    scene_digest: str
    settings: object
    width: int | None
    height: int | None
    pattern: str
    aovs: tuple[str, ...]
    first: int
    topic: str | None = None  # Dask event topic a worker reports each written frame on (the progress bar)


def _scene(state, job: SequenceJob):
    """The worker's loaded scene for ``job`` (cached by file content)."""
    from clsdf.scene import Scene

    sc = state.scenes.get(job.scene_digest)
    if sc is None:
        p = Path(job.scene_path)
        if not p.is_file() or hashlib.sha256(p.read_bytes()).hexdigest() != job.scene_digest:
            raise UserError(
                f"{p}: the worker on {state.info['host']} sees another scene file (or none) there; "
                "workers need the scene at the same path as the driver (a shared filesystem)"
            )
        sc = Scene.load(p)
        state.scenes[job.scene_digest] = sc
    return sc


def render_chunk(job: SequenceJob, chunk: Chunk) -> dict:
    """Worker side: render ``chunk`` of ``job`` and write its missing frames; per-stage times and the worker.

    Returns
    -------
    dict with ``worker`` (device info), ``written`` (frame numbers), ``rendered``, ``warmup``, ``setup_s``
    (renderer construction), ``frame_ms`` (per frame, warm-up included) and ``stage_ms`` (summed per stage)
    """
    from clsdf.dist.cluster import worker_state
    from clsdf.image import write_image
    from clsdf.render import Renderer
    from clsdf.frames import frame_path

    state = worker_state()
    scene = _scene(state, job)
    t0 = time.perf_counter()
    fkey = job.scene_digest  # the fields follow from the scene's mesh objects alone
    r = Renderer(
        scene,
        device=state.device,
        settings=job.settings,
        width=job.width,
        height=job.height,
        fields=state.fields.get(fkey),
    )
    if getattr(r, "fields", None):
        state.fields.setdefault(fkey, _shared_fields(scene, r.fields))
    setup_s = time.perf_counter() - t0
    written, frame_ms, stage_ms = [], [], {}
    t = time.perf_counter()
    for f, fr in chunk_frames(r, scene, chunk.start, chunk.last, job.first, ("color", *job.aovs)):
        if f >= chunk.first:
            path = frame_path(job.pattern, f)
            if not path.exists():
                write_image(path, fr.color, {k: fr.aovs[k] for k in job.aovs})
                written.append(f)
                if job.topic is not None:
                    state.log_event(job.topic, f)
        frame_ms.append(1e3 * (time.perf_counter() - t))
        t = time.perf_counter()
        for k, v in fr.timings.items():
            stage_ms[k] = stage_ms.get(k, 0.0) + float(v)
    return {
        "worker": dict(state.info),
        "chunk": [chunk.first, chunk.last],
        "warmup": chunk.warmup,
        "written": written,
        "rendered": chunk.last - chunk.start + 1,
        "setup_s": setup_s,
        "frame_ms": frame_ms,
        "stage_ms": stage_ms,
    }


def chunk_frames(renderer, scene, start: int, last: int, range_start: int, outputs: tuple[str, ...]):
    """Yield ``(frame, Frame)`` for frames ``start..last`` rendered by a fresh ``renderer`` as a chunk of the
    sequence that begins at ``range_start``: the jitter sequence starts at the phase a single run's renderer
    has at ``start`` (it counts frames from the range's start)."""
    from clsdf.frames import place

    renderer.temporal.frame = start - range_start
    for f in range(start, last + 1):
        place(renderer, scene, f)
        yield f, renderer.render(outputs)


def _shared_fields(scene, fields: dict) -> dict:
    # Objects that instance one mesh with the same bake settings get one Field object, so the atlas stores
    # it once, as it does for fields from the cache.
    by_key, out = {}, {}
    for i, f in fields.items():
        m = scene.objects[i].mesh
        k = (str(m.path), m.resolution, m.cell, m.border, m.precision)
        out[i] = by_key.setdefault(k, f)
    return out


def run_sequence(
    client,
    job: SequenceJob,
    frames: range,
    chunk: int | None = None,
    warmup: int | None = None,
    progress=None,
) -> dict:
    """Driver side: render ``frames`` of ``job`` on ``client``'s workers; the job's summary.

    Parameters
    ----------
    chunk : frames per chunk (default :func:`clsdf.dist.chunks.default_chunk`)
    warmup : warm-up frames per chunk (default :func:`clsdf.dist.chunks.warmup_frames` of the settings)
    progress : a stream for the progress bar (stderr when None; ``False``: none)

    Returns
    -------
    dict: ``frames``, ``written``, ``chunks``, ``chunk``, ``warmup``, ``seconds``, ``workers`` (per worker:
    device, chunks, frames rendered, setup and frame times, summed stage times)
    """
    from distributed import as_completed

    from clsdf.dist.cluster import task_resources, worker_infos
    from clsdf.frames import frame_path, progress_bar

    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    chunk = default_chunk(len(frames), n_workers) if chunk is None else chunk
    warm = warmup_frames(job.settings) if warmup is None else warmup
    if chunk < 1 or warm < 0:
        raise UserError(f"--chunk {chunk} / --warmup {warm}: expected chunk >= 1 and warm-up >= 0")
    done = [frame_path(job.pattern, f).exists() for f in frames]
    plan = plan_chunks(frames, done, chunk, warm)
    t0 = time.perf_counter()
    tag = uuid.uuid4().hex[:8]
    job = dataclasses.replace(job, topic=f"clsdf-frames-{tag}")
    res = task_resources(client)
    futures = {
        client.submit(render_chunk, job, c, key=f"clsdf-chunk-{tag}-{c.first}", resources=res, pure=False): c
        for c in plan
    }
    per_worker: dict[str, dict] = {}
    written = 0
    # The bar counts frames written, as the workers report them: a re-run chunk skips what is on disk, so
    # nothing counts twice.
    bar = progress_bar(sum(not d for d in done), "frames", "frame", progress)
    client.subscribe_topic(job.topic, lambda event: bar.update(1))
    try:
        for fut in as_completed(list(futures), loop=client.loop):
            out = fut.result()
            written += len(out["written"])
            w = per_worker.setdefault(
                out["worker"]["worker"],
                {**out["worker"], "chunks": 0, "rendered": 0, "setup_s": [], "frame_ms": [], "stage_ms": {}},
            )
            w["chunks"] += 1
            w["rendered"] += out["rendered"]
            w["setup_s"].append(out["setup_s"])
            w["frame_ms"].extend(out["frame_ms"])
            for k, v in out["stage_ms"].items():
                w["stage_ms"][k] = w["stage_ms"].get(k, 0.0) + v
    finally:
        client.unsubscribe_topic(job.topic)
        bar.update(max(0, bar.total - bar.n))  # events still in flight when the last chunk returned
        bar.close()
        for fut in futures:
            fut.release()
    missing = [f for f in frames if not frame_path(job.pattern, f).exists()]
    if missing:  # a task that returned without writing: a bug, not a user mistake; say which
        raise RuntimeError(f"frames {missing[:5]} ... were not written")
    return {
        "frames": [frames.start, frames.stop - 1],
        "written": written,
        "chunks": len(plan),
        "chunk": chunk,
        "warmup": warm,
        "seconds": time.perf_counter() - t0,
        "workers": per_worker,
        "devices": {a: i["device"] for a, i in worker_infos(client).items()},
    }


def assemble_mp4(frames_dir: Path, frames: range, out: Path, fps: float, progress=None) -> None:
    """Encode the PNG frames in ``frames_dir`` into ``out`` (H.264, atomically) and remove the folder."""
    import imageio_ffmpeg
    import OpenImageIO as oiio

    from clsdf.atomic import atomic_path
    from clsdf.frames import frame_path, progress_bar

    pattern = frames_dir / "frame_########.png"
    spec = oiio.ImageInput.open(str(frame_path(pattern, frames.start)))
    w, h = spec.spec().width, spec.spec().height
    spec.close()
    bar = progress_bar(len(frames), "encode", "frame", progress)
    with atomic_path(out) as tmp:
        wr = imageio_ffmpeg.write_frames(str(tmp), (w, h), fps=fps, macro_block_size=1)
        wr.send(None)
        try:
            for f in frames:
                # the PNGs hold linear_to_srgb8 of the colour: the bytes a one-process MP4 encodes
                img = oiio.ImageBuf(str(frame_path(pattern, f)))
                px = img.get_pixels(oiio.UINT8)[..., :3]
                wr.send(px.tobytes())
                bar.update(1)
        finally:
            wr.close()
            bar.close()
    shutil.rmtree(frames_dir)


def cli_sequence(args, scene, settings, frames: range, out: Path, aovs: tuple[str, ...]) -> int:
    """``clsdf render ... --frames A:B --workers N | --scheduler ADDR`` (arguments already checked)."""
    import sys

    from distributed.scheduler import KilledWorker

    from clsdf.atomic import write_bytes
    from clsdf.dist.cluster import open_client
    from clsdf.frames import frame_path

    mp4 = out.suffix.lower() == ".mp4"
    frames_dir = out.parent / f".{out.name}.frames"
    if mp4:
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise UserError(
                f"{out}: MP4 output needs the imageio-ffmpeg package (pip install imageio-ffmpeg)"
            ) from None
        if frames_dir.exists() and not getattr(args, "resume", False):
            shutil.rmtree(frames_dir)  # frames of an earlier, interrupted job: --resume would reuse them
        frames_dir.mkdir(exist_ok=True)
    pattern = (frames_dir / "frame_########.png") if mp4 else out
    scene_path = Path(scene.path).resolve()
    job = SequenceJob(
        str(scene_path),
        hashlib.sha256(scene_path.read_bytes()).hexdigest(),
        settings,
        args.width,
        args.height,
        str(Path(pattern).resolve()),
        aovs,
        frames.start,
    )
    try:
        with open_client(args.workers, args.scheduler, args.device) as client:
            summary = run_sequence(client, job, frames, args.chunk, args.warmup)
    except KilledWorker as exc:
        print(
            f"clsdf: error: a chunk killed every worker it ran on ({exc}); see the workers' logs",
            file=sys.stderr,
        )
        return 1
    if mp4:
        fps = scene.timeline.fps if scene.timeline is not None else 24.0
        assemble_mp4(frames_dir, frames, out, fps)
    if getattr(args, "summary", None):
        write_bytes(args.summary, (json.dumps(summary, indent=2) + "\n").encode())
    w = args.width or scene.camera.resolution[0]
    h = args.height or scene.camera.resolution[1]
    first = out if mp4 else frame_path(out, frames.start)
    last = out if mp4 else frame_path(out, frames[-1])
    print(
        f"wrote {len(frames)} frames: {first} .. {last} ({w}x{h}, {len(summary['devices'])} workers)"
        if not mp4
        else f"wrote {out} ({len(frames)} frames, {w}x{h}, {len(summary['devices'])} workers)"
    )
    return 0
