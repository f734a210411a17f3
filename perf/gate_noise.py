"""False alarms and detections of the performance gate (clsdf/perfgate.py) on this machine.

    python -m perf.gate_noise [--quick] [--trials N] [--frames N] [--json PATH]

Each trial times ``scenes/room.toml`` at 160x90 on the default device in two runs of ``--frames`` frames
each (after one warm-up frame), in this process, each run a fresh Renderer:

- ``baseline``: the two runs one after the other (what ``--baseline`` compares: a record, then a later run);
- ``ab``: the two renderers interleaved frame by frame, A B, B A, ... (what ``--ab`` does, with one build);
- ``slowed``: as each of those, the second run with ``trace.max_steps=4000 trace.hit_epsilon=0.002``.

For each statistic (``median``: ratio of medians; ``p10``: of 10th percentiles; ``paired``: the median of
per-pair ratios, ``ab`` only) and each trial, the verdict at ``--max-slowdown`` 1.10: a false alarm is a
same-build trial with any stage (or the frame) flagged; a detection is a slowed trial with ``trace`` flagged.
Prints the rates and the ratios seen; writes JSON (default ``perf/results/gate_noise.json``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np

from clsdf import perfgate
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings

REPO = Path(__file__).resolve().parent.parent
DEFAULT_JSON = REPO / "perf" / "results" / "gate_noise.json"
SLOW = {"trace.max_steps": 4000, "trace.hit_epsilon": 0.002}
STATS = {"median": {"quantile": 0.5}, "p10": {"quantile": 0.1}, "paired": {"quantile": 0.5, "paired": True}}


def renderer(scene: Scene, slow: bool) -> Renderer:
    s = Settings.build(
        scene_settings=scene.settings, overrides=[f"{k}={v}" for k, v in SLOW.items()] if slow else []
    )
    r = Renderer(scene, settings=s, width=160, height=90)
    r.render(("color",))
    return r


def frames(r: Renderer, n: int) -> list[dict[str, float]]:
    return [r.render(("color",)).timings for _ in range(n)]


def interleaved(a: Renderer, b: Renderer, n: int) -> tuple[list[dict], list[dict]]:
    return perfgate.interleave(lambda: a.render(("color",)).timings, lambda: b.render(("color",)).timings, n)


def verdicts(fa: list[dict], fb: list[dict], t: float, stats: list[str]) -> dict:
    """Per statistic: the stages flagged and the trace and frame ratios with their intervals."""
    sa, sb = perfgate.stage_samples(fa), perfgate.stage_samples(fb)
    out = {}
    for name in stats:
        kw = STATS[name]
        flagged, seen = [], {}
        for s in sb:
            if s not in sa or (kw.get("paired") and sa[s].size != sb[s].size):
                continue
            r, lo, hi = perfgate.ratio_interval(sa[s], sb[s], resamples=4000, **kw)
            mb, mt, mf = (float(np.median(x)) for x in (sa[s], sb[s], sa["frame"]))
            if perfgate.is_slower(lo, mb, mt, mf, t):
                flagged.append(s)
            if s in ("trace", "frame"):
                seen[s] = [r, lo, hi]
        out[name] = {"flagged": flagged, **seen}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 trials of 10 frames")
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--max-slowdown", type=float, default=1.10)
    ap.add_argument("--no-slowed", action="store_true", help="same-build trials only (false alarms)")
    ap.add_argument("--json", default=str(DEFAULT_JSON))
    a = ap.parse_args()
    trials, n = (5, 10) if a.quick else (a.trials, a.frames)
    scene = Scene.load(REPO / "scenes" / "room.toml")
    trials_out = []
    t0 = time.time()
    for i in range(trials):
        rec: dict = {}
        base = renderer(scene, False)
        fa = frames(base, n)
        same = renderer(scene, False)
        rec["baseline"] = verdicts(fa, frames(same, n), a.max_slowdown, ["median", "p10"])
        rec["ab"] = verdicts(*interleaved(base, same, n), a.max_slowdown, list(STATS))
        if not a.no_slowed:
            slow = renderer(scene, True)
            rec["baseline_slowed"] = verdicts(fa, frames(slow, n), a.max_slowdown, ["median", "p10"])
            rec["ab_slowed"] = verdicts(*interleaved(base, slow, n), a.max_slowdown, list(STATS))
        trials_out.append(rec)
        print(
            f"trial {i + 1}/{trials} ({time.time() - t0:.0f} s): "
            + ", ".join(
                f"{k}/{s}: {'+'.join(v['flagged']) or '-'}" for k, d in rec.items() for s, v in d.items()
            ),
            flush=True,
        )
    summary: dict = {}
    for kind in ("baseline", "ab"):
        for s in trials_out[0][kind]:
            fa_rate = sum(bool(t[kind][s]["flagged"]) for t in trials_out) / trials
            same_frame = [t[kind][s]["frame"][0] for t in trials_out]
            row = {"false_alarm_rate": fa_rate, "same_frame_ratio_range": [min(same_frame), max(same_frame)]}
            text = f"{kind + '/' + s:16s} false alarms {fa_rate:6.1%} ({trials} trials)"
            if not a.no_slowed:
                det = sum("trace" in t[kind + "_slowed"][s]["flagged"] for t in trials_out) / trials
                ratios = [t[kind + "_slowed"][s]["trace"][0] for t in trials_out]
                row.update(detection_rate=det, slowed_trace_ratio_median=statistics.median(ratios))
                text += (
                    f"  detections {det:6.1%}  slowed trace ratio (median) {statistics.median(ratios):.2f}"
                )
            summary[f"{kind}/{s}"] = row
            print(f"{text}  same-build frame ratio {min(same_frame):.2f}..{max(same_frame):.2f}")
    out = {
        "scene": "scenes/room.toml",
        "size": [160, 90],
        "frames": n,
        "trials": trials,
        "max_slowdown": a.max_slowdown,
        "slowed": SLOW,
        "device": base.device.profile.name,
        "load_average": os.getloadavg(),
        "summary": summary,
        "trials_detail": trials_out,
    }
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    perfgate.write_json(a.json, out)
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
