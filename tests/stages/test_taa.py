"""taa: Halton jitter, reprojection, history rejection, convergence toward supersampling, and resets.

Stage tests drive the resolve kernel with numpy frames (exact motion, known colours); renderer tests run the
whole frame graph (jittered trace, velocity, resolve, the persistent history in the pool).
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from clsdf.render import Renderer
from clsdf.settings import Settings
from hostsched.features import FeatureSet
from hostsched.profile import Profiler
from hostsched.stages.taa import Taa, TaaParams, halton, jitter
from tests.util import scene


def test_halton():
    assert [halton(i, 2) for i in (1, 2, 3, 4)] == [0.5, 0.25, 0.75, 0.125]
    assert np.allclose([halton(i, 3) for i in (1, 2, 3, 4)], [1 / 3, 2 / 3, 1 / 9, 4 / 9])
    js = np.array([jitter(k, 16) for k in range(32)])
    assert np.all((js >= -0.5) & (js < 0.5))
    assert np.array_equal(js[:16], js[16:])  # a cycle of 16
    assert len({tuple(j) for j in js[:16]}) == 16
    with pytest.raises(ValueError):
        halton(0, 2)


class _Resolve:
    """The resolve kernel over host frames, ping-ponging its own history like the graph does."""

    def __init__(self, device, w, h, **params):
        self.dev, self.w, self.h = device, w, h
        self.stage = Taa(device.context, FeatureSet(pw=device.profile.packet), TaaParams(**params))
        self.hist = np.zeros((h, w, 4), np.float32)

    def __call__(self, color, vel, depth):
        ctx, q = self.dev.context, self.dev.queue
        mf = cl.mem_flags

        def up(a):
            return cl.Buffer(
                ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, np.float32)
            )

        out = cl.Buffer(ctx, mf.WRITE_ONLY, self.w * self.h * 16)
        nxt = cl.Buffer(ctx, mf.WRITE_ONLY, self.w * self.h * 16)
        self.stage.enqueue(
            Profiler(), q, self.w, self.h, up(color), up(vel), up(depth), up(self.hist), out, nxt
        )
        res = np.empty((self.h, self.w, 4), np.float32)
        cl.enqueue_copy(q, res, out)
        cl.enqueue_copy(q, self.hist, nxt)
        return res


def _disc_frame(w, h, cx, radius, speed):
    """A red disc at x = cx over a grey ramp; its pixels move ``speed`` px/frame to the right."""
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    inside = (xs - cx) ** 2 + (ys - h / 2) ** 2 < radius**2
    bg = np.stack([0.2 + 0.3 * xs / w, 0.25 + 0.0 * xs, 0.3 - 0.1 * xs / w, np.ones_like(xs)], -1)
    col = np.where(inside[..., None], np.array([1.0, 0.2, 0.1, 1.0]), bg)
    vel = np.zeros((h, w, 2))
    vel[inside, 0] = speed
    depth = np.where(inside, 1.0, 5.0)
    return col, vel, depth, inside, bg


@pytest.mark.parametrize("mode", ["clamp", "clip"])
def test_moving_object_leaves_no_ghost(device, mode):
    w, h, speed, radius = 64, 16, 3.0, 4.0
    res = _Resolve(device, w, h, mode=mode, feedback=0.1)
    ever = np.zeros((h, w), bool)
    naive = None  # the same blend without reprojection or rejection: what a ghost looks like
    for k in range(14):
        col, vel, depth, inside, bg = _disc_frame(w, h, 8.0 + speed * k, radius, speed)
        out = res(col, vel, depth)
        naive = col if naive is None else 0.9 * naive + 0.1 * col
        ever |= inside
    # Where the disc was and is no longer (nor next to it, in the 3x3 the clamp looks at).
    near = np.zeros_like(inside)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near |= np.roll(np.roll(inside, dy, 0), dx, 1)
    vacated = ever & ~near
    assert vacated.sum() > 60
    assert np.abs(naive - bg)[vacated][:, :3].max() > 0.1  # a trail would show
    assert np.abs(out - bg)[vacated][:, :3].max() < 0.01
    # The disc itself is carried by its velocity: its interior matches the current frame.
    assert np.abs(out - col)[inside][:, :3].mean() < 0.05


def test_reprojection_follows_integer_motion(device):
    # The whole picture pans by (2, 1) px per frame: reprojected history lines up exactly with the new frame.
    w, h = 40, 24
    res = _Resolve(device, w, h, mode="clamp", feedback=0.1)
    for k in range(6):
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
        u, v = xs - 2 * k, ys - k  # pattern coordinates
        col = np.stack(
            [
                0.5 + 0.4 * np.sin(0.3 * u),
                0.5 + 0.4 * np.cos(0.2 * v),
                0.5 + 0.2 * np.sin(0.1 * (u + v)),
                np.ones_like(u),
            ],
            -1,
        )
        vel = np.broadcast_to(np.array([2.0, 1.0]), (h, w, 2))
        out = res(col, vel, np.ones((h, w)))
    interior = (slice(6, h), slice(12, w))  # pixels whose history stayed on screen for every frame
    assert np.abs(out - col)[interior][..., :3].max() < 1e-4


def _psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((np.clip(a, 0, 1) - np.clip(b, 0, 1)) ** 2))


def _edges_scene():
    return scene(
        [
            {
                "shape": {"box": {"size": [1.6, 1.6, 1.6]}},
                "position": [0.0, 0.0, 0.0],
                "rotation": [20.0, 35.0, 10.0],
                "material": "white",
            },
            {"shape": {"sphere": {"radius": 0.6}}, "position": [1.3, 0.6, 0.4], "material": "dark"},
        ],
        materials={"white": {"color": [0.9, 0.9, 0.9]}, "dark": {"color": [0.05, 0.1, 0.4]}},
        lights=[{"position": [3.0, 4.0, 5.0], "color": [1.0, 1.0, 1.0], "intensity": 1.0}],
        camera={"resolution": [32, 24]},
        settings={"shadow.enabled": 0, "ao.enabled": 0},
    )


def test_static_scene_converges_toward_supersampling(device):
    sc = _edges_scene()
    base = Settings.build(scene_settings=sc.settings)
    plain = Renderer(sc, device=device, settings=base)
    # 16x supersampling: a 4x4 stratified grid of sub-pixel offsets, averaged.
    offs = [((i + 0.5) / 4 - 0.5, (j + 0.5) / 4 - 0.5) for j in range(4) for i in range(4)]
    ref = np.mean([plain.render(("color",), jitter=o).color for o in offs], 0)[..., :3]
    aliased = plain.render(("color",)).color[..., :3]
    taa = Renderer(sc, device=device, settings=base.replace(**{"taa.enabled": 1}))
    psnr = {}
    for k in range(1, 33):
        c = taa.render(("color",)).color[..., :3]
        if k in (1, 4, 16, 32):
            psnr[k] = _psnr(c, ref)
    p0 = _psnr(aliased, ref)
    assert psnr[4] > psnr[1] and psnr[16] > psnr[4], psnr
    # Measured (PoCL, 32x24): aliased 24.9 dB; TAA 24.1, 30.0, 34.9, 34.9 dB after 1, 4, 16, 32 frames.
    assert psnr[32] > p0 + 6.0, (p0, psnr)


def test_cut_and_resize_reset_history(device):
    sc = _edges_scene()
    base = Settings.build(scene_settings=sc.settings)
    plain = Renderer(sc, device=device, settings=base).render(("color",)).color
    taa = Renderer(sc, device=device, settings=base.replace(**{"taa.enabled": 1}))
    for _ in range(5):
        c = taa.render(("color",)).color
    assert np.abs(c - plain)[..., :3].max() > 0.05  # the history changed the picture
    taa.cut()
    c = taa.render(("color",), jitter=(0.0, 0.0)).color
    assert np.abs(c - plain)[..., :3].max() < 1e-6  # no history: this frame alone
    for _ in range(3):
        taa.render(("color",))
    taa.width, taa.height = 24, 16  # a resize: the pool reallocates the history, zero-filled
    small = Renderer(sc, device=device, settings=base, width=24, height=16).render(("color",)).color
    c = taa.render(("color",), jitter=(0.0, 0.0)).color
    assert "taa_history" in taa.pool.last_resets
    assert np.abs(c - small)[..., :3].max() < 1e-6
