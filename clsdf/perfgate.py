"""Performance gates: per-stage frame times of two runs, their ratio, and whether it is beyond the noise.

The statistics, per stage (and ``frame``, the sum of the stages of one frame), both with a 95 % bootstrap
percentile interval (10,000 resamples, a fixed seed, so one pair of runs always gets one verdict):

- ``--baseline`` (two runs at different times): the ratio of medians ``median(test) / median(base)`` over
  each run's timed frames; each run's frames are resampled with replacement on their own.
- ``--ab`` (two builds interleaved frame by frame): the median of the per-pair ratios ``test[i] / base[i]``
  of frames timed next to each other; the pairs are resampled. Load that changes over the run falls on both
  frames of a pair and cancels in their ratio.

A stage is *slower* when the whole interval lies above ``max_slowdown``: the ratio is beyond the threshold
and beyond what the frames' own spread explains; and when its median grew by at least ``MIN_SHARE`` of the
base frame's median, so that a stage of a few hundredths of a millisecond (a readback) cannot fail a gate on
a slowdown that the frame does not feel (without that floor, two renderers of one build interleaved as the
test suite runs them flagged 4 of 60 trials, nearly all on readback, AO or shade: perf/README.md,
gate_noise). Measured with ``python -m perf.gate_noise`` (room 160x90, PoCL on the shared 2-core EPYC at
load average 7-9, 20 frames a run, threshold 1.10): two runs of one build give a false alarm in 1 of 80
trials interleaved (the paired statistic), in 11 of 60 one after the other:
there the load moved the whole frame by 0.29x to 1.82x between runs a second apart, which no statistic over
the frames of one run can see. On a shared machine gate with ``--ab``; keep ``--baseline`` for a quiet one.
"""

from __future__ import annotations

import json
import math
import os
import statistics
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .errors import UserError

RESAMPLES = 10_000
MIN_SHARE = 0.01  # a slower stage costs the frame at least this share of its median (see the module)
LEVEL = 0.95
FORMAT = "clsdf-profile/1"  # the "format" of a profile JSON that --baseline reads


@dataclass(frozen=True)
class StageRatio:
    """One stage of two runs: medians in ms, the ratio of medians, its bootstrap interval, the verdict."""

    stage: str
    base_ms: float
    test_ms: float
    ratio: float
    lo: float
    hi: float
    slower: bool


def interleave(
    a: Callable[[], dict[str, float]], b: Callable[[], dict[str, float]], frames: int
) -> tuple[list[dict[str, float]], list[dict[str, float]]]:
    """``frames`` frames of each of two renderers (each a call returning one frame's stage ms), one at a time
    in the order A B, B A, A B, ...: pair ``i`` is timed next to each other, and neither side always first."""
    fa: list[dict[str, float]] = []
    fb: list[dict[str, float]] = []
    for i in range(frames):
        if i % 2 == 0:
            fa.append(a())
            fb.append(b())
        else:
            fb.append(b())
            fa.append(a())
    return fa, fb


def stage_samples(frames: list[dict[str, float]]) -> dict[str, np.ndarray]:
    """Per-stage ms over ``frames`` (``[{stage: ms}, ...]``, as ``Profiler.frames()``) plus ``frame``, the
    per-frame sum; a stage is sampled over the frames in which it ran."""
    stages = list(dict.fromkeys(s for f in frames for s in f))
    out = {s: np.array([f[s] for f in frames if s in f], np.float64) for s in stages}
    out["frame"] = np.array([sum(f.values()) for f in frames], np.float64)
    return out


def ratio_interval(
    base: np.ndarray,
    test: np.ndarray,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = 0,
    quantile: float = 0.5,
    paired: bool = False,
) -> tuple[float, float, float]:
    """``Q(test) / Q(base)`` for ``Q`` the ``quantile`` over frames (0.5: the median) and its bootstrap
    percentile interval at ``level`` (see the module).

    ``paired``: frames ``base[i]`` and ``test[i]`` were timed together (``--ab``); the statistic is then
    ``Q(test[i] / base[i])`` and the bootstrap resamples pairs.
    """
    b = np.asarray(base, np.float64)
    t = np.asarray(test, np.float64)
    rng = np.random.default_rng(seed)
    q = (1.0 - level) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        if paired:
            r = t / b
            boot = np.quantile(r[rng.integers(0, r.size, (resamples, r.size))], quantile, axis=1)
            point = float(np.quantile(r, quantile))
        else:
            mb = np.quantile(b[rng.integers(0, b.size, (resamples, b.size))], quantile, axis=1)
            mt = np.quantile(t[rng.integers(0, t.size, (resamples, t.size))], quantile, axis=1)
            boot = mt / mb
            point = float(np.quantile(t, quantile) / np.quantile(b, quantile))
    lo, hi = np.quantile(boot, [q, 1.0 - q])
    return point, float(lo), float(hi)


def is_slower(lo: float, base_ms: float, test_ms: float, frame_ms: float, max_slowdown: float) -> bool:
    """The verdict on one stage: its interval's low end ``lo`` above ``max_slowdown``, and its median grown
    from ``base_ms`` to ``test_ms`` by at least MIN_SHARE of the base frame's median ``frame_ms``."""
    return lo > max_slowdown and test_ms - base_ms >= MIN_SHARE * frame_ms


def compare(
    base_frames: list[dict[str, float]],
    test_frames: list[dict[str, float]],
    max_slowdown: float,
    paired: bool = False,
) -> list[StageRatio]:
    """Every stage timed in both runs, in the test run's order, ``frame`` last; ``slower`` by is_slower.

    ``paired``: frame ``i`` of each run were timed next to each other (``--ab``); a stage's pairs are the
    frames in which it ran in both.
    """
    if paired:
        pairs = list(zip(base_frames, test_frames, strict=True))
        b: dict[str, np.ndarray] = {}
        t: dict[str, np.ndarray] = {}
        for s in dict.fromkeys(k for _, f in pairs for k in f):
            both = [(x[s], y[s]) for x, y in pairs if s in x and s in y]
            b[s] = np.array([x for x, _ in both], np.float64)
            t[s] = np.array([y for _, y in both], np.float64)
        b["frame"] = np.array([sum(x.values()) for x, _ in pairs], np.float64)
        t["frame"] = np.array([sum(y.values()) for _, y in pairs], np.float64)
    else:
        b, t = stage_samples(base_frames), stage_samples(test_frames)
    rows = []
    frame_ms = float(np.median(b["frame"])) if b["frame"].size else 0.0
    for s in [*(s for s in t if s != "frame"), "frame"]:
        if s not in b or b[s].size == 0 or t[s].size == 0:
            continue
        r, lo, hi = ratio_interval(b[s], t[s], paired=paired)
        mb, mt = float(np.median(b[s])), float(np.median(t[s]))
        rows.append(StageRatio(s, mb, mt, r, lo, hi, is_slower(lo, mb, mt, frame_ms, max_slowdown)))
    return rows


def table(rows: list[StageRatio], base: str = "base", test: str = "test") -> str:
    """Aligned text: stage, the two medians, the ratio with its 95 % interval, and ``SLOWER`` marks."""
    w = max([5, *(len(r.stage) for r in rows)])
    lines = [f"{'stage':<{w}}  {base + ' ms':>10}  {test + ' ms':>10}  {'ratio':>6}  {'95% interval':>15}"]
    for r in rows:
        mark = "  SLOWER" if r.slower else ""
        lines.append(
            f"{r.stage:<{w}}  {r.base_ms:>10.3f}  {r.test_ms:>10.3f}  {r.ratio:>6.3f}  "
            f"[{r.lo:>6.3f}, {r.hi:>6.3f}]{mark}"
        )
    return "\n".join(lines)


def verdict_line(rows: list[StageRatio], max_slowdown: float) -> str:
    """One line: ``FAIL: trace 1.42x [1.38, 1.47] > 1.1, ...`` for each slower stage, or ``ok: ...``."""
    bad = [r for r in rows if r.slower]
    if bad:
        return "FAIL: slower beyond --max-slowdown and the noise: " + ", ".join(
            f"{r.stage} {r.ratio:.3f}x [{r.lo:.3f}, {r.hi:.3f}] > {max_slowdown:g}" for r in bad
        )
    worst = max(rows, key=lambda r: r.lo, default=None)
    tail = f"; highest interval start {worst.stage} {worst.lo:.3f}" if worst else ""
    return f"ok: no stage slower than {max_slowdown:g}x beyond the noise ({len(rows)} compared{tail})"


def statistic(paired: bool) -> str:
    """What the ratio and its interval are, in words."""
    what = "median of per-pair ratios" if paired else "ratio of medians"
    return f"{what}, {LEVEL:.0%} bootstrap percentile interval ({RESAMPLES} resamples)"


def gate_json(rows: list[StageRatio], max_slowdown: float, paired: bool = False) -> dict:
    """The verdict as data."""
    return {
        "ok": not any(r.slower for r in rows),
        "max_slowdown": max_slowdown,
        "statistic": statistic(paired),
        "slower": [r.stage for r in rows if r.slower],
        "stages": [asdict(r) for r in rows],
    }


def check_slowdown(x: float) -> float:
    """``--max-slowdown``: a finite ratio of at least 1."""
    if not (math.isfinite(x) and x >= 1.0):
        raise UserError(f"--max-slowdown {x}: expected a ratio of at least 1, e.g. 1.10 for 10 % slower")
    return x


def load_profile(path: str | os.PathLike) -> dict:
    """A ``clsdf profile --json FILE`` record, checked enough to compare with; UserError names what is wrong."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"--baseline {p}: no such file; record one with: clsdf profile SCENE --json {p}")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"--baseline {p}: not JSON ({exc})") from None
    frames = data.get("frame_ms") if isinstance(data, dict) else None
    ok = (
        isinstance(frames, list)
        and frames
        and all(isinstance(f, dict) and all(isinstance(v, int | float) for v in f.values()) for f in frames)
    )
    if data.get("format") != FORMAT or not ok:
        raise UserError(
            f"--baseline {p}: not a clsdf profile record (format {FORMAT} with frame_ms); "
            "record one with: clsdf profile SCENE --json FILE"
        )
    return data


def check_comparable(base: dict, run: dict, path: str) -> None:
    """The baseline must come from the same device and image size (a UserError names the difference)."""
    for key, what in (("device", "device"), ("width", "width"), ("height", "height")):
        if base.get(key) != run.get(key):
            raise UserError(
                f"--baseline {path}: recorded with {what} {base.get(key)!r}, this run has {run.get(key)!r}; "
                "compare like with like, or run both builds now with --ab OTHER_CHECKOUT"
            )


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write ``data`` as JSON to ``path`` atomically."""
    from .atomic import write_bytes

    write_bytes(path, (json.dumps(data, indent=2) + "\n").encode())


def check_json_path(path: str) -> Path:
    """``--json FILE``: a .json name in an existing directory."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.suffix.lower() != ".json":
        raise UserError(f"--json {p}: expected a .json file name (or --json alone for standard output)")
    if not parent.is_dir():
        raise UserError(f"--json {p}: directory '{parent}' does not exist")
    return p


def medians(frames: list[dict[str, float]]) -> dict[str, float]:
    """Per-stage medians of ``frames``."""
    return {s: statistics.median(v.tolist()) for s, v in stage_samples(frames).items()}


__all__ = [
    "FORMAT",
    "StageRatio",
    "check_comparable",
    "compare",
    "gate_json",
    "interleave",
    "load_profile",
    "ratio_interval",
    "stage_samples",
    "table",
    "verdict_line",
    "write_json",
]
