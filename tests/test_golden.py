"""Golden image of the default scene, ``scenes/room.toml`` at 160x90, compared by PSNR.

Regenerate after an intended change (look at the image first):
``./run pytest --regen-golden tests/test_golden.py``.

Threshold: 35 dB is an RMS error of about 4.5/255. The same kernels on the same device reproduce the golden
exactly (infinite PSNR; packets of 16 and of 1 agree exactly on PoCL); another device or compiler (a GPU,
another PoCL/LLVM, contracted FMAs) moves a few silhouette pixels and step-exhaustion decisions, float noise
that should stay well above it. Real changes fall below it (measured through the API on PoCL):
removing one small object (the wedge, egg or cone) 26.7-29.1 dB, tetrahedral instead of central normals
30.0 dB, halving trace.hit_epsilon 24.1 dB; raising shade.ambient by a quarter (0.2 -> 0.25) gives 35.0 dB,
right at the line, so this test catches broken geometry and shading, not small retuning of the lighting.
"""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.image import read_image, write_image
from clsdf.render import Renderer
from clsdf.scene import Scene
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


def test_golden_room(device, regen_golden, tmp_path):
    frame = render(device)
    got = frame.rgb8()
    if regen_golden:
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        write_image(GOLDEN, frame.color)
    if not GOLDEN.is_file():
        pytest.fail(f"{GOLDEN} is missing; write it with: {REGEN}")
    data, names = read_image(GOLDEN)
    want = np.round(data * 255.0).astype(np.uint8)
    assert names == ["R", "G", "B"]
    if want.shape != got.shape:
        pytest.fail(f"golden is {want.shape[1]}x{want.shape[0]}, the render {W}x{H}; regenerate: {REGEN}")
    db = psnr(got, want)
    if db < THRESHOLD_DB:
        actual = tmp_path / "room_actual.png"
        write_image(actual, frame.color)
        pytest.fail(
            f"room.toml at {W}x{H}: PSNR {db:.2f} dB < {THRESHOLD_DB} dB against {GOLDEN} "
            f"(this render: {actual}). If the change is intended, look at both, then regenerate: {REGEN}"
        )


def test_kernel_forms_agree(device, scalar_device):
    """Packets of 16 and one ray per work-item (the GPU form) render the same golden frame."""
    a = render(device).rgb8()
    b = render(scalar_device).rgb8()
    assert psnr(a, b) >= 45.0
    assert np.mean(np.abs(a.astype(int) - b.astype(int)) > 8) < 0.005
