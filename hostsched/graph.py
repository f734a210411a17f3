"""The frame graph: passes declare what they read and write; the graph orders them, drops what nothing needs,
and knows each buffer's lifetime so that transient buffers can share memory.

It follows the three phases of Frostbite's frame graph (GDC 2017): *setup* (``resource``, ``add_pass``),
*compile* (``compile(outputs) -> Plan``: validation, culling, ordering, lifetimes, aliasing) and *execute*
(``Plan.execute``: each pass's ``run`` enqueues its kernels). Compiling is pure Python and needs no OpenCL, so
graphs can be tested with fake passes; :mod:`hostsched.pool` turns a plan's slots into ``cl.Buffer`` objects.

Rules, all checked by ``compile`` (a :class:`GraphError` names the pass and the resource):

- Every resource a pass reads or writes must be declared with ``resource``.
- A transient resource that is read must be written by some pass. An *external* one is filled by the host
  before the frame (scene tables, uploads) and needs no producer; a *persistent* one (TAA history, previous
  depth) starts each frame with the previous frame's contents (zeros on the first) and needs none either.
- Several passes may write one resource only as a chain of read-modify-writes: at most one of them writes it
  without reading it, and runs first; the others (which also read it) follow in insertion order. The host
  counts as the plain writer of an external resource, so a pass may write one only if it also reads it.
- A pass that reads a resource without writing it sees the last version (it runs after every writer), with
  one exception: a pass added *before* the first writer of a persistent resource reads the previous frame's
  contents, and runs before that writer (how ``taa`` reads ``prev_depth`` that a later pass overwrites).
- The order is a topological sort of those dependencies, stable: among independent passes, insertion order.

Culling: the passes that write the requested outputs are kept, and so, transitively, is every pass a kept
pass depends on; side-effect passes (readbacks) are always kept; the writers of a persistent resource that
some kept pass uses are kept too (the next frame reads what they write). Everything else is dropped, and the
resources that only dropped passes touch are not allocated.

Aliasing: transient resources (neither persistent nor external) whose lifetimes ``[first, last]`` (indices
in ``Plan.passes``) do not overlap share a slot, one device buffer as large as its largest resident. Outputs
live to the end of the frame (the host reads them afterwards). Persistent and external resources own their
buffers.
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from math import prod

import numpy as np


class GraphError(ValueError):
    """A frame graph that cannot run; the one-line message names the pass and the resource."""


def _hint(word: str, choices: Iterable[str]) -> str:
    m = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{m[0]}'?)" if m else ""


@dataclass(frozen=True)
class Resource:
    """A buffer the graph knows by name.

    Parameters
    ----------
    name : str
    dtype : str
        numpy dtype string of one element (``"float32"``, ``"uint8"``, ``"uint16"``, ...).
    shape : tuple of int
        Elements along each axis, all positive (``(H, W)``, ``(H, W, 2)``, ``(n_tiles, TILE_MAX + 1)``).
    persistent : bool
        Survives frames (TAA history); never aliased.
    external : bool
        Filled by the host; needs no producing pass; never aliased.
    """

    name: str
    dtype: str
    shape: tuple[int, ...]
    persistent: bool = False
    external: bool = False

    @property
    def nbytes(self) -> int:
        """Size in bytes: ``prod(shape) * itemsize``."""
        return prod(self.shape) * np.dtype(self.dtype).itemsize

    @property
    def transient(self) -> bool:
        """Lives within one frame only, so it may share memory with others."""
        return not (self.persistent or self.external)

    @property
    def kind(self) -> str:
        return "persistent" if self.persistent else "external" if self.external else "transient"


@dataclass
class Pass:
    """A node of the graph: what it reads and writes, and the function that enqueues its work.

    ``run(ctx: PassContext)`` enqueues kernels and returns an event, a list of events, or None; it must not
    block. ``side_effect`` passes (readbacks, host callbacks) are never dropped.
    """

    name: str
    reads: tuple[str, ...]
    writes: tuple[str, ...]
    run: Callable[[PassContext], object] | None = None
    side_effect: bool = False


@dataclass
class PassContext:
    """What a pass's ``run`` gets: its buffers, the queue, the profiler and the events it must wait for.

    ``wait_for`` holds the events returned by the passes this one depends on (empty for the first ones), for
    out-of-order queues; on an in-order queue passing it along is harmless.
    """

    pass_: Pass
    buffers: Mapping[str, object]
    queue: object = None
    profiler: object = None
    wait_for: list = field(default_factory=list)
    frame: int = 0
    data: object = None

    @property
    def name(self) -> str:
        return self.pass_.name

    def buffer(self, name: str) -> object:
        """The buffer of a resource this pass declared; using an undeclared one is a :class:`GraphError`."""
        declared = (*self.pass_.reads, *self.pass_.writes)
        if name not in declared:
            raise GraphError(
                f"pass '{self.pass_.name}' uses '{name}' which it does not declare; "
                f"it declares: {', '.join(dict.fromkeys(declared)) or 'nothing'}{_hint(name, declared)}"
            )
        return self.buffers[name]


def _events(result: object) -> list:
    if result is None:
        return []
    if isinstance(result, list | tuple):
        return [e for e in result if e is not None]
    return [result]


@dataclass
class Plan:
    """A compiled frame: the passes to run in order, and the memory they need.

    Attributes
    ----------
    passes : list of Pass
        Topologically ordered; among independent passes, insertion order.
    dropped : list of str
        Names of the passes nobody needs, in insertion order.
    resources : dict of str to Resource
        Those some kept pass touches, and the outputs; in declaration order.
    lifetimes : dict of str to (int, int)
        First and last index in ``passes`` of a pass using the resource (an output's last is the last pass).
    slots : dict of str to int
        Slot of each transient resource; residents of one slot have disjoint lifetimes.
    slot_bytes : list of int
        Size of each slot: its largest resident.
    outputs : tuple of str
    deps : dict of str to tuple of str
        For each kept pass, the kept passes it must run after (all earlier in ``passes``): its producers, the
        readers of the previous frame's contents of a persistent resource it overwrites, and the users of the
        memory it reuses.
    """

    passes: list[Pass]
    dropped: list[str]
    resources: dict[str, Resource]
    lifetimes: dict[str, tuple[int, int]]
    slots: dict[str, int]
    slot_bytes: list[int]
    outputs: tuple[str, ...] = ()
    deps: dict[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def owned_bytes(self) -> int:
        """Bytes of the persistent and external resources, which never share memory."""
        return sum(r.nbytes for r in self.resources.values() if not r.transient)

    @property
    def total_bytes(self) -> int:
        """Device bytes the plan needs: its slots plus its persistent and external resources."""
        return sum(self.slot_bytes) + self.owned_bytes

    @property
    def unaliased_bytes(self) -> int:
        """What ``total_bytes`` would be with one buffer per resource."""
        return sum(r.nbytes for r in self.resources.values())

    @property
    def saved_bytes(self) -> int:
        """Bytes that aliasing transient resources saves."""
        return self.unaliased_bytes - self.total_bytes

    def execute(
        self,
        buffers: Mapping[str, object],
        queue: object = None,
        *,
        profiler: object = None,
        frame: int = 0,
        data: object = None,
    ) -> dict[str, list]:
        """Run every pass's ``run`` in order; returns the events of each pass, by pass name.

        ``buffers`` maps resource names to device buffers (:meth:`hostsched.pool.BufferPool.buffers`). Nothing
        here blocks: wait on the returned events, or let ``profiler.end_frame()`` do it.
        """
        missing = [n for n in self.resources if n not in buffers]
        if missing:
            raise GraphError(f"plan: no buffer for resource '{missing[0]}' (of {', '.join(missing)})")
        events: dict[str, list] = {}
        for p in self.passes:
            wait = [e for d in self.deps.get(p.name, ()) for e in events[d]]
            ctx = PassContext(p, buffers, queue, profiler, wait, frame, data)
            events[p.name] = _events(p.run(ctx)) if p.run is not None else []
        return events

    def describe(self) -> str:
        """A readable table of the passes, the resources, their lifetimes and slots, and the bytes."""
        lines = [f"frame graph: {len(self.passes)} passes, outputs: {', '.join(self.outputs) or '-'}"]
        wn = max([4, *(len(p.name) for p in self.passes)])
        for i, p in enumerate(self.passes):
            flag = " (side effect)" if p.side_effect else ""
            lines.append(
                f"  {i:2d} {p.name:<{wn}}  reads {', '.join(p.reads) or '-'}; "
                f"writes {', '.join(p.writes) or '-'}{flag}"
            )
        if self.dropped:
            lines.append(f"  dropped: {', '.join(self.dropped)}")
        wr = max([8, *(len(n) for n in self.resources)])
        lines.append(
            f"  {'resource':<{wr}}  {'dtype':<8} {'shape':<16} {'bytes':>12}  {'kind':<10} life   slot"
        )
        for name, r in self.resources.items():
            a, b = self.lifetimes.get(name, (-1, -1))
            slot = str(self.slots[name]) if name in self.slots else "own"
            shape = "x".join(map(str, r.shape))
            lines.append(
                f"  {name:<{wr}}  {r.dtype:<8} {shape:<16} {r.nbytes:>12,}  {r.kind:<10} "
                f"{a:>2}-{b:<2}  {slot}"
            )
        lines.append(f"  slots: {', '.join(f'{i}={b:,}' for i, b in enumerate(self.slot_bytes)) or '-'}")
        pct = 100.0 * self.saved_bytes / self.unaliased_bytes if self.unaliased_bytes else 0.0
        lines.append(
            f"  total {self.total_bytes:,} B ({self.total_bytes / 2**20:.2f} MiB), unaliased "
            f"{self.unaliased_bytes:,} B: aliasing saves {self.saved_bytes:,} B ({pct:.1f}%)"
        )
        return "\n".join(lines)


def _names(value: Sequence[str] | str, what: str, pass_name: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = (value,)
    out = tuple(value)
    for n in out:
        if not isinstance(n, str) or not n:
            raise GraphError(f"pass '{pass_name}': {what} must be resource names, got {n!r}")
    return tuple(dict.fromkeys(out))


class FrameGraph:
    """Passes and resources of one frame; ``compile(outputs)`` turns them into a :class:`Plan`.

    Resources and passes may be declared in any order; everything is checked when compiling.
    """

    def __init__(self) -> None:
        self._resources: dict[str, Resource] = {}
        self._passes: dict[str, Pass] = {}

    @property
    def resources(self) -> dict[str, Resource]:
        return dict(self._resources)

    @property
    def passes(self) -> list[Pass]:
        return list(self._passes.values())

    def resource(
        self,
        name: str,
        dtype: str,
        shape: Sequence[int] | int,
        *,
        persistent: bool = False,
        external: bool = False,
    ) -> Resource:
        """Declare a resource; the same declaration again is a no-op, another one under its name an error."""
        if not isinstance(name, str) or not name:
            raise GraphError(f"resource name must be a non-empty string, got {name!r}")
        try:
            dt = np.dtype(dtype)
        except TypeError:
            raise GraphError(
                f"resource '{name}': unknown dtype {dtype!r}; expected a numpy dtype string "
                "such as float32, uint8, uint16"
            ) from None
        shape_t = (shape,) if isinstance(shape, int) else tuple(shape)
        if not shape_t or not all(isinstance(s, int | np.integer) and s > 0 for s in shape_t):
            raise GraphError(f"resource '{name}': shape {shape_t} must be one or more positive integers")
        if persistent and external:
            raise GraphError(
                f"resource '{name}': persistent and external exclude each other (external "
                "contents are the host's, persistent ones the graph's)"
            )
        r = Resource(name, dt.name, tuple(int(s) for s in shape_t), bool(persistent), bool(external))
        old = self._resources.get(name)
        if old is not None and old != r:
            raise GraphError(f"resource '{name}' declared twice, differently: {old} and {r}")
        self._resources[name] = r
        return r

    def add_pass(
        self,
        name: str,
        *,
        reads: Sequence[str] | str = (),
        writes: Sequence[str] | str = (),
        run: Callable[[PassContext], object] | None = None,
        side_effect: bool = False,
    ) -> Pass:
        """Add a pass; its name must be new. Returns the :class:`Pass`."""
        if not isinstance(name, str) or not name:
            raise GraphError(f"pass name must be a non-empty string, got {name!r}")
        if name in self._passes:
            raise GraphError(f"pass '{name}' added twice")
        p = Pass(name, _names(reads, "reads", name), _names(writes, "writes", name), run, bool(side_effect))
        self._passes[name] = p
        return p

    # -- compile -------------------------------------------------------------------------------------------

    def _dependencies(self) -> tuple[dict[str, list[str]], dict[str, list[str]]]:
        """For every pass, the passes it needs (data) and those it must only run after (order), by the rules
        in the module docstring; nothing culled yet."""
        passes = list(self._passes.values())
        order = {p.name: i for i, p in enumerate(passes)}
        for p in passes:
            for n in (*p.reads, *p.writes):
                if n not in self._resources:
                    verb = "reads" if n in p.reads else "writes"
                    raise GraphError(
                        f"pass '{p.name}' {verb} '{n}' which is not declared{_hint(n, self._resources)}"
                    )
        writers: dict[str, list[str]] = {n: [] for n in self._resources}
        for p in passes:
            for n in p.writes:
                writers[n].append(p.name)
        deps: dict[str, list[str]] = {p.name: [] for p in passes}
        after: dict[str, list[str]] = {p.name: [] for p in passes}  # order only: culling ignores these
        for n, ws in writers.items():
            r = self._resources[n]
            plain = [w for w in ws if n not in self._passes[w].reads]
            if len(plain) > 1:
                raise GraphError(
                    f"pass '{plain[1]}' writes '{n}' which pass '{plain[0]}' already writes; a later writer "
                    "must also read it (read-modify-write)"
                )
            if plain and r.external:
                raise GraphError(
                    f"pass '{plain[0]}' writes external '{n}' without reading it, overwriting what the host "
                    "filled; read it too (read-modify-write) or declare it transient"
                )
            if ws and not plain and r.transient:
                raise GraphError(
                    f"pass '{ws[0]}' reads '{n}' but no pass writes it and it is not external "
                    "(every pass writing it also reads it)"
                )
            # The chain: the plain writer first (whatever its insertion order), then the read-modify-writes.
            ws[:] = plain + [w for w in ws if w not in plain]
            for prev, w in zip(ws, ws[1:], strict=False):
                deps[w].append(prev)
        for p in passes:
            for n in p.reads:
                if n in p.writes:
                    continue  # read-modify-write: ordered by the writer chain above
                ws = writers[n]
                r = self._resources[n]
                if not ws:
                    if r.transient:
                        raise GraphError(
                            f"pass '{p.name}' reads '{n}' but no pass writes it and it is not external"
                        )
                    continue
                if r.persistent and order[p.name] < order[ws[0]]:
                    after[ws[0]].append(p.name)  # reads last frame's contents: before they are overwritten
                else:
                    deps[p.name].append(ws[-1])
        return {k: list(dict.fromkeys(v)) for k, v in deps.items()}, after

    def compile(self, outputs: Iterable[str]) -> Plan:
        """Validate, cull, order, and compute lifetimes and aliasing slots for the given output resources.

        Raises
        ------
        GraphError
            Undeclared or unknown names, missing producers, double writers, cycles.
        """
        outs = tuple(dict.fromkeys([outputs] if isinstance(outputs, str) else outputs))
        for n in outs:
            if n not in self._resources:
                raise GraphError(
                    f"output '{n}' is not a declared resource{_hint(n, self._resources)}; declared: "
                    f"{', '.join(sorted(self._resources)) or 'none'}"
                )
        deps, after = self._dependencies()
        passes = list(self._passes.values())
        for n in outs:
            r = self._resources[n]
            if r.transient and not any(n in p.writes for p in passes):
                raise GraphError(f"output '{n}' is not written by any pass and it is not external")
        keep = self._cull(outs, deps)
        kept = [p for p in passes if p.name in keep]
        edges = {k: list(dict.fromkeys(v + after[k])) for k, v in deps.items()}
        ordered = self._toposort(kept, edges)
        kept_deps = {p.name: tuple(d for d in edges[p.name] if d in keep) for p in ordered}
        used: set[str] = set(outs)
        for p in ordered:
            used.update(p.reads)
            used.update(p.writes)
        resources = {n: r for n, r in self._resources.items() if n in used}
        lifetimes = self._lifetimes(ordered, resources, outs)
        slots, slot_bytes = _alias(resources, lifetimes)
        _add_reuse_deps(ordered, kept_deps, slots, lifetimes)
        return Plan(
            passes=ordered,
            dropped=[p.name for p in passes if p.name not in keep],
            resources=resources,
            lifetimes=lifetimes,
            slots=slots,
            slot_bytes=slot_bytes,
            outputs=outs,
            deps=kept_deps,
        )

    def _cull(self, outs: tuple[str, ...], deps: dict[str, list[str]]) -> set[str]:
        passes = list(self._passes.values())
        keep: set[str] = set()
        todo = [p.name for p in passes if p.side_effect or any(n in outs for n in p.writes)]
        while True:
            while todo:
                name = todo.pop()
                if name not in keep:
                    keep.add(name)
                    todo.extend(deps[name])
            # The writers of a persistent resource that a kept pass uses produce the next frame's input.
            touched = {n for p in passes if p.name in keep for n in (*p.reads, *p.writes)}
            todo = [
                p.name
                for p in passes
                if p.name not in keep
                and any(n in touched and self._resources[n].persistent for n in p.writes)
            ]
            if not todo:
                return keep

    @staticmethod
    def _toposort(kept: list[Pass], deps: dict[str, list[str]]) -> list[Pass]:
        # Kahn's algorithm, always taking the earliest-inserted ready pass: stable among independents.
        index = {p.name: i for i, p in enumerate(kept)}
        waiting = {p.name: {d for d in deps[p.name] if d in index} for p in kept}
        done: list[Pass] = []
        remaining = dict(index)
        while remaining:
            ready = [n for n in remaining if not waiting[n]]
            if not ready:
                raise GraphError(f"cycle between passes: {_find_cycle(waiting, remaining)}")
            n = min(ready, key=index.__getitem__)
            del remaining[n]
            done.append(kept[index[n]])
            for m in remaining:
                waiting[m].discard(n)
        return done

    @staticmethod
    def _lifetimes(
        ordered: list[Pass], resources: dict[str, Resource], outs: tuple[str, ...]
    ) -> dict[str, tuple[int, int]]:
        life: dict[str, tuple[int, int]] = {}
        for i, p in enumerate(ordered):
            for n in (*p.reads, *p.writes):
                a, _ = life.get(n, (i, i))
                life[n] = (a, i)
        last = max(len(ordered) - 1, 0)
        for n in outs:
            a, _ = life.get(n, (0, last))
            life[n] = (a, last)  # the host reads outputs after the frame
        return {n: life[n] for n in resources if n in life}


def _find_cycle(waiting: dict[str, set[str]], remaining: Mapping[str, int]) -> str:
    """One cycle among the passes left, as ``a -> b -> a`` (a runs before b)."""
    start = min(remaining, key=remaining.__getitem__)
    path = [start]
    seen = {start: 0}
    n = start
    while True:
        n = min((d for d in waiting[n] if d in remaining), key=remaining.__getitem__)
        if n in seen:
            cyc = path[seen[n] :] + [n]
            return " -> ".join(reversed(cyc))
        seen[n] = len(path)
        path.append(n)


def _add_reuse_deps(
    ordered: list[Pass],
    deps: dict[str, tuple[str, ...]],
    slots: dict[str, int],
    lifetimes: dict[str, tuple[int, int]],
) -> None:
    """Make the first user of each slot resident run after every user of the resident before it.

    On an in-order queue the order already guarantees it; on an out-of-order queue these edges are what stops
    a pass from overwriting memory that an earlier pass is still reading (``Plan.execute`` passes them on as
    ``wait_for``).
    """
    by_slot: dict[int, list[str]] = {}
    for n, s in slots.items():
        by_slot.setdefault(s, []).append(n)
    for names in by_slot.values():
        names.sort(key=lambda n: lifetimes[n][0])
        for prev, cur in zip(names, names[1:], strict=False):
            first = ordered[lifetimes[cur][0]].name
            users = [p.name for p in ordered if prev in p.reads or prev in p.writes]
            deps[first] = tuple(dict.fromkeys((*deps[first], *users)))


def _alias(
    resources: dict[str, Resource], lifetimes: dict[str, tuple[int, int]]
) -> tuple[dict[str, int], list[int]]:
    """Assign transient resources to slots: largest first, each into the smallest slot whose residents'
    lifetimes it does not overlap (so a slot's size is its first resident's; later residents never grow it).

    Greedy, not optimal in bytes (that is NP-hard in general), but exact on chains of passes like a frame.
    """
    names = list(resources)
    trans = [n for n in names if resources[n].transient and n in lifetimes]
    trans.sort(key=lambda n: (-resources[n].nbytes, lifetimes[n][0], names.index(n)))
    slot_bytes: list[int] = []
    residents: list[list[tuple[int, int]]] = []
    slots: dict[str, int] = {}
    for n in trans:
        a, b = lifetimes[n]
        free = [s for s, lives in enumerate(residents) if all(b < c or d < a for c, d in lives)]
        if free:
            s = min(free, key=lambda s: (slot_bytes[s], s))
        else:
            s = len(slot_bytes)
            slot_bytes.append(resources[n].nbytes)
            residents.append([])
        residents[s].append((a, b))
        slots[n] = s
    return {n: slots[n] for n in names if n in slots}, slot_bytes
