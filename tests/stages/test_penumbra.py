"""Lights with a size: the shadow AOV against the geometric penumbra of a sphere light over a plane.

A sphere light of radius R and a sphere blocker of radius r over the plane y = 0. The reference is float64
geometry: per pixel, the fraction of the light's solid angle that the blocker leaves visible from where the
shadow ray starts (the exact overlap of two spherical caps); and along the symmetry line (z = 0, the plane of
the light's centre, the blocker's centre and the normal), the umbra and penumbra from similar triangles, where
the lines tangent to both circles cross the floor (external tangents: umbra; internal: the penumbra's outer
edge). Rendered through clsdf.render.Renderer at 96x63 (an odd height puts an image row on z = 0), shadows at full resolution, AO off.

Measured (PoCL on the 2-core EPYC, packet 8 and 1 alike; light R 0.6 at 7.5 units, blocker r 0.5 at height
1.5): visible fraction within 0.018 on average over the penumbra's 753 pixels, at most 0.038, the
straight-edge-over-a-disc model of penumbra.h against a round blocker (its float64 twin gives the same);
on the symmetry line every umbra and penumbra edge of similar triangles (penumbra widths 0.35 and 0.66 units,
7 and 13 pixels) lies between the pixel centres on either side of it. A light of radius 0 leaves partial
pixels only next to the hard boundary (within one pixel). Two lights of radius 0.25 and 1.0 in one scene:
each plane is what its light alone gives, bit for bit. The naive kernel and the deferred stage (divisor 1)
agree to the deferred 8-bit factors: colours within 1.3e-3. Tolerances below are those figures with margin.
"""

from __future__ import annotations

import numpy as np

from clsdf.render import Renderer
from clsdf.settings import Settings
from tests.stages.effects_ref import cap_overlap
from tests.util import scene

PLANE = {"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": 0.0}}}
BLOCKER, BLOCKER_R = np.array([0.0, 1.5, 0.0]), 0.5
LIGHT = np.array([-3.0, 6.0, 0.0])
CAM = {"position": [1.0, 5.0, 3.0], "target": [1.0, 0.0, 0.0], "resolution": [96, 63], "fov": 30.0}
WIDE = {"position": [0.0, 6.0, 4.0], "target": [0.0, 0.0, 0.0], "resolution": [96, 63], "fov": 40.0}
BASE = {"ao.enabled": 0, "shadow.divisor": 1, "shadow.max_steps": 128, "trace.far": 100.0}
# Of the penumbra's width, for its edges on the symmetry line (measured: 0, each inside its bracket).
TOL = 0.05
OBJECTS = [PLANE, {"shape": {"sphere": {"radius": BLOCKER_R}}, "position": BLOCKER.tolist()}]


def _render(dev, lights, camera=CAM, level="deferred", aovs=("depth", "normal", "id", "shadow"), **settings):
    sc = scene(OBJECTS, camera=camera, lights=[{"position": list(p), "radius": r} for p, r in lights])
    s = Settings.build(overrides={**BASE, "accel.level": level, **settings})
    r = Renderer(sc, device=dev, settings=s)
    return r, r.render(aovs)


def _floor(r, f):
    """Floor pixels, and where their shadow rays start (world, float64), and the ground spacing of a pixel."""
    cam = r.camera()
    t = f.aovs["depth"].astype(np.float64)
    p = cam.rays() * t[..., None] + cam.position
    start = p + f.aovs["normal"].astype(np.float64) * (cam.footprint * t)[..., None]  # shadow.offset 1
    floor = (f.aovs["id"] == 0) & (t > 0)
    return floor, start, cam.footprint * float(np.median(t[floor]))


def visible(q, light, radius):
    """Exact visible fraction of a sphere light (centre ``light``, ``radius``) from points q past the blocker."""
    lc, lb = light - q, BLOCKER - q
    dc, db = np.linalg.norm(lc, axis=-1), np.linalg.norm(lb, axis=-1)
    a_l, a_b = np.arcsin(radius / dc), np.arcsin(BLOCKER_R / db)
    th = np.arccos(np.clip(np.sum(lc * lb, -1) / (dc * db), -1, 1))
    return 1.0 - cap_overlap(a_l, a_b, th) / (2 * np.pi * (1 - np.cos(a_l)))


def tangent_crossings(light, radius, y0):
    """Where the lines tangent to the light's and the blocker's circles in the plane z = 0 cross y = y0 (where
    the shadow rays start): the penumbra's outer edges (internal tangents) and the umbra's (external), each
    sorted by x."""
    lc, bc = np.asarray(light, np.float64)[:2], BLOCKER[:2]
    d = lc - bc
    phi, dl = np.arctan2(d[1], d[0]), np.linalg.norm(d)
    out = {}
    for name, k in (("outer", radius + BLOCKER_R), ("umbra", radius - BLOCKER_R)):
        xs = []
        for pm in (1.0, -1.0):
            ang = phi + pm * np.arccos(k / dl)
            # the line n.p = c has n.light - c = radius and n.blocker - c = +-r: n.(light - blocker) = k
            n = np.array([np.cos(ang), np.sin(ang)])
            c = n @ lc - radius
            xs.append((c - n[1] * y0) / n[0])
        out[name] = np.sort(xs)
    return out["outer"], out["umbra"]


def _line_edges(floor, start, shadow, spacing):
    """On the symmetry line, where the factor (8 bits) changes class: lit (1), partial, dark (0). The camera's
    right vector is the x axis, so an image row is a line of constant z: the row on z = 0. Returns, in x order,
    the brackets (x of the last pixel centre before, x of the first after) of the four class changes: the
    near penumbra's outer edge, the umbra's two edges, the far penumbra's outer edge; and the height the
    row's shadow rays start at (one footprint above the floor)."""
    z = np.where(floor, np.abs(start[..., 2]), np.inf)
    row = int(np.argmin(z.min(axis=1)))
    assert z[row][floor[row]].max() < 1e-4 * spacing
    on = floor[row]
    x, v, y0 = start[row, :, 0][on], shadow[row][on], float(start[row, :, 1][on].mean())
    order = np.argsort(x)
    x, v = x[order], v[order]
    cls = np.where(v < 0.5 / 255, 0, np.where(v > 1 - 0.5 / 255, 2, 1))
    change = np.flatnonzero(np.diff(cls) != 0)
    return [(x[i], x[i + 1]) for i in change], [(cls[i], cls[i + 1]) for i in change], y0


def test_sphere_light_penumbra_is_the_geometric_one(dev):
    radius = 0.6
    r, f = _render(dev, [(LIGHT, radius)])
    floor, start, spacing = _floor(r, f)
    got = f.aovs["shadow"].astype(np.float64)
    want = visible(start, LIGHT, radius)
    pen = floor & (want > 0) & (want < 1)
    err = np.abs(got - want)
    assert pen.sum() > 300, pen.sum()
    assert err[pen].mean() < 0.025 and err[floor].max() < 0.06, (err[pen].mean(), err[floor].max())

    # Umbra and penumbra on the symmetry line, from similar triangles: each edge lies between the pixel
    # centres on either side of it, within TOL of that side's penumbra width (the 8-bit factor reads 1 until
    # 0.2 % of the light is hidden, 0.035 light radii inside the edge of a straight blocker: 1.75 % of the width).
    edges, classes, y0 = _line_edges(floor, start, got, spacing)
    outer, umbra = tangent_crossings(LIGHT, radius, y0)
    assert classes == [(2, 1), (1, 0), (0, 1), (1, 2)], classes
    w_near, w_far = umbra[0] - outer[0], outer[1] - umbra[1]
    assert 0.3 < w_near < w_far  # the far side is farther from the blocker: wider
    want_x, widths = (outer[0], umbra[0], umbra[1], outer[1]), (w_near, w_near, w_far, w_far)
    for (lo, hi), x, w in zip(edges, want_x, widths, strict=True):
        assert lo - TOL * w <= x <= hi + TOL * w, (lo, x, hi, w)


def test_radius_zero_is_a_hard_shadow(dev):
    r, f = _render(dev, [(LIGHT, 0.0)])
    floor, start, spacing = _floor(r, f)
    got = f.aovs["shadow"]
    # The exact hard shadow: the segment from the start to the light's centre meets the blocker.
    seg = LIGHT - start
    s = np.clip(np.sum((BLOCKER - start) * seg, -1) / np.sum(seg * seg, -1), 0, 1)
    dark = np.linalg.norm(start + seg * s[..., None] - BLOCKER, axis=-1) < BLOCKER_R
    partial = floor & (got > 0) & (got < 1)
    # A partial pixel lies on the boundary: a 3x3 neighbour on the floor falls on the other side of it.
    pad = np.pad(dark, 1, mode="edge")
    other = np.zeros_like(dark)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            other |= pad[1 + dy : 1 + dy + dark.shape[0], 1 + dx : 1 + dx + dark.shape[1]] != dark
    assert dark[floor].sum() > 200 and (other & floor).sum() > 40
    assert np.all(other[partial]), np.argwhere(partial & ~other)
    assert np.all(got[floor & ~other] == np.where(dark, 0.0, 1.0)[floor & ~other])
    # On the symmetry line: lit, dark, lit, with at most one partial pixel at each edge, each edge of the point
    # light's shadow cone between the pixel centres on either side of it.
    edges, classes, y0 = _line_edges(floor, start, got, spacing)
    cone = tangent_crossings(LIGHT, 0.0, y0)[0]
    assert [c for c in classes if c[0] != 1] == [(2, 0), (0, 2)] or len(classes) <= 4, classes
    lo, hi = edges[0][0], edges[len(edges) // 2 - 1][1]
    assert lo <= cone[0] <= hi and hi - lo <= 2 * spacing, (lo, cone[0], hi)
    lo, hi = edges[len(edges) // 2][0], edges[-1][1]
    assert lo <= cone[1] <= hi and hi - lo <= 2 * spacing, (lo, cone[1], hi)


def test_two_lights_each_cast_their_own_penumbra(device):
    """Measured: visible fraction within 0.008 / 0.027 on average over each penumbra (at most 0.017 / 0.059):
    the larger light, 0.15 rad across, departs more from the straight-edge model against the round blocker."""
    lights = [(LIGHT, 0.25), (np.array([3.0, 6.5, 0.5]), 1.0)]
    r, f = _render(device, lights, camera=WIDE)
    floor, start, _ = _floor(r, f)
    got = f.aovs["shadow"].astype(np.float64)
    assert got.shape == (63, 96, 2)
    partial = []
    for i, ((c, radius), mean_tol) in enumerate(zip(lights, (0.012, 0.035), strict=True)):
        want = visible(start, c, radius)
        pen = floor & (want > 0) & (want < 1)
        err = np.abs(got[..., i] - want)
        assert pen.sum() > 80 and err[pen].mean() < mean_tol and err[floor].max() < 0.08, (i, err[pen].mean())
        partial.append(((got[..., i] > 0) & (got[..., i] < 1) & floor).sum())
        # Each light's plane is what that light alone gives.
        alone = _render(device, [(c, radius)], camera=WIDE)[1].aovs["shadow"]
        assert np.array_equal(alone, f.aovs["shadow"][..., i])
    assert partial[1] > 2.5 * partial[0], partial


def test_naive_agrees_with_the_deferred_stage(dev):
    lights = [(LIGHT, 0.6), (np.array([3.0, 6.5, 0.5]), 0.0)]
    a = _render(dev, lights, camera=WIDE, level="naive", aovs=("color",))[1].color
    b = _render(dev, lights, camera=WIDE, level="deferred", aovs=("color",))[1].color
    off = {"shadow.enabled": 0}
    lit = _render(dev, lights, camera=WIDE, level="deferred", aovs=("color",), **off)[1].color
    d = np.abs(a - b)[..., :3]
    assert d.max() <= 3e-3, d.max()  # measured 1.3e-3
    assert np.abs(lit - b)[..., :3].max() > 0.2  # there are shadows, soft and hard, to agree on


def test_light_culling_stays_lossless_with_sized_lights(dev):
    """Samples at the step clamp count as lit (penumbra.h), so lists that leave out every object farther than
    the clamp change no factor, also for a light whose angular radius exceeds the margin (radius 2, 3 units
    and more above the floor: up to 0.67 rad against the margin's 0.25)."""
    from tests.stages.test_light_cull import CAM as CULL_CAM
    from tests.stages.test_light_cull import _spread

    lights = [{"position": [2.0, 5.0, 1.0], "radius": 0.3}, {"position": [-4.0, 3.0, -2.0], "radius": 2.0}]
    out = []
    for cull in (1, 0):
        s = {**BASE, "light_cull.enabled": cull}
        r = Renderer(
            scene(_spread(), camera=CULL_CAM, lights=lights), device=dev, settings=Settings.build(overrides=s)
        )
        assert ("light_cull" in r.info()["stages"]) == bool(cull)
        out.append(r.render(("shadow",)).aovs["shadow"])
    assert np.array_equal(out[0], out[1]), np.abs(out[0] - out[1]).max()
    for i in range(2):
        assert 0 < np.mean((out[0][..., i] > 0) & (out[0][..., i] < 1)) < 0.9  # penumbrae to lose
