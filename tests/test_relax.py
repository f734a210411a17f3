"""Over-relaxed sphere tracing (trace.relax > 1, kernels/include/march.h) against a float64 twin of its steps.

The twin marches the renderer's own primary rays through one sphere: steps of omega * d while consecutive
spheres overlap; where they do not (|d| + the last radius < the step), the step is undone and the plain step
from its start follows at once, with omega 1 from then on. A hit is d < eps * t or d <= 0. The kernel's
steps AOV counts samples, so an undo that sampled the step's start again would show as one more step on every
ray that undid one.
"""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.render import Renderer
from clsdf.settings import Settings
from tests.util import scene

RADIUS = 1.0


def _twin_steps(o: np.ndarray, rays: np.ndarray, omega0: float, eps: float, far: float, max_steps: int):
    """Samples and undone steps per ray of the relaxed march through the sphere (0, RADIUS), float64."""
    n = rays.shape[0]
    t = np.zeros(n)
    pt = np.zeros(n)
    omega = np.full(n, omega0)
    prev_r = np.zeros(n)
    prev_step = np.zeros(n)
    steps = np.zeros(n, np.int64)
    undos = np.zeros(n, np.int64)
    live = np.ones(n, bool)
    for _ in range(max_steps):
        if not live.any():
            break
        d = np.linalg.norm(o + t[:, None] * rays, axis=1) - RADIUS
        steps += live
        fail = live & (omega > 1.0) & (np.abs(d) + prev_r < prev_step)
        undos += fail
        t = np.where(fail, pt + prev_r, t)
        omega = np.where(fail, 1.0, omega)
        ok = live & ~fail
        hit = ok & ((d < eps * t) | (d <= 0.0))
        go = ok & ~hit
        step = d * omega
        pt = np.where(go, t, pt)
        prev_r = np.where(go, np.abs(d), prev_r)
        prev_step = np.where(go, step, prev_step)
        t = np.where(go, t + step, t)
        live &= ~(hit | ((go | fail) & (t >= far)))  # march.h out_far: an undone step's plain one too
        live &= steps < max_steps
    return steps, undos


@pytest.mark.parametrize("level", ["naive", "culled"])
@pytest.mark.parametrize("omega", [1.5, 1.9])
def test_relaxed_steps_match_the_twin(dev, omega, level):
    sc = scene(
        [{"name": "s", "shape": {"sphere": {"radius": RADIUS}}}],
        camera={"position": [0.3, 0.4, 4.0]},
    )
    st = Settings.build(
        scene_settings=sc.settings,
        overrides=[f"trace.relax={omega}", "trace.refine=0", "trace.start_tile=0", f"accel.level={level}"],
    )
    r = Renderer(sc, device=dev, settings=st, width=96, height=72)
    f = r.render(("steps", "depth"))
    got = f.aovs["steps"].astype(np.int64).reshape(-1)
    cam, tp = r.camera(), r.trace_params()
    rays = np.asarray(cam.rays(), np.float64).reshape(-1, 3)
    want, undos = _twin_steps(
        np.asarray(cam.position, np.float64),
        rays,
        omega,
        tp.hit_epsilon * cam.footprint,
        tp.far,
        int(st["trace.max_steps"]),
    )
    hit = f.aovs["depth"].reshape(-1) >= 0
    # the rays that undo a step, among those compared (else the test would say nothing about the undo)
    keep = np.ones_like(hit) if level == "naive" else hit  # culled: a miss in an empty tile is never marched
    assert (undos[keep] > 0).sum() > 100
    # float32 against float64: a ray at a decision's edge could differ by a step (here none did)
    same = got[keep] == want[keep]
    assert same.mean() > 0.995, (same.mean(), got[keep].mean(), want[keep].mean())
    assert abs(got[keep].mean() - want[keep].mean()) < 0.002 * want[keep].mean()
