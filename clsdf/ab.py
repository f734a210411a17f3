"""``clsdf profile SCENE --ab OTHER_CHECKOUT``: two builds timed now, interleaved frame by frame.

For machines where yesterday's baseline means nothing (a shared CI runner, a laptop on battery): the other
checkout's build (A) and this one (B) each render in a worker process of their own (``clsdf/ab_worker.py``)
on the same device, one frame at a time, never both at once, in the order A B, B A, A B, ... so that load
that drifts over the run falls on both alike (the same-run ratio of the project's ``perf/`` benchmarks).
The verdict is ``clsdf/perfgate.py``'s: B fails where a stage's median of per-pair ratios B / A and its
whole 95 % bootstrap interval exceed ``--max-slowdown``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from . import perfgate
from .errors import UserError

THIS = Path(__file__).resolve().parent.parent  # the checkout this clsdf was imported from


class Worker:
    """One checkout's renderer in a subprocess; ``frame()`` renders one frame and returns its stage ms."""

    def __init__(self, root: Path, cfg: dict, label: str) -> None:
        self.root, self.label = root, label
        src = (THIS / "clsdf" / "ab_worker.py").read_text(encoding="utf-8")
        self._err = tempfile.TemporaryFile(mode="w+", encoding="utf-8")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", src, json.dumps({**cfg, "root": str(root)})],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._err,
            cwd=root,
            text=True,
        )
        self.info: dict = {}

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            self.proc.wait()
            self._err.seek(0)
            last = [ln for ln in self._err.read().splitlines() if ln.strip()]
            why = last[-1].strip() if last else f"exit status {self.proc.returncode}"
            raise UserError(f"--ab: the build of {self.label} ({self.root}) stopped: {why}")
        return json.loads(line)

    def ready(self) -> dict:
        self.info = self._read()
        return self.info

    def frame(self) -> dict[str, float]:
        self.proc.stdin.write("frame\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._err.close()


def run_ab(other: Path, cfg: dict, frames: int) -> tuple[list[dict], list[dict], dict, dict]:
    """Frames of A (``other``) and B (this checkout), interleaved; returns their stage ms and ready infos."""
    a, b = Worker(other, cfg, "A"), Worker(THIS, cfg, "B")
    try:
        ia, ib = a.ready(), b.ready()  # both build at once; timing starts when both are ready
        fa, fb = perfgate.interleave(a.frame, b.frame, frames)
        return fa, fb, ia, ib
    finally:
        a.close()
        b.close()


def cmd_profile_ab(args) -> int:
    """The ``--ab`` form of ``clsdf profile``."""
    from .scene import Scene

    other = Path(args.ab).resolve()
    if not (other / "clsdf" / "__init__.py").is_file():
        raise UserError(f"--ab {args.ab}: not a clsdf checkout (no clsdf/__init__.py there)")
    for flag, v in (("--baseline", args.baseline), ("--trace", args.trace)):
        if v:
            raise UserError(f"{flag}: not with --ab (it times two builds now)")
    json_file = perfgate.check_json_path(args.json) if args.json not in (None, "-") else None
    slowdown = perfgate.check_slowdown(args.max_slowdown)
    scene = Scene.load(args.scene)  # a bad scene is reported here, once, not by two workers
    cfg = {
        "scene": str(Path(args.scene).resolve()),
        "width": args.width,
        "height": args.height,
        "device": args.device,
        "preset": args.preset,
        "set": list(args.set or ()),
        "accel": args.accel,
    }
    fa, fb, ia, ib = run_ab(other, cfg, args.frames)
    rows = perfgate.compare(fa, fb, slowdown, paired=True)
    result = {
        "format": "clsdf-profile-ab/1",
        "scene": str(scene.path),
        "frames": args.frames,
        "a": {**ia, "root": str(other), "frame_ms": fa},
        "b": {**ib, "root": str(THIS), "frame_ms": fb},
        "gate": perfgate.gate_json(rows, slowdown, paired=True),
    }
    if json_file is not None:
        perfgate.write_json(json_file, result)
    if args.json == "-":
        print(json.dumps(result, indent=2))
    else:
        print(
            f"{scene.path}: {ib['width']}x{ib['height']}, {ib['device']}, {args.frames} frames each, interleaved"
        )
        print(f"  A: {other}")
        print(f"  B: {THIS} (this checkout)")
        print(f"B / A: {perfgate.statistic(True)}")
        print(perfgate.table(rows, "A", "B"))
        if json_file is not None:
            print(f"wrote {json_file}")
        print(perfgate.verdict_line(rows, slowdown))
    return 1 if any(r.slower for r in rows) else 0
