"""The frame graph without OpenCL (ordering, culling, errors, persistence, aliasing), then its buffer pool
on the real device."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hostsched.graph import FrameGraph, GraphError, Resource

# -- the deferred frame of DESIGN.md §2 at a tiny size -------------------------------------------------------

W, H = 64, 32


def frame_graph(lights: bool = True, w: int = W, h: int = H) -> FrameGraph:
    """trace -> (shadow at 1/2, ao at 1/4 resolution) -> upsample -> shade -> taa, added out of order.

    Byte counts in the comments are for the default 64x32.
    """
    W, H = w, h  # noqa: N806 -- the same names as the module's defaults
    g = FrameGraph()
    g.resource("scene", "uint8", (256,), external=True)
    g.resource("depth", "float32", (H, W))  # 8192 B
    g.resource("normal", "uint16", (H, W, 2))  # 8192 B
    g.resource("shadow_half", "uint8", (H // 2, W // 2))  # 512 B
    g.resource("ao_quarter", "uint8", (H // 4, W // 4))  # 128 B
    g.resource("shadow_full", "uint8", (H, W))  # 2048 B
    g.resource("ao_full", "uint8", (H, W))  # 2048 B
    g.resource("color", "float32", (H, W, 4))  # 32768 B
    g.resource("history", "float32", (H, W, 4), persistent=True)  # 32768 B
    g.resource("resolved", "float32", (H, W, 4))  # 32768 B
    g.add_pass("taa", reads=("color", "history"), writes=("resolved", "history"))
    g.add_pass("trace", reads="scene", writes=("depth", "normal"))
    if lights:
        g.add_pass("shadow", reads=("depth", "scene"), writes="shadow_half")
    g.add_pass("ao", reads=("depth", "normal"), writes="ao_quarter")
    up_reads = (
        ("shadow_half", "ao_quarter", "depth", "normal") if lights else ("ao_quarter", "depth", "normal")
    )
    up_writes = ("shadow_full", "ao_full") if lights else ("ao_full",)
    g.add_pass("upsample", reads=up_reads, writes=up_writes)
    sh_reads = ("depth", "normal", "shadow_full", "ao_full") if lights else ("depth", "normal", "ao_full")
    g.add_pass("shade", reads=sh_reads, writes="color")
    return g


def names(plan) -> list[str]:
    return [p.name for p in plan.passes]


def test_resource_nbytes_and_kind():
    r = Resource("n", "uint16", (H, W, 2))
    assert r.nbytes == H * W * 2 * 2 and r.kind == "transient"
    g = FrameGraph()
    assert g.resource("h", "float32", 7, persistent=True).nbytes == 28
    assert g.resource("h", "float32", (7,), persistent=True).shape == (7,)  # same declaration: no-op


def test_graph_module_imports_without_opencl():
    code = "import sys, hostsched.graph; sys.exit('pyopencl' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_order_is_topological_and_stable():
    plan = frame_graph().compile(["resolved"])
    # shadow and ao are independent: they keep their insertion order.
    assert names(plan) == ["trace", "shadow", "ao", "upsample", "shade", "taa"]
    assert plan.dropped == []
    pos = {n: i for i, n in enumerate(names(plan))}
    for p in plan.passes:
        for d in plan.deps[p.name]:
            assert pos[d] < pos[p.name]


def test_independent_passes_keep_insertion_order():
    g = FrameGraph()
    for n in "abc":
        g.resource(n, "uint8", 4)
    g.add_pass("pc", writes="c")
    g.add_pass("pa", writes="a")
    g.add_pass("pb", reads="a", writes="b")
    assert names(g.compile(["b", "c"])) == ["pc", "pa", "pb"]


def test_culling_drops_unneeded_passes_and_their_resources():
    g = frame_graph()
    g.resource("steps", "uint16", (H, W))
    g.add_pass("debug_steps", reads="depth", writes="steps")
    plan = g.compile(["depth"])
    assert names(plan) == ["trace"]
    assert plan.dropped == ["taa", "shadow", "ao", "upsample", "shade", "debug_steps"]
    assert set(plan.resources) == {"scene", "depth", "normal"}  # normal: trace writes it anyway
    assert "history" not in plan.resources and "steps" not in plan.resources

    full = g.compile(["resolved"])
    assert "debug_steps" in full.dropped and "steps" not in full.resources


def test_scene_without_lights_has_no_shadow_buffers():
    plan = frame_graph(lights=False).compile(["resolved"])
    assert "shadow" not in names(plan)
    assert not {"shadow_half", "shadow_full"} & set(plan.resources)


def test_side_effect_pass_is_kept():
    g = frame_graph()
    g.add_pass("readback", reads="depth", side_effect=True)
    plan = g.compile(["color"])
    assert names(plan) == ["trace", "shadow", "ao", "upsample", "shade", "readback"]
    assert plan.lifetimes["depth"] == (0, 5)


def test_missing_producer():
    g = FrameGraph()
    g.resource("depth", "float32", (H, W))
    g.resource("ao", "uint8", (H, W))
    g.resource("color", "float32", (H, W))
    g.add_pass("trace", writes="depth")
    g.add_pass("shade", reads=("depth", "ao"), writes="color")
    with pytest.raises(
        GraphError, match="^pass 'shade' reads 'ao' but no pass writes it and it is not external$"
    ):
        g.compile(["color"])
    # A read-modify-write is no producer: it would read garbage.
    g.add_pass("ao_fix", reads="ao", writes="ao")
    with pytest.raises(
        GraphError, match="^pass 'ao_fix' reads 'ao' but no pass writes it and it is not external"
    ):
        g.compile(["color"])


def depth_graph() -> FrameGraph:
    g = FrameGraph()
    g.resource("depth", "float32", (H, W))
    g.resource("color", "float32", (H, W))
    g.add_pass("shade", reads="depth", writes="color")
    return g


def test_double_writer():
    g = depth_graph()
    g.add_pass("trace_env", writes="depth")
    g.add_pass("trace_sky", writes="depth")
    with pytest.raises(
        GraphError, match="^pass 'trace_sky' writes 'depth' which pass 'trace_env' already writes"
    ):
        g.compile(["color"])


@pytest.mark.parametrize("box_first", [False, True])
def test_read_modify_write_chain_follows_the_plain_writer(box_first):
    # Per-box dispatch: boxes depth-test (atomic min) against what the environment pass wrote.
    g = depth_graph()
    box = {"reads": "depth", "writes": "depth"}
    if box_first:
        g.add_pass("trace_box", **box)
    g.add_pass("trace_env", writes="depth")
    if not box_first:
        g.add_pass("trace_box", **box)
    g.add_pass("trace_box2", **box)
    plan = g.compile(["color"])
    # shade, added first, reads the last version; the chain starts at the plain writer.
    assert names(plan) == ["trace_env", "trace_box", "trace_box2", "shade"]
    assert plan.deps["trace_box"] == ("trace_env",) and plan.deps["shade"] == ("trace_box2",)
    assert plan.lifetimes["depth"] == (0, 3) and len(plan.slot_bytes) == 2


def test_cycle():
    g = FrameGraph()
    for n in ("x", "y", "out"):
        g.resource(n, "float32", 4)
    g.add_pass("a", reads="x", writes="y")
    g.add_pass("b", reads="y", writes="x")
    g.add_pass("c", reads="y", writes="out")
    with pytest.raises(GraphError, match=r"^cycle between passes: (a -> b -> a|b -> a -> b)$"):
        g.compile(["out"])


def test_unknown_output_and_undeclared_resource():
    g = frame_graph()
    with pytest.raises(
        GraphError, match="output 'resolve' is not a declared resource \\(did you mean 'resolved'"
    ):
        g.compile(["resolve"])
    g.add_pass("fog", reads="depht", writes="color2")
    with pytest.raises(
        GraphError, match="pass 'fog' reads 'depht' which is not declared \\(did you mean 'depth'"
    ):
        g.compile(["resolved"])
    with pytest.raises(GraphError, match="pass 'fog' added twice"):
        g.add_pass("fog")
    with pytest.raises(GraphError, match="resource 'depth' declared twice, differently"):
        g.resource("depth", "float16", (H, W))
    with pytest.raises(GraphError, match="shape"):
        g.resource("empty", "uint8", (0, 4))
    with pytest.raises(GraphError, match="unknown dtype"):
        g.resource("bad", "floot32", (4,))


def test_external_and_persistent():
    plan = frame_graph().compile(["resolved"])
    # history: read-modify-written by taa without any earlier producer; it owns its buffer.
    assert plan.resources["history"].persistent and "history" not in plan.slots
    assert "scene" not in plan.slots and plan.lifetimes["scene"] == (0, 1)

    g = FrameGraph()
    g.resource("table", "float32", 16, external=True)
    g.resource("out", "float32", 16)
    g.add_pass("bad", writes="table")
    g.add_pass("use", reads="table", writes="out")
    with pytest.raises(GraphError, match="pass 'bad' writes external 'table' without reading it"):
        g.compile(["out"])


def test_persistent_read_before_its_writer_sees_last_frame():
    g = FrameGraph()
    g.resource("depth", "float32", (H, W))
    g.resource("prev_depth", "float32", (H, W), persistent=True)
    g.resource("resolved", "float32", (H, W))
    g.add_pass("trace", writes="depth")
    g.add_pass("taa", reads=("depth", "prev_depth"), writes="resolved")
    g.add_pass("keep_depth", reads="depth", writes="prev_depth")  # for the next frame
    plan = g.compile(["resolved"])
    # keep_depth is needed by nothing this frame, but it feeds the next one; it runs after taa has read.
    assert names(plan) == ["trace", "taa", "keep_depth"]
    assert "taa" in plan.deps["keep_depth"]
    # Without taa nothing uses prev_depth, so keep_depth goes too.
    assert g.compile(["depth"]).dropped == ["taa", "keep_depth"]
    # Running before keep_depth is an order, not a need: asking for prev_depth alone does not keep taa.
    plan = g.compile(["prev_depth"])
    assert names(plan) == ["trace", "keep_depth"] and plan.dropped == ["taa"]


def test_aliasing_saves_the_bytes_computed_by_hand():
    plan = frame_graph().compile(["resolved"])
    # Pass indices: trace 0, shadow 1, ao 2, upsample 3, shade 4, taa 5. Lifetimes (outputs live to the end):
    life = {
        "scene": (0, 1),
        "depth": (0, 4),
        "normal": (0, 4),
        "shadow_half": (1, 3),
        "ao_quarter": (2, 3),
        "shadow_full": (3, 4),
        "ao_full": (3, 4),
        "color": (4, 5),
        "history": (5, 5),
        "resolved": (5, 5),
    }
    assert plan.lifetimes == life
    # By hand, largest first: color -> slot 0; resolved (overlaps color at 5) -> slot 1; depth fits beside
    # resolved (0-4 vs 5) -> slot 1; normal overlaps all -> slot 2; shadow_full, ao_full -> slots 3, 4;
    # shadow_half (1-3) fits beside color (4-5) -> slot 0; ao_quarter overlaps everything left -> slot 5.
    assert plan.slots == {
        "depth": 1,
        "normal": 2,
        "shadow_half": 0,
        "ao_quarter": 5,
        "shadow_full": 3,
        "ao_full": 4,
        "color": 0,
        "resolved": 1,
    }
    assert plan.slot_bytes == [32768, 32768, 8192, 2048, 2048, 128]
    # Saved: depth's 8192 B (inside resolved's slot) + shadow_half's 512 B (inside color's slot).
    assert plan.saved_bytes == 8192 + 512
    assert plan.unaliased_bytes == 256 + 2 * 8192 + 512 + 128 + 2 * 2048 + 3 * 32768
    assert plan.total_bytes == plan.unaliased_bytes - 8704
    text = plan.describe()
    assert "aliasing saves 8,704 B" in text and "taa" in text and "own" in text


def test_reuse_deps_order_memory_reuse():
    plan = frame_graph().compile(["resolved"])
    # color takes shadow_half's memory (slot 0): shade, its first user, comes after every user of shadow_half.
    # resolved takes depth's (slot 1): taa comes after every user of depth.
    assert {"shadow", "upsample"} <= set(plan.deps["shade"])
    assert {"trace", "shadow", "ao", "upsample", "shade"} <= set(plan.deps["taa"])


def test_execute_passes_buffers_and_events_in_order():
    calls = []

    def run(ctx):
        calls.append((ctx.name, tuple(ctx.wait_for), ctx.frame))
        ctx.buffer(ctx.pass_.writes[0])
        return f"ev-{ctx.name}"

    g = FrameGraph()
    for n in ("a", "b"):
        g.resource(n, "uint8", 4)
    g.add_pass("second", reads="a", writes="b", run=run)
    g.add_pass("first", writes="a", run=run)
    plan = g.compile(["b"])
    events = plan.execute({"a": "A", "b": "B"}, frame=3)
    assert calls == [("first", (), 3), ("second", ("ev-first",), 3)]
    assert events == {"first": ["ev-first"], "second": ["ev-second"]}
    with pytest.raises(GraphError, match="no buffer for resource 'b'"):
        plan.execute({"a": "A"})


def test_pass_context_rejects_undeclared_buffer():
    g = FrameGraph()
    for n in ("a", "b"):
        g.resource(n, "uint8", 4)
    g.add_pass("p", writes="a", run=lambda ctx: ctx.buffer("b"))
    g.add_pass("q", writes="b")
    plan = g.compile(["a", "b"])
    with pytest.raises(GraphError, match="pass 'p' uses 'b' which it does not declare; it declares: a"):
        plan.execute({"a": 1, "b": 2})


@st.composite
def random_graphs(draw):
    """Random DAGs: pass i writes resource i and reads some earlier ones; added in a shuffled order."""
    n = draw(st.integers(2, 12))
    sizes = draw(st.lists(st.integers(1, 64), min_size=n, max_size=n))
    reads = [draw(st.sets(st.integers(0, i - 1), max_size=3)) if i else set() for i in range(n)]
    order = draw(st.permutations(range(n)))
    outs = draw(st.sets(st.integers(0, n - 1), min_size=1, max_size=3))
    g = FrameGraph()
    for i in range(n):
        g.resource(f"r{i}", "float32", sizes[i])
    for i in order:
        g.add_pass(f"p{i}", reads=[f"r{j}" for j in sorted(reads[i])], writes=f"r{i}")
    return g, reads, [f"r{i}" for i in outs]


@settings(max_examples=150, deadline=None)
@given(random_graphs())
def test_random_graphs_order_cull_and_alias_soundly(case):
    g, reads, outs = case
    plan = g.compile(outs)
    pos = {p.name: k for k, p in enumerate(plan.passes)}
    # Needed: the closure of the outputs' producers over reads, nothing more.
    need, todo = set(), [int(o[1:]) for o in outs]
    while todo:
        i = todo.pop()
        if i not in need:
            need.add(i)
            todo.extend(reads[i])
    assert set(pos) == {f"p{i}" for i in need}
    for i in need:
        for j in reads[i]:
            assert pos[f"p{j}"] < pos[f"p{i}"]
    # Residents of a slot never overlap in time and fit in the slot.
    for a in plan.slots:
        assert plan.resources[a].nbytes <= plan.slot_bytes[plan.slots[a]]
        for b in plan.slots:
            if a < b and plan.slots[a] == plan.slots[b]:
                (a0, a1), (b0, b1) = plan.lifetimes[a], plan.lifetimes[b]
                assert a1 < b0 or b1 < a0
    assert plan.total_bytes <= plan.unaliased_bytes
    assert max(plan.slot_bytes) == max(r.nbytes for r in plan.resources.values())


# -- the buffer pool, on the real device ---------------------------------------------------------------------

ACCUM = """
__kernel void accum(__global float *hist, __global float *out, float add, uint n) {
    uint i = get_global_id(0);
    if (i < n) { float h = hist[i] + add; hist[i] = h; out[i] = h * 2.0f; }
}
"""


def pool_graph(n: int = 100) -> FrameGraph:
    g = FrameGraph()
    g.resource("a", "float32", n)
    g.resource("b", "float32", n)
    g.resource("c", "float32", n)
    g.resource("hist", "float32", n, persistent=True)
    g.add_pass("pa", writes="a")
    g.add_pass("pb", reads="a", writes="b")
    g.add_pass("pc", reads="b", writes="c")  # c can take a's memory
    g.add_pass("taa", reads=("c", "hist"), writes=("hist",))
    g.add_pass("out", reads="hist", side_effect=True)
    return g


def test_pool_reuses_buffers_and_aliases(device):
    from hostsched.pool import BufferPool

    plan = pool_graph().compile([])
    assert plan.slots["a"] == plan.slots["c"] != plan.slots["b"]
    pool = BufferPool(device.context)
    first = pool.buffers(plan)
    assert first["a"] is first["c"] and first["a"] is not first["b"]
    allocs = pool.allocations
    second = pool.buffers(pool_graph().compile([]))  # a new plan of the same graph: same buffers
    assert all(second[n] is first[n] for n in first) and pool.allocations == allocs
    assert pool.nbytes() == 3 * 400

    # A smaller plan fits into the held buffers; a bigger one replaces them instead of piling up.
    small = pool.buffers(pool_graph(50).compile([]))
    assert small["a"] in (first["a"], first["b"]) and pool.nbytes() == 2 * 400 + 200
    pool.buffers(pool_graph(300).compile([]))
    assert pool.nbytes() == 3 * 1200 and pool.last_resets == ["hist"]
    pool.release()
    assert pool.nbytes() == 0


def test_pool_persistent_contents_survive_frames_and_reset_on_resize(device):
    import pyopencl as cl

    from hostsched.pool import BufferPool
    from hostsched.program import CACHE

    k = CACHE.kernel(CACHE.program(device.context, ACCUM, []), "accum")
    q = device.queue
    pool = BufferPool(device.context)
    n = 100
    adds = [1.5, 2.25, -0.5]
    for frame, add in enumerate(adds):
        plan = pool_graph(n).compile([])
        bufs = pool.buffers(plan)
        k.set_args(bufs["hist"], bufs["c"], np.float32(add), np.uint32(n))
        cl.enqueue_nd_range_kernel(q, k, (128,), (64,))
        out = np.empty(n, np.float32)
        cl.enqueue_copy(q, out, bufs["c"], is_blocking=True)
        expect = 2.0 * np.sum(np.array(adds[: frame + 1], np.float64))
        np.testing.assert_allclose(out, expect, rtol=1e-6)
        assert pool.last_resets == []

    bufs = pool.buffers(pool_graph(2 * n).compile([]))  # resized: history starts again from zeros
    assert pool.last_resets == ["hist"]
    hist = np.full(2 * n, np.nan, np.float32)
    cl.enqueue_copy(q, hist, bufs["hist"], is_blocking=True)
    np.testing.assert_array_equal(hist, 0.0)

    cl.enqueue_fill_buffer(q, bufs["hist"], np.float32(7.0), 0, 8 * n).wait()
    pool.reset_persistent()
    bufs = pool.buffers(pool_graph(2 * n).compile([]))
    cl.enqueue_copy(q, hist, bufs["hist"], is_blocking=True)
    np.testing.assert_array_equal(hist, 0.0)
    with pytest.raises(GraphError, match="'nope' is not a persistent resource"):
        pool.reset_persistent(["nope"])
    pool.release()


def test_pool_external_buffers(device):
    import pyopencl as cl

    from hostsched.pool import BufferPool

    g = FrameGraph()
    g.resource("scene", "float32", 8, external=True)
    g.resource("out", "float32", 8)
    g.add_pass("use", reads="scene", writes="out")
    plan = g.compile(["out"])
    pool = BufferPool(device.context)
    own = cl.Buffer(device.context, cl.mem_flags.READ_ONLY, 32)
    assert pool.buffers(plan, external={"scene": own})["scene"] is own
    assert pool.nbytes() == 32  # only the slot of 'out'
    with pytest.raises(GraphError, match="external 'scene' needs 32 bytes"):
        pool.buffers(plan, external={"scene": cl.Buffer(device.context, cl.mem_flags.READ_ONLY, 16)})
    made = pool.buffers(plan)["scene"]
    assert made is pool.buffers(plan)["scene"] and pool.nbytes() == 64
    pool.trim(plan)
    assert pool.nbytes() == 64
    pool.release()
