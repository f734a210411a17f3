"""The profiler on the real device: per-stage times from event timestamps, medians, table, JSON, Chrome trace,
host-array lifetimes; and one small frame run through graph, pool and profiler together."""

from __future__ import annotations

import gc
import json
import weakref

import numpy as np
import pyopencl as cl
import pytest

from hostsched.graph import FrameGraph
from hostsched.pool import BufferPool
from hostsched.profile import Profiler, Record
from hostsched.program import CACHE

SRC = """
__kernel void relax(__global float *a, float s, uint n, uint iters) {
    uint i = get_global_id(0);
    if (i < n) {
        float x = a[i];
        for (uint k = 0; k < iters; ++k) x = x * 0.999f + s;
        a[i] = x;
    }
}
__kernel void square(__global const float *a, __global float *b, uint n) {
    uint i = get_global_id(0);
    if (i < n) b[i] = a[i] * a[i] + 1.0f;
}
__kernel void accum(__global const float *b, __global float *hist, uint n) {
    uint i = get_global_id(0);
    if (i < n) hist[i] = 0.5f * hist[i] + b[i];
}
"""
N, ITERS, LOCAL = 256, 16, 64
GLOBAL = (N + 100 + LOCAL - 1) // LOCAL * LOCAL  # padded past N: the bounds check matters


def relax_ref(a: np.ndarray, s: float, iters: int = ITERS) -> np.ndarray:
    x = a.astype(np.float64)
    for _ in range(iters):
        x = x * 0.999 + s
    return x


@pytest.fixture(scope="module")
def kernels(device):
    prg = CACHE.program(device.context, SRC, [])
    return {n: CACHE.kernel(prg, n) for n in ("relax", "square", "accum")}


@pytest.fixture
def buf(device):
    host = np.linspace(0.0, 1.0, N).astype(np.float32)
    b = cl.Buffer(device.context, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=host)
    yield b
    b.release()


def one_frame(prof: Profiler, q, k, buf) -> list[cl.Event]:
    """Two trace kernels, one shade kernel and one readback: four named commands in two stages."""
    k.set_args(buf, np.float32(0.25), np.uint32(N), np.uint32(ITERS))
    evs = [prof.kernel(q, k, (GLOBAL,), (LOCAL,), name="relax", stage="trace") for _ in range(2)]
    evs.append(prof.kernel(q, k, GLOBAL, LOCAL, name="relax_more", stage="shade"))
    out = np.empty(N, np.float32)
    evs.append(prof.copy(q, out, buf, name="readback", stage="shade"))
    return evs


def test_stage_ms_come_from_event_timestamps(device, kernels, buf):
    prof = Profiler()
    evs = one_frame(prof, device.queue, kernels["relax"], buf)
    ms = prof.end_frame()
    assert list(ms) == ["trace", "shade"]
    dur = [(e.profile.end - e.profile.start) * 1e-6 for e in evs]
    assert ms["trace"] == pytest.approx(dur[0] + dur[1], rel=1e-12)
    assert ms["shade"] == pytest.approx(dur[2] + dur[3], rel=1e-12)
    assert all(v > 0.0 for v in ms.values())
    recs = prof.records
    assert [r.name for r in recs] == ["relax", "relax", "relax_more", "readback"]
    assert all(isinstance(r, Record) and r.frame == 0 for r in recs)
    assert all(r.queued_ns <= r.start_ns <= r.end_ns for r in recs)
    # In-order queue: the commands ran one after the other.
    assert all(a.end_ns <= b.start_ns for a, b in zip(recs, recs[1:], strict=False))


def test_medians_table_and_json_over_frames(device, kernels, buf):
    prof = Profiler()
    frames = []
    for _ in range(5):
        one_frame(prof, device.queue, kernels["relax"], buf)
        frames.append(prof.end_frame())
    assert prof.frames() == frames and prof.frame == 5
    med = prof.stage_medians()
    for s in ("trace", "shade"):
        assert med[s] == pytest.approx(float(np.median([f[s] for f in frames])), rel=1e-12)
    table = prof.table().splitlines()
    assert table[0].split() == ["stage", "median", "ms", "min", "max", "calls/frame"]
    trace_row = table[1].split()
    assert trace_row[0] == "trace" and trace_row[-1] == "2.00"
    assert float(trace_row[2]) == pytest.approx(min(f["trace"] for f in frames), abs=1e-3)
    assert table[3].split()[0] == "total" and table[3].split()[-1] == "4.00"
    data = json.loads(json.dumps(prof.to_json()))
    assert data["frames"] == 5 and len(data["records"]) == 20
    assert data["stages"]["shade"]["calls_per_frame"] == 2.0
    assert data["stages"]["trace"]["max_ms"] == pytest.approx(max(f["trace"] for f in frames))


def test_chrome_trace_has_one_event_per_enqueue(device, kernels, buf, tmp_path):
    prof = Profiler()
    for _ in range(3):
        one_frame(prof, device.queue, kernels["relax"], buf)
        prof.end_frame()
    path = tmp_path / "trace.json"
    prof.write_chrome_trace(path)
    assert [p.name for p in tmp_path.iterdir()] == ["trace.json"]  # no temporary file left behind
    data = json.loads(path.read_text())
    xs = [e for e in data["traceEvents"] if e["ph"] == "X"]
    assert len(xs) == 3 * 4
    tracks = {e["args"]["name"]: e["tid"] for e in data["traceEvents"] if e["name"] == "thread_name"}
    assert set(tracks) == {"trace", "shade"} and len(set(tracks.values())) == 2
    recs = prof.records
    t0 = min(r.queued_ns for r in recs)
    for e, r in zip(xs, recs, strict=True):
        assert e["name"] == r.name and e["cat"] == r.stage and e["tid"] == tracks[r.stage]
        assert e["ts"] == pytest.approx((r.start_ns - t0) / 1e3) and e["dur"] >= 0.0
        assert e["args"]["frame"] == r.frame


def test_disabled_still_enqueues_and_records_nothing(device, kernels, buf):
    prof = Profiler(enabled=False)
    q = device.queue
    k = kernels["relax"]
    k.set_args(buf, np.float32(-0.5), np.uint32(N), np.uint32(ITERS))
    ev = prof.kernel(q, k, (GLOBAL,), (LOCAL,), name="relax", stage="trace")
    assert isinstance(ev, cl.Event)
    out = np.empty(N, np.float32)
    prof.copy(q, out, buf, name="readback", stage="shade", is_blocking=True)
    start = np.linspace(0.0, 1.0, N)
    np.testing.assert_allclose(out, relax_ref(start, -0.5), rtol=1e-4, atol=1e-5)
    assert prof.end_frame() == {} and prof.records == [] and prof.stage_medians() == {}


def test_global_size_must_be_padded(device, kernels, buf):
    prof = Profiler()
    kernels["relax"].set_args(buf, np.float32(0.0), np.uint32(N), np.uint32(1))
    with pytest.raises(
        ValueError, match=r"kernel 'relax' \(stage trace\): global size \(256,\) is not a multiple"
    ):
        prof.kernel(device.queue, kernels["relax"], (N,), (96,), name="relax", stage="trace")
    assert prof.end_frame() == {}


def test_queue_without_profiling_is_refused(device, kernels, buf):
    plain = cl.CommandQueue(device.context)
    kernels["relax"].set_args(buf, np.float32(0.0), np.uint32(N), np.uint32(1))
    prof = Profiler()
    with pytest.raises(ValueError, match="PROFILING_ENABLE"):
        prof.kernel(plain, kernels["relax"], GLOBAL, LOCAL, name="relax", stage="trace")
    out = np.empty(N, np.float32)
    with pytest.raises(ValueError, match="PROFILING_ENABLE"):
        prof.copy(plain, out, buf, name="readback", stage="shade")
    assert prof.end_frame() == {}  # nothing was enqueued
    plain.finish()


@pytest.mark.parametrize("enabled", [True, False])
def test_host_arrays_of_non_blocking_copies_stay_alive(device, buf, enabled):
    prof = Profiler(enabled=enabled)
    host = np.arange(N, dtype=np.float32)
    ref = weakref.ref(host)
    ev = prof.copy(device.queue, buf, host, name="upload", stage="upload")
    del host
    gc.collect()
    assert ref() is not None  # the profiler holds it while the copy may still run
    ev.wait()
    prof.end_frame()
    del ev  # PyOpenCL's event holds the array too, until it is gone
    gc.collect()
    assert ref() is None
    back = np.empty(N, np.float32)
    prof.copy(device.queue, back, buf, name="readback", stage="upload", is_blocking=True)
    np.testing.assert_array_equal(back, np.arange(N, dtype=np.float64))


def test_sync_waits_after_every_enqueue(device, kernels, buf):
    prof = Profiler(sync=True)
    kernels["relax"].set_args(buf, np.float32(0.0), np.uint32(N), np.uint32(ITERS))
    ev = prof.kernel(device.queue, kernels["relax"], GLOBAL, LOCAL, name="relax", stage="trace")
    assert ev.command_execution_status == cl.command_execution_status.COMPLETE
    prof.end_frame()


def test_frame_through_graph_pool_and_profiler(device, kernels):
    """relax -> square -> accum into a persistent history, three frames, against a float64 numpy twin."""
    q = device.queue
    prof = Profiler()
    pool = BufferPool(device.context)

    def run_relax(ctx):
        a = ctx.buffer("a")
        cl.enqueue_copy(q, a, np.linspace(0.0, 1.0, N).astype(np.float32)).wait()
        kernels["relax"].set_args(a, np.float32(0.1 * ctx.frame), np.uint32(N), np.uint32(ITERS))
        return ctx.profiler.kernel(
            q, kernels["relax"], GLOBAL, LOCAL, name="relax", stage="trace", wait_for=ctx.wait_for
        )

    def run_square(ctx):
        kernels["square"].set_args(ctx.buffer("a"), ctx.buffer("b"), np.uint32(N))
        return ctx.profiler.kernel(
            q, kernels["square"], GLOBAL, LOCAL, name="square", stage="shade", wait_for=ctx.wait_for
        )

    def run_accum(ctx):
        kernels["accum"].set_args(ctx.buffer("b"), ctx.buffer("hist"), np.uint32(N))
        return ctx.profiler.kernel(
            q, kernels["accum"], GLOBAL, LOCAL, name="accum", stage="taa", wait_for=ctx.wait_for
        )

    g = FrameGraph()
    g.resource("a", "float32", N)
    g.resource("b", "float32", N)
    g.resource("unused", "float32", 10 * N)
    g.resource("hist", "float32", N, persistent=True)
    g.add_pass("taa", reads=("b", "hist"), writes="hist", run=run_accum)
    g.add_pass("shade", reads="a", writes="b", run=run_square)
    g.add_pass("trace", writes="a", run=run_relax)
    g.add_pass("debug", reads="a", writes="unused")
    plan = g.compile(["hist"])
    assert [p.name for p in plan.passes] == ["trace", "shade", "taa"] and plan.dropped == ["debug"]

    hist = np.zeros(N, np.float64)
    first = None
    for frame in range(3):
        bufs = pool.buffers(plan)
        first = first or bufs
        assert all(bufs[n] is first[n] for n in bufs)
        plan.execute(bufs, q, profiler=prof, frame=frame)
        ms = prof.end_frame()
        assert list(ms) == ["trace", "shade", "taa"] and all(v > 0.0 for v in ms.values())
        a = relax_ref(np.linspace(0.0, 1.0, N), 0.1 * np.float32(frame))
        hist = 0.5 * hist + (a * a + 1.0)
    out = np.empty(N, np.float32)
    cl.enqueue_copy(q, out, first["hist"], is_blocking=True)
    np.testing.assert_allclose(out, hist, rtol=1e-4)
    assert pool.nbytes() == plan.total_bytes == 3 * 4 * N  # 'unused' was never allocated
    pool.release()


def test_buffer_to_buffer_copy_is_named(device):
    """Device-to-device copies never block; PyOpenCL refuses is_blocking for them, the profiler must not pass it."""
    import numpy as np
    import pyopencl as cl

    from hostsched.profile import Profiler

    ctx, q = device.context, device.queue
    a = np.arange(64, dtype=np.float32)
    src = cl.Buffer(ctx, cl.mem_flags.READ_WRITE | cl.mem_flags.COPY_HOST_PTR, hostbuf=a)
    dst = cl.Buffer(ctx, cl.mem_flags.READ_WRITE, a.nbytes)
    prof = Profiler()
    prof.copy(q, dst, src, name="dup", stage="copy")
    out = np.empty_like(a)
    prof.copy(q, out, dst, name="read", stage="readback", is_blocking=True)
    assert np.array_equal(out, a)
    ms = prof.end_frame()
    assert set(ms) == {"copy", "readback"}
