"""Golden image of the default scene, ``scenes/room.toml`` at 160x90, compared by PSNR.

Checked by :func:`clsdf.testing.assert_frame_matches`. Regenerate after an intended change (look at the
image first):
``./run pytest --regen-golden tests/test_golden.py``.

Threshold: 35 dB is an RMS error of about 4.5/255. The same kernels on the same device reproduce the golden
exactly (infinite PSNR; packets of 16 and of 1 agree exactly on PoCL); another device or compiler (a GPU,
another PoCL/LLVM, contracted FMAs) moves a few silhouette pixels and step-exhaustion decisions, float noise
that should stay well above it. Real changes fall below it (measured through the API on PoCL against the
golden of c40b485, with hit refinement): removing one small object (the wedge, egg or cone) 27.1-29.1 dB,
tetrahedral instead of central normals 29.2 dB, halving trace.hit_epsilon 29.8 dB, no hit refinement
(trace.refine=0) 21.8 dB; raising shade.ambient by a quarter (0.2 -> 0.25) gives 34.7 dB, right at the line,
so this test catches broken geometry and shading, not small retuning of the lighting.
"""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.image import read_image
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.testing import assert_frame_matches
from tests.conftest import REPO

GOLDEN = REPO / "tests" / "golden" / "room.png"
SCENE = REPO / "scenes" / "room.toml"
W, H = 160, 90
THRESHOLD_DB = 35.0
REGEN = "./run pytest --regen-golden tests/test_golden.py"


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB of two (H, W, 3) uint8 images (inf when equal)."""
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10.0 * np.log10(255.0**2 / mse))


def render(dev):
    return Renderer(Scene.load(SCENE), device=dev, width=W, height=H).render(("color",))


def test_psnr_reference():
    a = np.zeros((4, 4, 3), np.uint8)
    assert psnr(a, a) == float("inf")
    b = a.copy()
    b[0, 0, 0] = 255  # one channel of 48 off by full scale: MSE = 255^2 / 48
    assert psnr(a, b) == pytest.approx(10 * np.log10(48.0))


def test_golden_room(device, regen_golden):
    # clsdf.testing's assertion, as a user's project would gate its own scenes: on failure it names the PSNR
    # and the budget, and leaves room_actual.png and room_err.png (FLIP) beside the golden for CI to keep.
    frame = render(device)
    m = assert_frame_matches(
        frame,
        GOLDEN,
        update=regen_golden or None,
        psnr=THRESHOLD_DB,
        hint=f"if the change is intended, look at both, then regenerate: {REGEN}",
    )
    if m:  # the assertion's PSNR is this file's on 8-bit values
        want = np.round(read_image(GOLDEN)[0] * 255.0).astype(np.uint8)
        assert m["psnr"] == pytest.approx(psnr(frame.rgb8(), want), rel=1e-6)


def test_kernel_forms_agree(device, scalar_device):
    """Packets of 16 and one ray per work-item (the GPU form) render the same golden frame."""
    a = render(device).rgb8()
    b = render(scalar_device).rgb8()
    assert psnr(a, b) >= 45.0
    assert np.mean(np.abs(a.astype(int) - b.astype(int)) > 8) < 0.005
