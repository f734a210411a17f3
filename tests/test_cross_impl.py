"""Every stage and every accel level on each installed OpenCL implementation, against PoCL's frame.

The whole suite runs on PoCL; this file renders a set of small scenes on the other implementations that are
installed here (Intel's OpenCL CPU runtime, the Oclgrind simulator) and on PoCL, in the same kernel form,
and compares. Where an implementation is absent its tests skip, saying how to install it.

Tolerance (measured on the 2-core AMD EPYC, AVX2, PoCL 3.0 against Intel 2026.2, 64x36, every level):
the G-buffer (depth, packed normal, ID, step count) and the effect AOVs (shadow, AO, thickness, velocity)
are bit-identical, so they are compared for equality (the step count only off the per-box levels, where it
depends on the order boxes run in, run to run); colour differs by at most 6.0e-8 (float reassociation in
shading), so it is held to 1e-6, and 1e-5 after three TAA frames (1.7e-6 measured). The same holds with
Intel's runtime told ``CL_CONFIG_CPU_TARGET_ARCH=core-avx2`` on an AVX-512 CPU. It is a claim for one ISA:
told ``corei7`` (SSE4.2, no FMA, so a * b + c rounds twice), 569 of 2,304 depths differ by up to 1.3e-6 of t,
and at culled one grazing decision falls the other way (perf/README.md, "Session 18").

The random scene caught a miscompile: Intel's compiler gave sky pixels next to hits alpha 1 (18 of 318 at
29x19) while PoCL gave 0; shade.cl and naive.cl now write alpha once, converted from the hit flag.
"""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.scenegen import family
from clsdf.settings import Settings
from hostsched import device as hd
from tests.conftest import REPO

COLOR_TOL = 1e-6
LEVELS = ("naive", "deferred", "culled", "undersampled", "world", "tight", "perbox", "hybrid")


def _device_or_skip(name: str, packet: int):
    try:
        return hd.shared_device(name, packet=packet)
    except hd.DeviceError as exc:
        fix = {"intel": "pip install 'clsdf[intel]'", "oclgrind": "pip install 'clsdf[oclgrind]'"}[name]
        pytest.skip(f"{name} is not installed ({fix}): {exc}")


def _scene(name: str, w: int, h: int) -> Scene:
    if name == "room":  # analytic and mesh objects, CSG, SSS, two lights
        return Scene.load(REPO / "scenes" / "room.toml")
    if name == "analytic":  # the hall, floor and pillars only
        return family(0, width=w, height=h)
    if name == "many":  # 300 instanced meshes: 16-bit IDs, per-packet effect lists
        return family(300, width=w, height=h)
    if name == "random":  # random primitives against the sky: many sky pixels next to hits
        from tests.stages.test_tile_cull import random_scene

        return random_scene(4, 10, w, h, lights=[{"position": [2.0, 5.0, 4.0]}])
    raise KeyError(name)


_frames: dict[tuple, object] = {}


def _render(dev, scene: str, level: str, w: int, h: int, extra: dict | None = None, motion: bool = False):
    key = (dev.profile.name, dev.profile.platform, dev.profile.packet, scene, level, w, h, str(extra), motion)
    if key in _frames:
        return _frames[key]
    sc = _scene(scene, w, h)
    st = Settings.build(scene_settings=sc.settings, overrides={"accel.level": level, **(extra or {})})
    r = Renderer(sc, device=dev, settings=st, width=w, height=h)
    if motion:  # three frames: a moving camera and a moving mesh, TAA history and motion blur carried over
        mesh = next(i for i, o in enumerate(sc.objects) if o.mesh is not None)
        pos = np.asarray(sc.objects[mesh].position, float)
        cam = np.asarray(sc.camera.position, float)
        for k in range(2):
            r.render()
            r.set_camera(position=cam + [0.15 * (k + 1), 0.05, 0.0])
            r.set_transform(mesh, position=pos + [0.0, 0.0, 0.2 * (k + 1)])
    f = r.render()
    _frames[key] = f
    return f


def _compare(a, b, level: str = "", color_tol: float = COLOR_TOL) -> None:
    # At the per-box levels a box stops early where the best key so far beats it, so the step count depends
    # on the order the boxes run in: run to run on PoCL alone 3-29 of 2,304 pixels differ (300 objects).
    gbuf = ("depth", "normal", "id") if level in ("perbox", "hybrid") else ("depth", "normal", "id", "steps")
    for k in gbuf:
        if k in a.raw:
            assert np.array_equal(a.raw[k], b.raw[k]), (
                f"G-buffer {k}: {int(np.sum(a.raw[k] != b.raw[k]))} px differ"
            )
    for k in ("shadow", "ao", "thickness", "velocity"):
        if k in a.aovs:
            assert np.array_equal(a.aovs[k], b.aovs[k]), (
                f"{k}: max |diff| {np.max(np.abs(a.aovs[k] - b.aovs[k]))}"
            )
    d = float(np.max(np.abs(a.color - b.color)))
    assert d <= color_tol, f"colour differs by {d:.3g} (tolerance {color_tol})"
    assert np.any(a.aovs["depth"] > 0), "nothing was hit: the comparison would prove nothing"


# ------------------------------------------------------------------------------------------------- Intel
# (scene, level, packet): every level on the room in the device's own form, the GPU form on two levels,
# the many-object and analytic scenes on the levels whose code differs for them.
INTEL = [("room", lvl, 0) for lvl in LEVELS] + [
    ("room", "culled", 1),
    ("room", "perbox", 1),
    ("analytic", "naive", 0),
    ("random", "naive", 0),
    ("random", "naive", 1),
    ("random", "deferred", 0),
    ("random", "deferred", 1),
    ("analytic", "tight", 0),
    ("many", "deferred", 0),
    ("many", "tight", 0),
    ("many", "perbox", 0),
]


@pytest.mark.parametrize(
    "scene, level, packet", INTEL, ids=[f"{s}-{lv}-p{p or 'native'}" for s, lv, p in INTEL]
)
def test_intel_matches_pocl(scene, level, packet):
    # The same kernel form on both: PoCL's (a packet its compiler's registers hold), forced on Intel.
    pocl = hd.shared_device("pocl", packet=packet or None)
    intel = _device_or_skip("intel", pocl.profile.packet)
    a = _render(pocl, scene, level, 64, 36)
    b = _render(intel, scene, level, 64, 36)
    _compare(a, b, level)


# Rendered by a child process whose Intel runtime is told to emit AVX2 code (it reads CL_CONFIG_CPU_TARGET_ARCH
# once, when it loads): on an AVX-512 CPU that is the AVX2 CPU's code, tested without one.
_AVX2_CHILD = """
import sys
import numpy as np
from hostsched import device as hd
from tests.test_cross_impl import _render
dev = hd.shared_device("intel", packet=int(sys.argv[2]))
assert dev.info.target_isa[-1:] == ("avx2",), dev.info
out = {}
for level in sys.argv[3].split(","):
    f = _render(dev, "room", level, 64, 36)
    out.update({f"{level}/raw/{k}": v for k, v in f.raw.items()})
    out.update({f"{level}/aov/{k}": v for k, v in f.aovs.items()})
    out[f"{level}/color"] = f.color
np.savez(sys.argv[1], **out)
"""


def test_intel_avx2_code_matches_pocl(tmp_path):
    """Intel's runtime told ``core-avx2`` (hostsched.device.INTEL_ARCHS) renders as PoCL does, in the same kernel
    form: on the Zen 4 EPYC that is AVX2 code against PoCL's AVX2 code (its LLVM 14 targets znver3), bit for
    bit in the G-buffer as on the CPU's own ISA."""
    import os
    import subprocess
    import sys
    from types import SimpleNamespace

    pocl = hd.shared_device("pocl")
    intel = _device_or_skip("intel", pocl.profile.packet)
    if intel.info.native_vector_width_float < 8:
        pytest.skip("the CPU has no AVX2 (Intel's runtime reports fewer than 8 floats a register)")
    levels = ("naive", "culled", "perbox")
    out = tmp_path / "avx2.npz"
    env = {**os.environ, hd.INTEL_ARCH_VAR: "core-avx2"}
    env.pop("OCL_ICD_FILENAMES", None)  # the child registers Intel's runtime itself
    cmd = [sys.executable, "-c", _AVX2_CHILD, str(out), str(pocl.profile.packet), ",".join(levels)]
    r = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    with np.load(out) as z:
        got = {k: z[k] for k in z.files}
    for level in levels:
        frame = SimpleNamespace(
            raw={k.split("/")[2]: v for k, v in got.items() if k.startswith(f"{level}/raw/")},
            aovs={k.split("/")[2]: v for k, v in got.items() if k.startswith(f"{level}/aov/")},
            color=got[f"{level}/color"],
        )
        _compare(_render(pocl, "room", level, 64, 36), frame, level)


@pytest.mark.parametrize("packet", [0, 1])
def test_intel_motion_taa_and_blur_match_pocl(packet):
    pocl = hd.shared_device("pocl", packet=packet or None)
    intel = _device_or_skip("intel", pocl.profile.packet)
    extra = {"taa.enabled": 1, "motion_blur.enabled": 1}
    # TAA blends three frames' reassociation differences: 1.7e-6 measured, held to 1e-5.
    frames = (_render(d, "room", "tight", 64, 36, extra, motion=True) for d in (pocl, intel))
    _compare(*frames, "tight", color_tol=1e-5)


def test_intel_bake_matches_pocl():
    """The mesh bake (exact distances through the BVH, winding-number signs) on Intel and PoCL."""
    from clsdf.bake import bake
    from clsdf.mesh import load_mesh

    pocl = hd.shared_device("pocl")
    intel = _device_or_skip("intel", pocl.profile.packet)
    mesh = load_mesh(REPO / "scenes" / "assets" / "teapot.ply")
    fa = bake(mesh, resolution=40, precision="float", device=pocl)
    fb = bake(mesh, resolution=40, precision="float", device=intel)
    va, vb = np.asarray(fa.values, np.float32), np.asarray(fb.values, np.float32)
    assert va.shape == vb.shape
    assert np.array_equal(np.signbit(va), np.signbit(vb)), "inside/outside differ"
    assert float(np.max(np.abs(va - vb))) <= 1e-5 * float(fa.cell) * 40


# ---------------------------------------------------------------------------------------------- Oclgrind
# The simulator runs a frame of 8x5 in seconds: the room on the levels with their own kernels, in the one-ray
# form. Its 8-lane packet form is checked for memory safety only (tests/test_oclgrind.py): there Oclgrind 21.10
# computed other values than PoCL at p8, PoCL at p1 and itself at p1, which agree with each other (the room's
# shadow and AO factors flipped at some pixels; in the tie rule of codegen's union it gave the floor ID 254),
# so the difference is the simulator's vector execution, not the kernels. Velocity differs by float rounding
# (4.8e-7 measured; its divisions and square roots are not PoCL's), held to 2e-6.
OCLGRIND = [("room", lvl, 1) for lvl in ("naive", "deferred", "tight", "perbox")]


@pytest.mark.oclgrind
@pytest.mark.parametrize("scene, level, packet", OCLGRIND, ids=[f"{s}-{lv}-p{p}" for s, lv, p in OCLGRIND])
def test_oclgrind_matches_pocl(scene, level, packet):
    sim = _device_or_skip("oclgrind", packet)
    pocl = hd.shared_device("pocl", packet=packet)
    a, b = _render(pocl, scene, level, 8, 5), _render(sim, scene, level, 8, 5)
    if "velocity" in a.aovs:
        assert float(np.max(np.abs(a.aovs["velocity"] - b.aovs["velocity"]))) <= 2e-6
        a.aovs.pop("velocity"), b.aovs.pop("velocity")
    _compare(a, b, level)
