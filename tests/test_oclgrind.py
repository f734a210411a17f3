"""Every frame kernel on a tiny frame under Oclgrind: no out-of-bounds access, uninitialized read or race.

Both kernel forms run: one ray per work-item (the GPU form) and 16-lane packets, whose lane masking at image
borders is what most needs the check (5x3 pixels is not a multiple of the 4x4 packet tile).
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from clsdf.render import Renderer
from clsdf.scene import Scene
from tests.conftest import REPO, assert_oclgrind_clean, oclgrind_device


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet", [1, 8, 16])
def test_room_frame_clean(capfd, packet):
    """Every stage of a frame, with invalid-access and data-race checks."""
    dev = oclgrind_device(packet)
    sc = Scene.load(REPO / "scenes" / "room.toml")
    r = Renderer(sc, device=dev, width=5, height=3)
    f = r.render()
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.all(np.isfinite(f.color))
    assert np.all(f.aovs["depth"] > 0)  # a closed hall: every ray hits something


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet", [1, 8])
def test_room_frame_fast_clean(capfd, packet):
    """The fast preset's frame: shadow and AO at one divisor (4) upsampled in one pass, bilinear (the named
    taps of upsample.cl), on a 5x3 image whose low-resolution side is 2x1."""
    from clsdf.settings import Settings

    dev = oclgrind_device(packet)
    sc = Scene.load(REPO / "scenes" / "room.toml")
    r = Renderer(
        sc, device=dev, width=5, height=3, settings=Settings.build(preset="fast", scene_settings=sc.settings)
    )
    f = r.render(("color", "shadow", "ao"))
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.all(np.isfinite(f.color))
    assert f.aovs["shadow"] is not None and f.aovs["ao"] is not None


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet", [1, 16])
def test_room_frame_zone_clean(capfd, packet):
    """The trace with trace.zone (march.h MARCH_ZONE: soft hits, their samples and the rays sent on from them),
    off by default and so not in the frames above. At 16x9 pixels some rays stop in the zone (the steps AOV's
    sum 1072 -> 1024 on PoCL); a footprint is so wide there that the default misses one pixel of the hall."""
    from clsdf.settings import Settings

    dev = oclgrind_device(packet)
    sc = Scene.load(REPO / "scenes" / "room.toml")
    st = Settings.build(scene_settings=sc.settings, overrides={"trace.zone": 2.0})
    r = Renderer(sc, device=dev, width=16, height=9, settings=st)
    f = r.render(("depth", "normal", "id", "steps"))
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.all(np.isfinite(f.aovs["depth"])) and np.mean(f.aovs["depth"] > 0) > 0.95


_UNINIT = """
import sys
sys.path.insert(0, {repo!r})
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings
from hostsched.device import shared_device
dev = shared_device("oclgrind", packet={packet})
# deferred: the uninitialized-value plugin also segfaults on tile_cull.cl (the culled level's list kernel)
r = Renderer(Scene.load({scene!r}), device=dev, width=5, height=3,
             settings=Settings.build(overrides={{"accel.level": "deferred"}}))
r.render(("depth", "normal", "id", "steps"))
dev.queue.finish()
print("done")
"""


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet", [1, 16])
def test_trace_no_uninitialized_reads(packet):
    """The trace kernel with Oclgrind's uninitialized-value checks (in a subprocess: see conftest.py)."""
    oclgrind_device(packet)
    code = _UNINIT.format(repo=str(REPO), packet=packet, scene=str(REPO / "scenes" / "room.toml"))
    env = dict(os.environ, OCLGRIND_UNINITIALIZED="1", OCLGRIND_DATA_RACES="1")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "done" in res.stdout
    assert_oclgrind_clean(res.stderr)
