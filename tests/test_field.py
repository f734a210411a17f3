"""The atlas (hostsched/atlas.py) and field sampling (kernels/include/field.h) on the real device: the
descriptor layout, half rounding toward zero against the device's vstore_half_rtz, trilinear sampling against
a float64 numpy twin in both kernel forms (PW 1 and 16), instancing, and the outside term never above the
true distance."""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from hostsched.atlas import FIELD_DESC_DTYPE, Atlas, Grid, half_rtz_bits
from hostsched.program import CACHE, expand_includes

SAMPLE_SRC = """
#include "field.h"
__kernel void sample(__global const FIELD_T *atlas, __global const FieldDesc *desc, __global const int *which,
                     __global const float4 *pts, int n, __global float *out) {
    const int g = get_global_id(0);
    if (g * PW >= n) return;
    V3 p;
    for (int l = 0; l < PW; ++l) {
        float4 q = pts[min(g * PW + l, n - 1)];
        LANE(p.x, l) = q.x; LANE(p.y, l) = q.y; LANE(p.z, l) = q.z;
    }
    VF d = field_dist(atlas, desc, which[g * PW], p);
    for (int l = 0; l < PW; ++l) if (g * PW + l < n) out[g * PW + l] = LANE(d, l);
}
#define OFF(m) (int)((__global char *)&d->m - (__global char *)d)
__kernel void layout(__global FieldDesc *d, __global int *out) {
    out[0] = sizeof(FieldDesc);
    out[1] = OFF(origin);
    out[2] = OFF(hi);
    out[3] = OFF(nx);
    out[4] = OFF(ny);
    out[5] = OFF(nz);
    out[6] = OFF(offset);
    out[7] = OFF(margin);
    out[8] = OFF(slack);
    out[9] = OFF(pool);
    out[10] = OFF(qstep);
}
__kernel void rtz(__global const float *x, __global half *y, int n) {
    const int g = get_global_id(0);
    if (g < n) vstore_half_rtz(x[g], g, y);
}
"""


def _program(dev, half: bool):
    pw = dev.profile.packet
    opts = [f"-DPW={pw}", "-DCLSDF_BUILTINS=0", f"-DFIELD_HALF={int(half)}"]
    return CACHE.program(dev.context, expand_includes(SAMPLE_SRC), opts)


def _sample(dev, atlas: Atlas, field: int, pts: np.ndarray) -> np.ndarray:
    prg = _program(dev, atlas.precision == "half")
    k = CACHE.kernel(prg, "sample")
    pw = dev.profile.packet
    a_buf, d_buf = atlas.upload(dev.context)
    n = len(pts)
    p4 = np.zeros((n, 4), np.float32)
    p4[:, :3] = pts
    groups = -(-n // pw)
    which = np.full(groups * pw, field, np.int32)
    mf = cl.mem_flags
    ctx, q = dev.context, dev.queue
    p_buf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=p4)
    w_buf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=which)
    o_buf = cl.Buffer(ctx, mf.WRITE_ONLY, 4 * n)
    wg = 8
    k(q, (-(-groups // wg) * wg,), (wg,), a_buf, d_buf, w_buf, p_buf, np.int32(n), o_buf)
    out = np.empty(n, np.float32)
    cl.enqueue_copy(q, out, o_buf)
    q.finish()
    return out


def trilinear_twin(values: np.ndarray, origin, cell: float, p: np.ndarray) -> np.ndarray:
    """float64 trilinear interpolation at points inside the grid (values (nz, ny, nx))."""
    nz, ny, nx = values.shape
    g = (p - np.asarray(origin)) / cell
    n = np.array([nx, ny, nz])
    i = np.clip(np.floor(g).astype(int), 0, n - 2)
    t = g - i
    v = values.astype(np.float64)
    out = 0.0
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = (t[:, 0] if dx else 1 - t[:, 0]) * (t[:, 1] if dy else 1 - t[:, 1])
                w = w * (t[:, 2] if dz else 1 - t[:, 2])
                out = out + w * v[i[:, 2] + dz, i[:, 1] + dy, i[:, 0] + dx]
    return out


def sphere_grid(radius=1.0, cell=0.125, border=3, centre=(0.0, 0.0, 0.0)) -> Grid:
    """Exact sphere distance sampled at nodes: a 1-Lipschitz field with a known truth everywhere."""
    n = int(np.ceil(2 * radius / cell)) + 1 + 2 * border
    origin = np.asarray(centre) - cell * (n - 1) / 2
    ax = origin[:, None] + cell * np.arange(n)[None, :]
    z, y, x = np.meshgrid(ax[2], ax[1], ax[0], indexing="ij")
    vals = np.sqrt((x - centre[0]) ** 2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2) - radius
    margin = float(-(origin - np.asarray(centre)).max() - radius)
    return Grid(vals.astype(np.float32), origin, cell, margin=margin)


def test_descriptor_layout(device):
    prg = _program(device, True)
    out = np.zeros(11, np.int32)
    buf = cl.Buffer(device.context, cl.mem_flags.WRITE_ONLY, out.nbytes)
    desc = cl.Buffer(device.context, cl.mem_flags.READ_WRITE, 2 * FIELD_DESC_DTYPE.itemsize)
    CACHE.kernel(prg, "layout")(device.queue, (1,), None, desc, buf)
    cl.enqueue_copy(device.queue, out, buf)
    f = FIELD_DESC_DTYPE.fields
    want = [FIELD_DESC_DTYPE.itemsize, f["origin"][1], f["hi"][1], f["dims"][1], f["dims"][1] + 4,
            f["dims"][1] + 8, f["offset"][1], f["margin"][1], f["slack"][1], f["pool"][1],
            f["qstep"][1]]  # fmt: skip
    assert out.tolist() == want
    assert f["cell"][1] == f["origin"][1] + 12 and f["inv_cell"][1] == f["hi"][1] + 12  # the float4 .w


def test_half_rtz_matches_device(device):
    rng = np.random.default_rng(3)
    x = np.concatenate(
        [
            rng.normal(scale=10, size=4000),
            rng.normal(scale=1e-5, size=500),  # subnormal halves
            [
                0.0,
                -0.0,
                65504.0,
                65519.0,
                65520.0,
                1e6,
                -1e6,
                1.0,
                1 + 2**-11,
                1 + 2**-10,
                -2.0,
                6e-8,
                5.96e-8,
            ],
        ]
    ).astype(np.float32)
    prg = _program(device, True)
    mf = cl.mem_flags
    xb = cl.Buffer(device.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=x)
    yb = cl.Buffer(device.context, mf.WRITE_ONLY, 2 * len(x))
    n = len(x)
    CACHE.kernel(prg, "rtz")(device.queue, (-(-n // 64) * 64,), (64,), xb, yb, np.int32(n))
    y = np.empty(n, np.uint16)
    cl.enqueue_copy(device.queue, y, yb)
    device.queue.finish()
    assert np.array_equal(half_rtz_bits(x), y)
    h = y.view(np.float16).astype(np.float32)
    assert (np.abs(h) <= np.abs(x)).all()


@pytest.mark.parametrize("precision", ["half", "float"])
@pytest.mark.parametrize("form", ["packet", "scalar"])
def test_trilinear_against_twin(device, scalar_device, precision, form):
    dev = device if form == "packet" else scalar_device
    rng = np.random.default_rng(4)
    atlas = Atlas(precision)
    g0 = Grid(rng.normal(size=(5, 6, 7)).astype(np.float32) * 3, (0.5, -1.0, 2.0), 0.3)
    g1 = Grid(rng.normal(size=(9, 4, 3)).astype(np.float32), (-2.0, 0.0, 0.0), 0.7)
    i0, i1 = atlas.add(g0), atlas.add(g1)
    for g, i in ((g0, i0), (g1, i1)):
        nz, ny, nx = g.values.shape
        lo = np.asarray(g.origin)
        hi = lo + g.cell * (np.array([nx, ny, nz]) - 1)
        pts = rng.uniform(lo, hi, size=(1001, 3))
        pts[:8] = lo + (hi - lo) * np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)])
        got = _sample(dev, atlas, i, pts)
        want = trilinear_twin(atlas.stored_values(i), g.origin, g.cell, pts)
        assert np.abs(got - want).max() <= 1e-5 * (1 + np.abs(want).max())


def test_instancing_stores_each_field_once(device):
    atlas = Atlas()
    g = sphere_grid()
    a = atlas.add(g, key="sphere")
    b = atlas.add(g, key="sphere")
    c = atlas.add(g)  # by identity
    d = atlas.add(g)
    assert a == b and c == d and len(atlas) == 2
    assert atlas.nbytes == 2 * 2 * g.values.size
    desc = atlas.descriptors()
    assert desc["offset"].tolist() == [0, g.values.size]
    assert desc["dims"][0].tolist() == list(g.values.shape[::-1])


@pytest.mark.parametrize("precision", ["half", "float"])
def test_outside_term_never_above_truth(device, scalar_device, precision):
    rng = np.random.default_rng(5)
    centre = (0.2, -0.1, 0.3)
    g = sphere_grid(radius=1.0, cell=0.125, border=3, centre=centre)
    atlas = Atlas(precision)
    i = atlas.add(g)
    nz, ny, nx = g.values.shape
    lo = np.asarray(g.origin)
    hi = lo + g.cell * (np.array([nx, ny, nz]) - 1)
    # points outside the box, near it and far from it, along faces, edges and corners
    dirs = rng.normal(size=(3000, 3))
    pts = (
        np.asarray(centre)
        + dirs
        / np.linalg.norm(dirs, axis=1, keepdims=True)
        * rng.uniform(1.0, 8.0, size=(3000, 1))
        * np.abs(hi - lo).max()
    )
    pts = pts[((pts < lo) | (pts > hi)).any(axis=1)]
    truth = np.linalg.norm(pts - np.asarray(centre), axis=1) - 1.0
    for dev in (device, scalar_device):
        got = _sample(dev, atlas, i, pts).astype(np.float64)
        assert (got <= truth + 1e-5).all()
        # and still useful: at least the distance to the box plus the margin
        e = np.linalg.norm(pts - np.clip(pts, lo, hi), axis=1)
        assert (got >= e + g.margin - 1e-5).all()
        assert got.mean() > 0.5 * truth.mean()


def test_atlas_rejects_bad_grids():
    with pytest.raises(ValueError):
        Atlas("double")
    with pytest.raises(ValueError):
        Atlas().add(Grid(np.zeros((1, 4, 4), np.float32), (0, 0, 0), 1.0))


@pytest.mark.oclgrind
def test_kernels_clean_under_oclgrind(capfd):
    """Bake and sample a tiny mesh on the Oclgrind simulator: no invalid access, no uninitialized value."""
    import trimesh

    from clsdf.bake import bake
    from hostsched.device import DeviceError, shared_device

    try:
        dev = shared_device("oclgrind")
    except DeviceError:
        pytest.skip("Oclgrind is not installed")
    f = bake(trimesh.creation.box(extents=(1, 1, 1)), resolution=8, border=2, precision="float", device=dev)
    assert (f.values[f.values.shape[0] // 2, 4, 4] < 0) and (f.values[0, 0, 0] > 0)
    atlas = Atlas("half")
    i = atlas.add(Grid(f.values, f.origin, f.cell, margin=f.info["margin"]))
    pts = np.random.default_rng(6).uniform(-1.5, 1.5, size=(40, 3))
    got = _sample(dev, atlas, i, pts)
    assert np.isfinite(got).all()
    err = capfd.readouterr().err
    assert "Invalid" not in err and "Uninitialized" not in err and "error" not in err.lower(), err
