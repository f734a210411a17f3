"""Deferred effects at divisors 1, 2 and 4: per-stage ms and the image error of undersampling.

    python -m perf.effects [--quick] [--json PATH] [--frames N] [--scene PATH]

For the talk's scene (``scenes/room.toml``) at 640x360 (``--quick``: 320x180, fewer frames), renders with
shadow and AO both at divisor 1, 2 and 4 (bilateral upsampling) and, at divisor 2 and 4, with every upsampling
method. Reports per-stage median ms over the frames (warm: programs are built and one frame is run before
timing), and the error of each colour image and of the shadow/AO factors against divisor 1: PSNR and FLIP
(``clsdf.metrics``, FLIP from the ``flip-evaluator`` package). The "undersampling ratio" is the effects' time
(light_cull + shadow + ao + upsample) at divisor 1 over that at each divisor: the talk's undersampling step
(20 objects on a GTX 980: 154 ms to 60 ms for the whole frame).

Writes JSON (default ``perf/effects.json``) and, where matplotlib is installed, a PNG beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

EFFECT_STAGES = ("light_cull", "shadow", "ao", "upsample")
REPO = Path(__file__).resolve().parent.parent


def _frames(r, n: int) -> tuple[dict[str, float], object]:
    r.render(("color", "shadow", "ao"))  # warm-up: first-use allocations
    per: dict[str, list[float]] = {}
    f = None
    for _ in range(n):
        f = r.render(("color", "shadow", "ao"))
        for k, v in f.timings.items():
            per.setdefault(k, []).append(v)
    return {k: float(np.median(v)) for k, v in per.items()}, f


def run(scene_path: Path, width: int, height: int, frames: int) -> dict:
    from clsdf.metrics import flip, psnr
    from clsdf.render import Renderer
    from clsdf.scene import Scene
    from clsdf.settings import Settings

    sc = Scene.load(scene_path)
    rows = []
    ref = None
    for div in (1, 2, 4):
        for method in ("bilateral",) if div == 1 else ("bilateral", "bilinear", "gaussian", "nearest"):
            s = Settings.build(
                overrides={"shadow.divisor": div, "ao.divisor": div, "upsample.method": method}
            )
            r = Renderer(sc, settings=s, width=width, height=height)
            ms, f = _frames(r, frames)
            rgb = f.rgb8().astype(np.float32) / 255.0
            row = {
                "divisor": div,
                "method": method,
                "ms": ms,
                "effects_ms": sum(ms.get(k, 0.0) for k in EFFECT_STAGES),
                "total_ms": sum(v for k, v in ms.items() if k != "readback"),
            }
            if ref is None:
                ref = (rgb, f.aovs["shadow"], f.aovs["ao"])
            else:
                row["psnr_color"] = psnr(rgb, ref[0])
                try:
                    row["flip_color"] = flip(rgb, ref[0])[0]
                except ImportError:
                    row["flip_color"] = None
                for k, a in (("shadow", f.aovs["shadow"]), ("ao", f.aovs["ao"])):
                    e = np.abs(a - ref[1 if k == "shadow" else 2])
                    row[f"{k}_mean_abs"] = float(e.mean())
                    row[f"{k}_p99_abs"] = float(np.percentile(e, 99))
            rows.append(row)
            print(
                f"divisor {div} {method:<9} effects {row['effects_ms']:8.2f} ms  "
                f"total {row['total_ms']:8.2f} ms"
                + (
                    f"  PSNR {row['psnr_color']:6.2f} dB  FLIP {row['flip_color'] or float('nan'):.4f}"
                    if "psnr_color" in row
                    else ""
                ),
                flush=True,
            )
    base = rows[0]["effects_ms"]
    for row in rows:
        row["undersampling_ratio"] = base / row["effects_ms"] if row["effects_ms"] > 0 else None
    return {"scene": str(scene_path), "width": width, "height": height, "frames": frames, "rows": rows}


def _plot(data: dict, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    rows = [r for r in data["rows"] if r["method"] == "bilateral"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    divs = [r["divisor"] for r in rows]
    bottom = np.zeros(len(rows))
    for st in EFFECT_STAGES:
        v = np.array([r["ms"].get(st, 0.0) for r in rows])
        a.bar([str(d) for d in divs], v, bottom=bottom, label=st)
        bottom += v
    a.set_xlabel("divisor (shadow and AO)")
    a.set_ylabel("ms per frame")
    a.legend()
    for m in ("bilateral", "bilinear", "gaussian", "nearest"):
        rr = [r for r in data["rows"] if r["method"] == m and "psnr_color" in r]
        b.plot([r["divisor"] for r in rr], [r["psnr_color"] for r in rr], "o-", label=m)
    b.set_xlabel("divisor")
    b.set_ylabel("colour PSNR vs divisor 1 (dB)")
    b.legend()
    fig.suptitle(f"effects, {Path(data['scene']).name} {data['width']}x{data['height']}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.effects", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="320x180 and 2 frames")
    ap.add_argument("--json", default=str(REPO / "perf" / "effects.json"), help="output JSON path")
    ap.add_argument("--frames", type=int, default=None, help="timed frames per configuration (default 5)")
    ap.add_argument("--scene", default=str(REPO / "scenes" / "room.toml"))
    a = ap.parse_args(argv)
    w, h = (320, 180) if a.quick else (640, 360)
    frames = a.frames or (2 if a.quick else 5)
    data = run(Path(a.scene), w, h, frames)
    out = Path(a.json)
    from clsdf.atomic import atomic_path

    with atomic_path(out) as tmp:
        Path(tmp).write_text(json.dumps(data, indent=2))
    png = out.with_suffix(".png")
    if _plot(data, png):
        print(f"wrote {out} and {png}")
    else:
        print(f"wrote {out} (no plot: matplotlib is not installed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
