"""shade: the packet form (shade_packet.cl) against the one-pixel form (shade.cl) on the same G-buffer and
factors; the shading's exp2 and log2 polynomials (scalar_math.h, shading_packet.h) against float64."""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings
from hostsched.program import CACHE, expand_includes
from hostsched.stages.shade import Shade
from tests.conftest import REPO

_POLY = """
#include "platform.h"
#include "scalar_math.h"
#include "shading_packet.h"
/* Reads: x (n floats). Writes: out (4 x n): s_exp2p, s_log2p, v_exp2p, v_log2p of each. */
__kernel void poly(__global const float *x, __global float *out, const int n) {
    const int i = (int)get_global_id(0);
    if (i >= n) return;
    out[i] = s_exp2p(x[i]);
    out[n + i] = s_log2p(x[i]);
    VF e = v_exp2p(VF_(x[i])), l = v_log2p(VF_(x[i]));
    out[2 * n + i] = LANE(e, 0);
    out[3 * n + i] = LANE(l, 0);
}
"""


def _poly(dev, x: np.ndarray) -> np.ndarray:
    pw = dev.profile.packet
    prg = CACHE.program(
        dev.context, expand_includes(_POLY), [f"-DPW={pw}", f"-DCLSDF_BUILTINS={dev.profile.builtins}"]
    )
    knl = CACHE.kernel(prg, "poly")
    x = np.ascontiguousarray(x, np.float32)
    n = x.size
    mf = cl.mem_flags
    dx = cl.Buffer(dev.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=x)
    out = np.empty((4, n), np.float32)
    dout = cl.Buffer(dev.context, mf.WRITE_ONLY, out.nbytes)
    knl(dev.queue, (-(-n // 64) * 64,), (64,), dx, dout, np.int32(n))
    cl.enqueue_copy(dev.queue, out, dout)
    return out


def test_exp2_log2_polynomials_against_float64(device):
    """exp2 within 1.2e-7 relative on [-126, 126] and 0 below -126; log2 within 1.2e-7, absolute where
    |log2 x| < 1 and relative elsewhere, on normal floats; the packet forms give the scalar forms' bits (the
    bounds scalar_math.h states)."""
    rng = np.random.default_rng(3)
    xe = np.concatenate([np.linspace(-126, 126, 20001), rng.uniform(-2, 2, 5000), [-130.0, -127.0, -126.5]])
    got = _poly(device, xe)
    x32 = xe.astype(np.float32).astype(np.float64)
    ok = x32 >= -126.0
    rel = np.abs(got[0][ok] / np.exp2(x32[ok]) - 1.0)
    assert rel.max() <= 1.2e-7, rel.max()  # measured 7.2e-8
    assert np.all(got[0][~ok] == 0.0)
    assert np.array_equal(got[0], got[2])

    xl = np.concatenate([np.exp2(rng.uniform(-125.9, 127.9, 20000)), np.linspace(0.5, 2.0, 5001), [1.0]])
    got = _poly(device, xl)
    x32 = xl.astype(np.float32).astype(np.float64)
    exact = np.log2(x32)
    err = np.abs(got[1] - exact)
    far = np.abs(exact) >= 1.0
    assert err[~far].max() <= 1.2e-7, err[~far].max()  # measured 5.7e-8
    assert (err[far] / np.abs(exact[far])).max() <= 1.2e-7  # measured 5.9e-8
    assert got[1][xl == 1.0][0] == 0.0
    assert np.array_equal(got[1], got[3])


@pytest.mark.parametrize("scene_name", ["room", "primitives", "open_meshes"])
def test_packet_shade_equals_the_one_pixel_form(device, scene_name):
    """The same G-buffer and factors shaded by both kernels: colour within 2 float ulps of 1 (the forms may
    fuse a multiply-add differently), alpha equal; on an image whose side is not a multiple of the tile."""
    if device.profile.packet == 1:
        pytest.skip("this device runs the one-pixel form only (packet 1)")
    sc = Scene.load(REPO / "scenes" / f"{scene_name}.toml")
    st = Settings.build(scene_settings=sc.settings)
    r = Renderer(sc, device=device, width=61, height=37, settings=st)
    assert r.shade.features.pw == device.profile.packet
    packet = r.render(("color",)).color
    r.shade = Shade(device.context, r.features.with_(pw=1))  # the one-pixel kernel, on the same frame
    one = r.render(("color",)).color
    assert np.array_equal(packet[..., 3], one[..., 3])
    diff = np.abs(packet[..., :3].astype(np.float64) - one[..., :3])
    assert diff.max() <= 2.4e-7 * max(1.0, float(np.abs(one[..., :3]).max())), diff.max()
