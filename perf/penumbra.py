"""Soft-shadow estimators against the exact penumbra of a sphere light (float64 twins, no device).

    ./run python -m perf.penumbra [--json PATH]

The figures behind kernels/include/penumbra.h's choices. For a sphere light over the floor y = 0 with a sphere
blocker (r 0.5 at height 1.5, the geometry of tests/stages/test_penumbra.py) and with a straight box edge (a
slab 1 thick whose edge runs along z at x = 0, light straight above), each estimator's visible fraction on a
grid of floor points against the exact one (sphere: the overlap of two spherical caps; box: the light's cap
sampled in solid angle, 201 x 201, each direction tested against the box): mean error over the penumbra's
points (0 < exact < 1), p99 and max over all, mean march steps. Estimators:

- ``disc``: penumbra.h (least x = h / (a s) along the march with least step 0.25 a s, disc fraction at x);
- ``disc c=...``: the same with another least step; ``disc+aaltonen``: with the closest-approach estimate of
  S. Aaltonen (the intersection circle of the last two distance spheres, for steps of any length);
- ``smoothstep``: the same march, smoothstep(-1, 1, x) in place of the disc's fraction;
- ``quilez k=L/R``: the march of before (min(k h / s), outer half only, stop at 1e-3) with k from the light;
- ``exact-x disc`` / ``exact-x smoothstep`` (sphere only): x from the exact closest approach of each ray to the
  blocker, the model without the march's sampling.

Writes JSON (default perf/results/penumbra.json).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from hostsched.stages.shadow import LEAST_ANGLE, MARGIN
from tests.stages.effects_ref import cap_overlap, disc_cover

RESULTS = Path(__file__).resolve().parent / "results"
BLOCKER, BLOCKER_R = np.array([0.0, 1.5, 0.0]), 0.5
BOX_C, BOX_HALF = np.array([-5.0, 1.5, 0.0]), np.array([5.0, 0.5, 5.0])


def _smooth(x: np.ndarray) -> np.ndarray:
    c = np.clip(x, -1.0, 1.0)
    return 0.25 * (1 + c) ** 2 * (2 - c)


def _sd_box(p: np.ndarray) -> np.ndarray:
    q = np.abs(p - BOX_C) - BOX_HALF
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(np.max(q, -1), 0)


def _sd_sphere(p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(p - BLOCKER, axis=-1) - BLOCKER_R


def march(start, light, radius, sdf, c=0.25, aaltonen=False, steps=512):
    """Least x of penumbra.h's march (float64), and the steps taken: ((...), (...))."""
    tl = light - start
    dist = np.linalg.norm(tl, axis=-1)
    ldir = tl / dist[..., None]
    ang = np.maximum(np.minimum(radius / dist, 1.0), LEAST_ANGLE)
    clamp_h = MARGIN * dist
    res, s, n = np.ones(dist.shape), np.zeros(dist.shape), np.zeros(dist.shape)
    ph, dl = np.full(dist.shape, 1e20), np.full(dist.shape, 1e20)
    run = np.ones(dist.shape, bool)
    for _ in range(steps):
        if not run.any():
            break
        h = np.minimum(sdf(start + ldir * s[..., None]), clamp_h)
        d, along = h, s
        if aaltonen:  # the closest approach between the last two samples, dl apart
            y = (dl * dl + h * h - ph * ph) / (2 * dl)
            circle = (h > 0) & (ph > 0) & (y > 0) & (y < h)
            d = np.where(circle, np.sqrt(np.maximum(h * h - y * y, 0)), h)
            along = np.where(circle, s - y, s)
        x = d / (ang * np.maximum(along, 1e-30))
        x = np.where((h <= 0) & (s <= 0), -1.0, x)
        x = np.where(h >= clamp_h, 1.0, x)
        res = np.where(run, np.minimum(res, x), res)
        step = np.maximum(h, c * ang * s)
        ph, dl = np.where(run, h, ph), np.where(run, step, dl)
        s, n = np.where(run, s + step, s), n + run
        run &= (res > -1) & (s < dist)
    return res, n


def quilez(start, light, radius, sdf, steps=512):
    """The march of before with k = L / R: min(k d / t) over the Aaltonen estimate, outer half only."""
    tl = light - start
    dist = np.linalg.norm(tl, axis=-1)
    ldir = tl / dist[..., None]
    k = dist / radius
    clamp_h = 2.0 / k * dist
    res, s, n = np.ones(dist.shape), np.zeros(dist.shape), np.zeros(dist.shape)
    ph = np.full(dist.shape, 1e20)
    run = np.ones(dist.shape, bool)
    for _ in range(steps):
        if not run.any():
            break
        h = np.minimum(sdf(start + ldir * s[..., None]), clamp_h)
        with np.errstate(divide="ignore", invalid="ignore"):  # ph 0: a start on a surface, y NaN, no circle
            y = h * h / (2 * ph)
        circle = y < h
        d = np.where(circle, np.sqrt(np.maximum(h * h - y * y, 0)), h)
        along = np.where(circle, s - y, s)
        r = np.where(h <= 0, 0.0, k * d / np.maximum(along, 1e-30))
        res, ph = np.where(run, np.minimum(res, r), res), np.where(run, h, ph)
        s, n = np.where(run, s + h, s), n + run
        run &= (res > 1e-3) & (s < dist)
    return np.clip(res, 0, 1), n


def exact_sphere(q, light, radius):
    """Visible fraction of the light from points q past the sphere blocker: 1 - cap overlap / light's cap."""
    lc, lb = light - q, BLOCKER - q
    dc, db = np.linalg.norm(lc, axis=-1), np.linalg.norm(lb, axis=-1)
    a_l, a_b = np.arcsin(radius / dc), np.arcsin(BLOCKER_R / db)
    th = np.arccos(np.clip(np.sum(lc * lb, -1) / (dc * db), -1, 1))
    return 1.0 - cap_overlap(a_l, a_b, th) / (2 * np.pi * (1 - np.cos(a_l)))


def exact_box(q, light, radius, n=201):
    """Visible fraction of the light from points q (k, 3) past the box: its cap sampled in solid angle."""
    out = np.empty(len(q))
    u = np.linspace(-1, 1, n)
    uu, vv = np.meshgrid(u, u)
    inside = uu**2 + vv**2 <= 1
    for i, p in enumerate(q):
        lc = light - p
        dist = np.linalg.norm(lc)
        w = lc / dist
        e1 = np.cross(w, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(w, e1)
        ta = np.tan(np.arcsin(radius / dist))
        dirs = w + ta * (uu[inside][:, None] * e1 + vv[inside][:, None] * e2)
        weight = np.sum(dirs * dirs, -1) ** -1.5  # solid angle of a tangent-plane cell
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            t0 = (BOX_C - BOX_HALF - p) / dirs
            t1 = (BOX_C + BOX_HALF - p) / dirs
        near = np.nanmax(np.minimum(t0, t1), -1)
        far = np.nanmin(np.maximum(t0, t1), -1)
        hit = (far >= np.maximum(near, 0)) & (near < dist)
        out[i] = 1.0 - np.sum(weight[hit]) / np.sum(weight)
    return out


def _score(got: np.ndarray, want: np.ndarray, steps: np.ndarray) -> dict:
    pen = (want > 0) & (want < 1)
    err = np.abs(got - want)
    return {
        "penumbra_mean": float(err[pen].mean()),
        "p99": float(np.percentile(err, 99)),
        "max": float(err.max()),
        "steps_mean": float(steps.mean()),
        "penumbra_points": int(pen.sum()),
    }


def run() -> dict:
    """Every estimator on every case: {case: {estimator: scores}}."""
    xs, zs = np.linspace(-0.5, 4.5, 200), np.linspace(-1.2, 1.2, 61)
    gx, gz = np.meshgrid(xs, zs)
    floor = np.stack([gx, np.full(gx.shape, 1e-3), gz], -1)
    line = np.stack([np.linspace(-1.5, 1.5, 301), np.full(301, 1e-3), np.zeros(301)], -1)
    cases = {
        "sphere R 0.6 at (-3, 6, 0)": (floor, np.array([-3.0, 6.0, 0.0]), 0.6, _sd_sphere),
        "sphere R 1.0 at (-2, 4, 0)": (floor, np.array([-2.0, 4.0, 0.0]), 1.0, _sd_sphere),
        "box edge R 0.6 at (0, 6, 0)": (line, np.array([0.0, 6.0, 0.0]), 0.6, _sd_box),
        "box edge R 1.0 at (0, 4, 0)": (line, np.array([0.0, 4.0, 0.0]), 1.0, _sd_box),
    }
    out: dict = {}
    for name, (q, light, radius, blocker) in cases.items():

        def sdf(p, blocker=blocker):
            return np.minimum(p[..., 1], blocker(p))

        sphere = blocker is _sd_sphere
        want = exact_sphere(q, light, radius) if sphere else exact_box(q, light, radius)
        rows: dict = {}
        for c in (0.25, 0.125, 0.5, 1.0):
            x, n = march(q, light, radius, sdf, c=c)
            rows["disc" if c == 0.25 else f"disc c={c}"] = _score(disc_cover(x), want, n)
            if c == 0.25:
                rows["smoothstep"] = _score(_smooth(x), want, n)
        x, n = march(q, light, radius, sdf, aaltonen=True)
        rows["disc+aaltonen"] = _score(disc_cover(x), want, n)
        v, n = quilez(q, light, radius, sdf)
        rows["quilez k=L/R"] = _score(v, want, n)
        if sphere:  # the model alone: x from each ray's exact closest approach to the blocker
            lb, lc = BLOCKER - q, light - q
            db, dc = np.linalg.norm(lb, axis=-1), np.linalg.norm(lc, axis=-1)
            cos = np.sum(lb * lc, -1) / (db * dc)
            sin = np.sqrt(np.maximum(1 - cos * cos, 0))
            x = (db * sin - BLOCKER_R) / (db * cos) / (radius / dc)
            zero = np.zeros(x.shape)
            rows["exact-x disc"] = _score(disc_cover(x), want, zero)
            rows["exact-x smoothstep"] = _score(_smooth(x), want, zero)
        out[name] = rows
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m perf.penumbra", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", default=str(RESULTS / "penumbra.json"))
    a = ap.parse_args(argv)
    out = run()
    for case, rows in out.items():
        print(case)
        print(f"  {'estimator':<20} {'pen. mean':>9} {'p99':>7} {'max':>7} {'steps':>6}")
        for name, r in rows.items():
            line = f"{r['penumbra_mean']:9.4f} {r['p99']:7.4f} {r['max']:7.4f} {r['steps_mean']:6.1f}"
            print(f"  {name:<20} {line}")
    path = Path(a.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
