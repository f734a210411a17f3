"""motion_blur: a translating box, and a static box under a moving camera, against the analytic box-filtered
coverage along the motion (the fraction of the shutter during which each pixel centre sees the box)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clsdf.render import Renderer
from clsdf.settings import Settings
from tests.util import scene

W, H, FOV = 64, 24, 40.0
HALF, FRONT = 0.5, 0.1  # the box's half width and the z of its front face


def _scene(box_x: float, cam_x: float):
    # A flat-faced box before a flat backdrop, no lights: each face is one colour, so colour is coverage.
    return scene(
        [
            {
                "shape": {"box": {"size": [2 * HALF, 1.4, 2 * FRONT]}},
                "position": [box_x, 0.0, 0.0],
                "material": "fg",
            },
            {"shape": {"box": {"size": [40.0, 40.0, 1.0]}}, "position": [0.0, 0.0, -6.0], "material": "bg"},
        ],
        materials={"fg": {"color": [1.0, 1.0, 1.0]}, "bg": {"color": [0.1, 0.1, 0.1]}},
        camera={"position": [cam_x, 0.0, 5.0], "target": [cam_x, 0.0, 0.0], "resolution": [W, H], "fov": FOV},
        settings={
            "shadow.enabled": 0,
            "ao.enabled": 0,
            "motion_blur.enabled": 1,
            "motion_blur.shutter": 1.0,
            "motion_blur.samples": 32,
            "motion_blur.tile": 8,
        },
    )


def _px(x_world: np.ndarray, cam_x: np.ndarray) -> np.ndarray:
    """Pixel x (continuous) of a point on the box's front face."""
    th = math.tan(math.radians(FOV) / 2) * W / H
    return (1 + (x_world - cam_x) / ((5.0 - FRONT) * th)) * W / 2


def _coverage(box0, box1, cam0, cam1, shutter=1.0):
    """Fraction of the shutter (centred on frame 1, linear motion) each pixel centre sees the box for."""
    tau = (np.arange(4000) + 0.5) / 4000 * shutter - shutter / 2
    bx = box1 + (box1 - box0) * tau
    cx = cam1 + (cam1 - cam0) * tau
    lo, hi = _px(bx - HALF, cx), _px(bx + HALF, cx)
    xc = np.arange(W)[:, None] + 0.5
    return np.mean((xc >= lo[None]) & (xc <= hi[None]), 1)


@pytest.mark.parametrize("what", ["object", "camera"])
def test_translating_box_matches_box_filter(device, what):
    box0, cam0 = 0.0, 0.0
    box1, cam1 = (1.2, 0.0) if what == "object" else (0.0, -1.2)
    r = Renderer(_scene(box0, cam0), device=device)
    still = r.render(("color",)).color[H // 2, :, 0]
    fg, bg = still.max(), still.min()  # the two flat colours
    assert fg - bg > 0.05
    if what == "object":
        r.set_transform(0, position=[box1, 0.0, 0.0])
    else:
        r.set_camera(position=[cam1, 0.0, 5.0], target=[cam1, 0.0, 0.0])
    f = r.render(("color", "velocity"))
    cov = (f.color[H // 2 - 3 : H // 2 + 3, :, 0] - bg) / (fg - bg)
    ref = _coverage(box0, box1, cam0, cam1)
    blur_px = abs(_px(np.array(box1), np.array(cam1)) - _px(np.array(box0), np.array(cam0)))
    assert 7.0 < blur_px < 16.0  # within the 2 x tile limit
    assert ((ref > 0.05) & (ref < 0.95)).sum() >= 10  # the ramps are many pixels long
    err = np.abs(cov - ref[None])
    # The unblurred frame is aliased (each edge pixel all box or all backdrop), and 32 time samples: about
    # one pixel over the blur length at worst, much less on average.
    assert err.max() < 1.5 / blur_px + 1 / 32, err.max()
    assert err.mean() < 0.03, err.mean()


def test_no_motion_no_blur(device):
    sc = _scene(0.0, 0.0)
    base = Settings.build(scene_settings=sc.settings)
    blurred = Renderer(sc, device=device, settings=base).render(("color",)).color
    plain = (
        Renderer(sc, device=device, settings=base.replace(**{"motion_blur.enabled": 0}))
        .render(("color",))
        .color
    )
    assert np.array_equal(blurred, plain)


@pytest.mark.oclgrind
def test_temporal_kernels_oclgrind_clean(capfd):
    """velocity, taa (both frames: without and with history) and motion blur on a 5x3 frame under Oclgrind."""
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    dev = oclgrind_device(1)
    sc = _scene(0.0, 0.0)
    s = Settings.build(scene_settings=sc.settings).replace(**{"taa.enabled": 1, "motion_blur.tile": 2})
    r = Renderer(sc, device=dev, settings=s, width=5, height=3)
    r.render(("color", "velocity"))
    r.set_transform(0, position=[0.3, 0.0, 0.0])
    f = r.render(("color", "velocity"))
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.all(np.isfinite(f.color))
    assert np.abs(f.aovs["velocity"]).max() > 0.1
