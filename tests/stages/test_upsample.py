"""upsample: every method against a float64 twin; bilateral beats bilinear at edges on the room scene."""

from __future__ import annotations

import numpy as np
import pyopencl as cl
import pytest

from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings
from hostsched.profile import Profiler
from hostsched.stages.upsample import METHODS, Upsample, UpsampleParams
from tests.conftest import REPO
from tests.stages import effects_ref as ref
from tests.util import MARCH_ONLY, scene


def _ball_on_plane(eye: list[float], resolution: list[int]):
    """A sphere of radius 0.6 resting on the plane y = 0, seen from ``eye`` toward (0, 0.4, 0)."""
    objs = [
        {"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": 0.0}}},
        {"shape": {"sphere": {"radius": 0.6}}, "position": [0.0, 0.6, 0.0]},
    ]
    return scene(objs, camera={"position": eye, "target": [0.0, 0.4, 0.0], "resolution": resolution})


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("div", [2, 4])
def test_twin(device, method, div):
    sc = _ball_on_plane([0.0, 2.0, 3.0], [27, 19])
    r = Renderer(sc, device=device)
    f = r.render(("depth", "normal"))
    cam = r.camera()
    h, w = f.aovs["depth"].shape
    lh, lw = (h + div - 1) // div, (w + div - 1) // div
    lo = np.random.default_rng(div).integers(0, 256, (lh, lw), dtype=np.uint8)
    ctx, q = device.context, device.queue
    mf = cl.mem_flags
    bufs = {k: cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=f.raw[k]) for k in ("depth", "normal")}
    lbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lo)
    obuf = cl.Buffer(ctx, mf.WRITE_ONLY, h * w)
    p = UpsampleParams(method=method)
    Upsample(ctx, r.features).enqueue(Profiler(enabled=False), q, cam, p, div, 1, bufs, lbuf, obuf)
    got = np.empty((h, w), np.uint8)
    cl.enqueue_copy(q, got, obuf)
    twin = ref.upsample_twin(
        lo,
        f.aovs["depth"].astype(np.float64),
        f.aovs["normal"].astype(np.float64),
        cam.rays(),
        div,
        method,
        p.depth_sigma,
        p.normal_power,
        p.sigma,
    )
    diff = np.abs(got.astype(np.float64) - twin)
    # Rounding to uchar; bilateral weights are float32 against float64 (a tie of samples may flip).
    assert np.percentile(diff, 99) <= 1.0 and diff.mean() < 0.3, (diff.max(), diff.mean())
    assert np.all(got[f.aovs["depth"] < 0] == 255)


def test_error_against_full_resolution_room(device):
    """The talk's scene: shadow and AO at divisor 2 against 1, every method; bilateral wins at edges."""
    sc = Scene.load(REPO / "scenes" / "room.toml")
    size = dict(width=96, height=54)
    full = Renderer(
        sc,
        device=device,
        settings=Settings.build(overrides={"shadow.divisor": 1, "ao.divisor": 1, **MARCH_ONLY}),
        **size,
    ).render(("depth", "shadow", "ao"))
    d = full.aovs["depth"]
    # Object edges: a depth jump of more than 5% to a neighbour.
    pad = np.pad(d, 1, mode="edge")
    nb = np.stack([pad[1:-1, :-2], pad[1:-1, 2:], pad[:-2, 1:-1], pad[2:, 1:-1]])
    edge = np.any(np.abs(nb - d) > 0.05 * d, 0) & (d > 0)
    assert edge.sum() > 50
    errs = {}
    for m in METHODS:
        s = Settings.build(
            overrides={"shadow.divisor": 2, "ao.divisor": 2, "upsample.method": m, **MARCH_ONLY}
        )
        f = Renderer(sc, device=device, settings=s, **size).render(("shadow", "ao"))
        e = np.concatenate([np.abs(f.aovs[k] - full.aovs[k]).ravel() for k in ("shadow", "ao")])
        ee = np.concatenate([np.abs(f.aovs[k] - full.aovs[k])[edge] for k in ("shadow", "ao")])
        errs[m] = (e.mean(), np.percentile(e, 99), ee.mean())
    print({m: tuple(round(float(x), 4) for x in v) for m, v in errs.items()})
    # At 96x54 a divisor-2 sample covers a lot of the room (measured with the room's light a point, hard
    # shadows since 2ed7cc9: bilateral mean 0.0408, p99 0.81; edges 0.070 against bilinear 0.076, Gaussian
    # 0.106, nearest 0.083; over the whole image bilinear's mean is 0.6 % lower, 0.0405, where with the soft
    # shadows of before bilateral's, 0.044, was the lowest). Since rays no longer stop on the mesh fields'
    # box margins (field.h field_dist_lb), bilateral 0.0397 against bilinear 0.0387 (2.6 %; 1.3 % before),
    # edges 0.0671 against 0.0723.
    mean, p99, _ = errs["bilateral"]
    assert mean < 0.06 and p99 < 0.85, errs["bilateral"]
    assert mean <= 1.04 * min(v[0] for v in errs.values()), errs
    assert errs["bilateral"][2] < errs["bilinear"][2], errs
    assert errs["bilateral"][2] < errs["gaussian"][2], errs


def test_packet_bilateral_equals_scalar(device):
    """The packet form of the bilateral method (upsample_bilateral.cl, packet devices) gives every byte of
    the one-pixel-per-work-item kernel: random cameras and jitters, sizes that are no multiple of the 4x4
    packet, divisors 2 and 4, two planes (a first version rounded the pixel's point in another order and
    moved one byte by 1 in 5 of these 12 cases); on PoCL with AVX2 the packets read their taps from windows
    of the samples' planes (most packets of 160x90), elsewhere per lane."""
    objs = [
        {"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": 0.0}}},
        {"shape": {"sphere": {"radius": 0.6}}, "position": [0.0, 0.6, 0.0]},
        {
            "shape": {"box": {"size": [0.3, 1.4, 0.3]}},
            "position": [0.9, 0.7, 0.3],
            "rotation": [0.0, 30.0, 0.0],
        },
        {
            "shape": {"torus": {"major": 0.5, "minor": 0.1}},
            "position": [-0.9, 0.5, 0.2],
            "rotation": [70.0, 0.0, 20.0],
        },
    ]
    rng = np.random.default_rng(3)
    ctx, q = device.context, device.queue
    mf = cl.mem_flags
    for trial in range(6):
        w, h = [(160, 90), (157, 89), (37, 23)][trial % 3]
        pos = [float(rng.uniform(-2, 2)), float(rng.uniform(0.5, 2.5)), float(rng.uniform(2, 4))]
        r = Renderer(
            scene(objs, camera={"position": pos, "target": [0.0, 0.5, 0.0]}), device=device, width=w, height=h
        )
        assert r.features.pw > 1
        jit = (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)))
        f = r.render(("depth", "normal"), jitter=jit)
        cam = r.camera(jit)
        bufs = {
            k: cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=f.raw[k]) for k in ("depth", "normal")
        }
        ups = {pw: Upsample(ctx, r.features.with_(pw=pw)) for pw in (r.features.pw, 1)}
        assert ups[1].packet_kernel is None and ups[r.features.pw].packet_kernel is not None
        # The samples' planes and the packets' windows (up_samples.h) where the profile has the permutes.
        assert ups[r.features.pw].soa == device.profile.permute and ups[1].soa == 0
        # ... at the profile's packet for the upsampling (8 where a packet of 16 would leave the permutes out).
        assert ups[r.features.pw].packet_pw == (device.profile.upsample_packet or r.features.pw)
        for div in (2, 4):
            lh, lw = (h + div - 1) // div, (w + div - 1) // div
            lo = rng.integers(0, 256, (2, lh, lw), dtype=np.uint8)
            lbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lo)
            got = {}
            for pw, up in ups.items():
                obuf = cl.Buffer(ctx, mf.WRITE_ONLY, 2 * h * w)
                up.enqueue(Profiler(enabled=False), q, cam, UpsampleParams(), div, 2, bufs, lbuf, obuf)
                got[pw] = np.empty((2, h, w), np.uint8)
                cl.enqueue_copy(q, got[pw], obuf)
            assert np.array_equal(got[r.features.pw], got[1]), (trial, div)
            assert np.all(got[1][:, f.aovs["depth"] < 0] == 255)


def _ball_gbuffer(device, size=(37, 23)):
    """The ball on its plane at ``size``: the renderer, its camera, the frame's size, the context and queue,
    and the G-buffer's depth and normal as device buffers (the joint-launch tests' input)."""
    sc = _ball_on_plane([0.3, 1.7, 3.0], list(size))
    r = Renderer(sc, device=device)
    f = r.render(("depth", "normal"))
    h, w = f.aovs["depth"].shape
    ctx, q = device.context, device.queue
    mf = cl.mem_flags
    bufs = {k: cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=f.raw[k]) for k in ("depth", "normal")}
    return r, r.camera(), h, w, ctx, q, mf, bufs


def _lit_patches(rng, shape, lit_share=0.7):
    """Random factors with rectangles of 255 over about ``lit_share`` of them, at every offset and size from 1
    sample up (so that a lit region's edge falls at each place in a packet's taps), as a room's shadow and AO
    planes are: most packets see lit taps only, the rest a mix."""
    a = rng.integers(0, 255, shape, dtype=np.uint8)  # 0..254: only the patches are lit
    *_, lh, lw = shape
    while (a == 255).mean() < lit_share:
        j, i = int(rng.integers(0, lh)), int(rng.integers(0, lw))
        a[..., j : j + int(rng.integers(1, 6)), i : i + int(rng.integers(1, 6))] = 255
    return a


def test_lit_taps_skip_the_weights_with_the_same_bytes(device):
    """``UpsampleParams.skip_lit`` (the default): a packet or pixel whose taps all read 255 writes 255 without
    the weights (up_samples.h up_all_lit). Every byte equals the weighed path's, in both kernel forms, at
    divisors 2 and 4, with two planes and a second set, with another divisor's set in the same launch (one set
    lit where the other is not), at sizes that are no multiple of the packet; and the packets the check
    passes are most of them (so the test exercises it)."""
    r, cam, h, w, ctx, q, mf, bufs = _ball_gbuffer(device, (61, 37))
    rng = np.random.default_rng(13)
    prof = Profiler(enabled=False)

    def read(buf, planes):
        got = np.empty((planes, h, w), np.uint8)
        cl.enqueue_copy(q, got, buf)
        return got

    def buf(a):
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)

    for pw in sorted({r.features.pw, 1}):
        up = Upsample(ctx, r.features.with_(pw=pw))
        for da, db in ((2, 4), (4, 2), (2, 2)):
            low = {d: ((h + d - 1) // d, (w + d - 1) // d) for d in (da, db)}
            a = _lit_patches(rng, (2, *low[da]))
            a2 = _lit_patches(rng, (1, *low[da]))
            b = _lit_patches(rng, (1, *low[db]))
            if da == db:
                b[:] = 255  # a set lit everywhere beside one that is not
            got = {}
            for skip in (True, False):
                p = UpsampleParams(skip_lit=skip)
                oa, oa2, ob = (cl.Buffer(ctx, mf.WRITE_ONLY, n * h * w) for n in (2, 1, 1))
                up.enqueue(prof, q, cam, p, da, 2, bufs, buf(a), oa, second=(buf(a2), 1, oa2))
                up.enqueue(prof, q, cam, p, db, 1, bufs, buf(b), ob, other=(da, buf(a2), 1, oa2))
                q.finish()
                got[skip] = (read(oa, 2), read(oa2, 1), read(ob, 1))
            for x, y in zip(got[True], got[False], strict=True):
                assert np.array_equal(x, y), (pw, da, db)
        # How many 4x2 packets of set a at divisor 2 have lit taps only (up_lit_span's window).
        lit = []
        for by in range(0, h, 2):
            for bx in range(0, w, 4):
                i_a, j_a = max((bx - 1 + 2) // 2 - 1, 0), max((by - 1 + 2) // 2 - 1, 0)
                i_b, j_b = (min(bx + 3, w - 1) - 1 + 2) // 2, (min(by + 1, h - 1) - 1 + 2) // 2
                lit.append(bool((a[:, j_a : j_b + 1, i_a : i_b + 1] == 255).all()))
    assert np.mean(lit) > 0.1, np.mean(lit)


@pytest.mark.oclgrind
def test_sample_windows_clean_under_oclgrind(capfd, device):
    """The packets' 4x4 windows of the samples (up_samples.h, SAMPLES_SOA; the profile chooses them only on x86
    with AVX2, so Oclgrind never would): shadow planes at 1/2 and AO at 1/4 in one launch, on a 37x23 frame
    (interior packets take the windows, border ones the per-lane loads), under Oclgrind's invalid-access
    checks, with lit patches (packets that skip the weights beside packets that weigh them). The bytes equal
    those of the per-lane loads (soa 0) on Oclgrind and of PoCL's one-pixel kernel."""
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    og = oclgrind_device(8)
    r, cam, h, w, ctx, q, mf, bufs = _ball_gbuffer(device)
    f = r.render(("depth", "normal"))
    octx, oq = og.context, og.queue
    obufs = {
        k: cl.Buffer(octx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=f.raw[k]) for k in ("depth", "normal")
    }
    rng = np.random.default_rng(5)
    # Lit patches: packets whose taps are all lit skip the weights (up_all_lit), the others weigh them.
    lows = {
        div: _lit_patches(rng, (n, (h + div - 1) // div, (w + div - 1) // div), 0.5)
        for div, n in ((2, 2), (4, 1))
    }
    p = UpsampleParams()

    def run(c, qq, gb, up):
        lo = {d: cl.Buffer(c, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a) for d, a in lows.items()}
        out = {d: cl.Buffer(c, mf.WRITE_ONLY, a.shape[0] * h * w) for d, a in lows.items()}
        up.enqueue(Profiler(enabled=False), qq, cam, p, 2, 2, gb, lo[2], out[2], other=(4, lo[4], 1, out[4]))
        got = {d: np.empty((a.shape[0], h, w), np.uint8) for d, a in lows.items()}
        for d in got:
            cl.enqueue_copy(qq, got[d], out[d])
        qq.finish()
        return got

    feats = r.features.with_(pw=8, clsdf_builtins=0)
    windows = Upsample(octx, feats, soa=1)
    assert windows.soa == 1 and windows.joins_divisors(p)
    got = run(octx, oq, obufs, windows)
    assert_oclgrind_clean(capfd.readouterr().err)
    lanes = run(octx, oq, obufs, Upsample(octx, feats, soa=0))
    one = run(ctx, q, bufs, Upsample(ctx, r.features.with_(pw=1)))
    for d in lows:
        assert np.array_equal(got[d], lanes[d]) and np.array_equal(got[d], one[d]), d


@pytest.mark.oclgrind
def test_pixel_kernels_clean_under_oclgrind(capfd, device):
    """The one-pixel kernels, one per method (upsample_factors for nearest and Gaussian, upsample_bilinear,
    upsample_bilateral_px), under Oclgrind's invalid-access checks, at divisors 2 and 4 with two planes and a
    second set: the bytes equal PoCL's. 40x24, so that the last pixels of each row and column lie past the
    last sample at both divisors (the taps' clamps and border tests are taken) on the plane (hits)."""
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    og = oclgrind_device(1)
    r, cam, h, w, ctx, q, mf, bufs = _ball_gbuffer(device, (40, 24))
    f = r.render(("depth", "normal"))
    octx, oq = og.context, og.queue
    obufs = {
        k: cl.Buffer(octx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=f.raw[k]) for k in ("depth", "normal")
    }
    rng = np.random.default_rng(9)
    feats = r.features.with_(pw=1)  # PoCL's, with its x86 builtins; Oclgrind runs the portable built-ins
    ups = {id(octx): Upsample(octx, feats.with_(clsdf_builtins=0)), id(ctx): Upsample(ctx, feats)}
    for method in METHODS:
        p = UpsampleParams(method=method)
        for div in (2, 4):
            lw, lh = (w + div - 1) // div, (h + div - 1) // div
            lo, lo2 = _lit_patches(rng, (2, lh, lw), 0.5), _lit_patches(rng, (1, lh, lw), 0.5)

            def run(c, qq, gb, lo=lo, lo2=lo2, p=p, div=div):
                a = cl.Buffer(c, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lo)
                b = cl.Buffer(c, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=lo2)
                oa, ob = cl.Buffer(c, mf.WRITE_ONLY, 2 * h * w), cl.Buffer(c, mf.WRITE_ONLY, h * w)
                ups[id(c)].enqueue(Profiler(enabled=False), qq, cam, p, div, 2, gb, a, oa, second=(b, 1, ob))
                ga, gb_ = np.empty((2, h, w), np.uint8), np.empty((1, h, w), np.uint8)
                cl.enqueue_copy(qq, ga, oa)
                cl.enqueue_copy(qq, gb_, ob)
                qq.finish()
                return ga, gb_

            got = run(octx, oq, obufs)
            assert_oclgrind_clean(capfd.readouterr().err)
            want = run(ctx, q, bufs)
            assert all(np.array_equal(x, y) for x, y in zip(got, want, strict=True)), (method, div)


@pytest.mark.parametrize("method", METHODS)
def test_two_sets_in_one_launch_equal_two_launches(device, method):
    """``second``: a second factor set (the AO plane after the shadow planes, when their divisors agree) in
    the same launch is every byte of its own launch, in both kernel forms; and the first set too."""
    r, cam, h, w, ctx, q, mf, bufs = _ball_gbuffer(device)
    rng = np.random.default_rng(7)
    p = UpsampleParams(method=method)
    for pw in sorted({r.features.pw, 1}):
        up = Upsample(ctx, r.features.with_(pw=pw))
        for div in (2, 4):
            lh, lw = (h + div - 1) // div, (w + div - 1) // div
            a, b = (
                rng.integers(0, 256, (2, lh, lw), dtype=np.uint8),
                rng.integers(0, 256, (1, lh, lw), dtype=np.uint8),
            )
            la, lb = (cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=x) for x in (a, b))

            def out(planes):
                return cl.Buffer(ctx, mf.WRITE_ONLY, planes * h * w)

            oa, ob, ja, jb = out(2), out(1), out(2), out(1)
            prof = Profiler(enabled=False)
            up.enqueue(prof, q, cam, p, div, 2, bufs, la, oa)
            up.enqueue(prof, q, cam, p, div, 1, bufs, lb, ob)
            up.enqueue(prof, q, cam, p, div, 2, bufs, la, ja, second=(lb, 1, jb))
            got = {}
            for k, buf, n in (("a", oa, 2), ("b", ob, 1), ("ja", ja, 2), ("jb", jb, 1)):
                got[k] = np.empty((n, h, w), np.uint8)
                cl.enqueue_copy(q, got[k], buf)
            assert np.array_equal(got["ja"], got["a"]) and np.array_equal(got["jb"], got["b"]), (pw, div)


@pytest.mark.parametrize("method", METHODS)
def test_two_divisors_in_one_launch_equal_two_launches(device, method):
    """``other``: a factor set at another divisor (AO at 4 beside the shadow planes at 2, the defaults) in the
    same call is every byte of its own launch, in both kernel forms and both orders; the packet form makes it
    one launch (bilateral), the others two."""
    r, cam, h, w, ctx, q, mf, bufs = _ball_gbuffer(device)
    rng = np.random.default_rng(11)
    p = UpsampleParams(method=method)

    def low(div, planes):
        lh, lw = (h + div - 1) // div, (w + div - 1) // div
        a = rng.integers(0, 256, (planes, lh, lw), dtype=np.uint8)
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)

    def read(buf, planes):
        got = np.empty((planes, h, w), np.uint8)
        cl.enqueue_copy(q, got, buf)
        return got

    for pw in sorted({r.features.pw, 1}):
        up = Upsample(ctx, r.features.with_(pw=pw))
        for da, db in ((2, 4), (4, 2)):
            la, lb = low(da, 2), low(db, 1)
            oa, ob, ja, jb = (cl.Buffer(ctx, mf.WRITE_ONLY, n * h * w) for n in (2, 1, 2, 1))
            prof = Profiler(enabled=False)
            up.enqueue(prof, q, cam, p, da, 2, bufs, la, oa)
            up.enqueue(prof, q, cam, p, db, 1, bufs, lb, ob)
            evs = up.enqueue(prof, q, cam, p, da, 2, bufs, la, ja, other=(db, lb, 1, jb))
            q.finish()
            assert np.array_equal(read(ja, 2), read(oa, 2)), (pw, da, db)
            assert np.array_equal(read(jb, 1), read(ob, 1)), (pw, da, db)
            # The samples' launches aside: one launch of the upsample kernel where it joins the divisors.
            joined = up.joins_divisors(p)
            assert joined == (pw > 1 and method == "bilateral")
            assert len(evs) == (1 if joined else 2)


@pytest.mark.parametrize("shadow_div", [4, 2])
def test_one_pass_for_shadow_and_ao(device, shadow_div):
    """The frame graph: shadow and AO, both upsampled, share one pass (``upsample_shadow_ao``), at one divisor
    (4: the fast preset's) and at two (2 and 4: the defaults); it gives the factors their own passes would:
    the same bytes as the shadow planes and AO rendered with the other effect at full resolution."""
    sc = Scene.load(REPO / "scenes" / "room.toml")

    def renderer(**sets):
        st = Settings.build(scene_settings=sc.settings, overrides=sets)
        return Renderer(sc, device=device, width=48, height=27, settings=st)

    stages = renderer(**{"shadow.divisor": shadow_div}).info()["stages"]
    assert "upsample_shadow_ao" in stages and "upsample_shadow" not in stages and "upsample_ao" not in stages
    alone = renderer(**{"ao.divisor": 1}).info()["stages"]
    assert "upsample_shadow" in alone and "upsample_shadow_ao" not in alone
    joint = renderer(**{"shadow.divisor": shadow_div}).render(("shadow", "ao")).aovs
    only_shadow = renderer(**{"shadow.divisor": shadow_div, "ao.divisor": 1}).render(("shadow",)).aovs
    only_ao = renderer(**{"shadow.divisor": 1}).render(("ao",)).aovs
    assert np.array_equal(joint["shadow"], only_shadow["shadow"])
    assert np.array_equal(joint["ao"], only_ao["ao"])
