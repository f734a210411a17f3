"""Image sequences: ``clsdf render SCENE --frames A:B -o out_####.png`` (or ``.exr``, or ``.mp4``).

Each frame places the scene's animated objects and camera (clsdf.animation) and renders with one renderer, so
velocity, TAA history and motion blur carry over from frame to frame. Every image is written atomically (to a
temporary file in the same directory, then renamed), so an existing output file is a finished frame: a second
run with the same arguments skips them and renders only the rest, with the same files as one straight run. To
get there it re-renders, without writing, what the next frame depends on: the frame just before it (its
velocity), or, with TAA on, every frame before it since the start of the range (the history is a running
blend of all of them).

An ``.mp4`` output (the ``imageio-ffmpeg`` package) encodes the frames as H.264 in one go and is not
resumable.
A progress bar (tqdm) goes to stderr when it is a terminal.

With ``--workers N`` or ``--scheduler ADDR`` the frames are rendered in chunks on Dask workers
(:mod:`clsdf.dist.sequence`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from .errors import UserError
from .frames import frame_path, parse_frames, place, progress_bar


def render_sequence(
    renderer,
    scene,
    frames: range,
    pattern: str | Path,
    aovs: tuple[str, ...] = (),
    progress=None,
    on_frame: Callable[[int, Path], None] | None = None,
    display=None,
) -> list[Path]:
    """Render ``frames`` of ``scene`` with ``renderer`` (built from ``scene``) to ``pattern``'s files.

    Parameters
    ----------
    frames : frame numbers in increasing order
    pattern : output path with ``#`` for the frame number (:func:`frame_path`); an ``.mp4`` is one video
    aovs : extra EXR channels
    progress : a stream for the progress bar (stderr when None; ``False``: none)
    on_frame : called as ``on_frame(frame, path)`` after each written frame
    display : a :class:`clsdf.view.tev.TevStream` (``--display-server``): every written frame updates its one
        image in place

    Returns
    -------
    The paths of the frames (all of them, written now or before).
    """
    from .image import check_output_path, write_image

    if Path(pattern).suffix.lower() == ".mp4":
        return [_render_mp4(renderer, scene, frames, Path(pattern), progress)]
    paths = [frame_path(pattern, f) for f in frames]
    check_output_path(paths[0])
    done = [p.exists() for p in paths]
    taa = renderer.temporal.taa is not None
    # Frames to render: the unfinished ones and what they depend on (see the module docstring).
    need = [not d for d in done]
    last_todo = max((i for i, d in enumerate(done) if not d), default=-1)
    for i in range(len(frames)):
        if done[i] and (taa and i < last_todo or i + 1 < len(frames) and not done[i + 1]):
            need[i] = True
    bar = progress_bar(sum(need), "frames", "frame", progress)
    try:
        for i, f in enumerate(frames):
            if not need[i]:
                continue
            place(renderer, scene, f)
            fr = renderer.render(("color", *aovs))
            if not done[i]:
                write_image(paths[i], fr.color, {k: fr.aovs[k] for k in aovs})
                if display is not None:
                    display.send(fr.color, {k: fr.aovs[k] for k in aovs})
                if on_frame is not None:
                    on_frame(f, paths[i])
            bar.update(1)
    finally:
        bar.close()
    return paths


def _render_mp4(renderer, scene, frames: range, out: Path, progress) -> Path:
    try:
        import imageio_ffmpeg
    except ImportError:
        raise UserError(
            f"{out}: MP4 output needs the imageio-ffmpeg package (pip install imageio-ffmpeg); "
            "expected .png, .exr, .jpg or .tif frames otherwise"
        ) from None
    from .atomic import atomic_path

    fps = scene.timeline.fps if scene.timeline is not None else 24.0
    bar = progress_bar(len(frames), "frames", "frame", progress)
    with atomic_path(out) as tmp:
        w = imageio_ffmpeg.write_frames(
            str(tmp), (renderer.width, renderer.height), fps=fps, macro_block_size=1
        )
        w.send(None)
        try:
            for f in frames:
                place(renderer, scene, f)
                w.send(renderer.render(("color",)).rgb8().tobytes())
                bar.update(1)
        finally:
            w.close()
            bar.close()
    return out


def cli_render(args, settings_of) -> int:
    """``clsdf render ... --frames A:B``: ``settings_of(args, scene)`` builds the settings as the CLI does."""
    from .render import AOVS, Renderer
    from .scene import Scene

    frames = parse_frames(args.frames)
    out = Path(args.output)
    aovs = tuple(args.aov) if args.aov else ()
    for a in aovs:
        if a not in AOVS or a == "color":
            raise UserError(
                f"--aov {a}: unknown AOV; expected one of: {', '.join(x for x in AOVS if x != 'color')}"
            )
    if out.suffix.lower() != ".mp4":
        from .image import check_output_path

        check_output_path(frame_path(out, frames[0]))  # the pattern and the directory, before rendering
        if aovs and out.suffix.lower() != ".exr":
            raise UserError(
                f"{out}: AOVs ({', '.join(aovs)}) need .exr frames; 8-bit formats hold colour only"
            )
    elif aovs:
        raise UserError(f"{out}: AOVs ({', '.join(aovs)}) need .exr frames; a video holds colour only")
    scene = Scene.load(args.scene)
    settings = settings_of(args, scene)
    distributed = getattr(args, "workers", None) is not None or getattr(args, "scheduler", None) is not None
    address = getattr(args, "display_server", None)
    if address and (distributed or out.suffix.lower() == ".mp4"):
        raise UserError(
            f"--display-server: streams a sequence rendered in this process to image frames; "
            f"not {'with --workers/--scheduler' if distributed else 'to an .mp4'}"
        )
    if distributed:
        from .dist.sequence import cli_sequence

        return cli_sequence(args, scene, settings, frames, out, aovs)
    display = None
    if address:  # connect first, so a wrong address costs no render
        from .view.tev import TevStream

        display = TevStream(address, scene.path.stem if scene.path else "clsdf")
    r = Renderer(scene, device=args.device, settings=settings, width=args.width, height=args.height)
    try:
        paths = render_sequence(r, scene, frames, out, aovs, display=display)
    finally:
        if display is not None:
            display.close()
    print(
        f"wrote {len(frames)} frames: {paths[0]} .. {paths[-1]} ({r.width}x{r.height})"
        if len(paths) > 1
        else f"wrote {paths[0]} ({r.width}x{r.height})"
    )
    return 0


def _count(s: str) -> int:
    import argparse

    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{v} must be >= 0")
    return v


def add_distributed_arguments(p) -> None:
    """``clsdf render``'s options for sequences on Dask workers (clsdf/dist/)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--workers",
        type=_count,
        metavar="N",
        help="with --frames: render on a local Dask cluster of N worker processes, each with its share "
        "of the CPU's cores (or one GPU each)",
    )
    g.add_argument(
        "--scheduler", metavar="ADDR", help="with --frames: render on the Dask cluster at tcp://HOST:PORT"
    )
    p.add_argument(
        "--chunk", type=_count, metavar="N", help="frames per task (default: ~2 per worker, at least 8)"
    )
    p.add_argument(
        "--warmup",
        type=_count,
        metavar="N",
        help="frames rendered, not written, before each chunk (default: from TAA and motion blur)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="finished frames are always skipped; with an .mp4 and workers, also reuse the frames an "
        "interrupted job left",
    )
    p.add_argument("--summary", metavar="FILE.json", help="with workers: write the job's summary (JSON)")


def check_single_frame_arguments(args) -> None:
    """Raise :class:`UserError` if options that only a sequence takes were given without ``--frames``."""
    for opt in ("workers", "scheduler", "chunk", "warmup", "summary"):
        if getattr(args, opt, None) is not None:
            raise UserError(f"--{opt}: only a sequence takes it; add --frames A:B (e.g. --frames 1:48)")
    if getattr(args, "resume", False):
        raise UserError("--resume: only a sequence takes it; add --frames A:B (e.g. --frames 1:48)")
