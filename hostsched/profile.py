"""Named enqueues and per-stage GPU times from OpenCL event timestamps.

Every kernel launch and copy goes through a :class:`Profiler` with a ``name`` (the kernel or copy) and a
``stage`` (``trace``, ``shade``, ...). ``end_frame()`` waits for the frame's events and sums, per stage, the
durations ``end - start`` of its commands (device time, not host time: commands of one stage that overlap on
an out-of-order queue count twice). Frames are kept (the last ``max_frames``) for medians, a text table, JSON
and a Chrome/Perfetto trace (``chrome://tracing`` or https://ui.perfetto.dev).

``enabled=False`` still enqueues and returns events but records nothing, so the renderer calls the same
methods either way. ``sync=True`` waits after every enqueue (debug: a failing kernel shows up at its launch).
The queue must have ``PROFILING_ENABLE`` when enabled (:class:`hostsched.device.Device` queues do).

Host arrays given to non-blocking copies are kept referenced until ``end_frame`` (until their copy completes),
even when disabled: freeing one earlier would let the device read or write freed memory.
"""

from __future__ import annotations

import json
import os
import statistics
from collections import deque
from dataclasses import asdict, dataclass

import numpy as np
import pyopencl as cl

from hostsched.files import write_atomically


@dataclass(frozen=True)
class Record:
    """One command: its name and stage, the frame it belongs to, and its OpenCL timestamps in ns."""

    name: str
    stage: str
    frame: int
    queued_ns: int
    start_ns: int
    end_ns: int

    @property
    def ms(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-6


def _sizes(value) -> tuple[int, ...]:
    # Tuples pass through untouched: this runs on every launch, and converting cost more than the enqueue.
    if type(value) is tuple:
        return value
    if isinstance(value, int | np.integer):
        return (int(value),)
    return tuple(map(int, value))


class Profiler:
    """Named enqueues with per-stage timing; see the module docstring."""

    def __init__(self, enabled: bool = True, sync: bool = False, *, max_frames: int = 1000) -> None:
        self.enabled = enabled
        self.sync = sync
        self.frame = 0  # index of the frame being recorded
        self._pending: list[tuple[str, str, cl.Event]] = []
        self._alive: list[tuple[cl.Event, object]] = []  # (event, host array) of non-blocking copies
        self._frames: deque[tuple[int, list[Record], dict[str, float]]] = deque(maxlen=max_frames)
        self._checked: set[int] = set()  # queues known to have profiling enabled

    def _check_queue(self, queue: cl.CommandQueue) -> None:
        if queue.int_ptr in self._checked:
            return
        if not queue.properties & cl.command_queue_properties.PROFILING_ENABLE:
            raise ValueError(
                "Profiler: the queue was created without PROFILING_ENABLE; create it with "
                "properties=cl.command_queue_properties.PROFILING_ENABLE or use Profiler(enabled=False)"
            )
        self._checked.add(queue.int_ptr)

    def _after(self, queue: cl.CommandQueue, name: str, stage: str, event: cl.Event) -> cl.Event:
        if self.enabled:
            self._pending.append((name, stage, event))
        if self.sync:
            queue.finish()
        return event

    def kernel(
        self,
        queue: cl.CommandQueue,
        kernel: cl.Kernel,
        global_size,
        local_size,
        *,
        name: str,
        stage: str,
        wait_for=None,
    ) -> cl.Event:
        """Enqueue ``kernel`` (arguments already set) over ``global_size``, already padded to ``local_size``.

        Raises ValueError when a global size is not a multiple of the local size (pad it, and guard the
        kernel with a bounds check) or the dimensions differ. ``local_size=None`` lets the runtime choose.
        """
        gs = _sizes(global_size)
        ls = None if local_size is None else _sizes(local_size)
        if ls is not None:
            bad = len(ls) != len(gs)
            for g, l in zip(gs, ls, strict=False):
                bad = bad or l <= 0 or g % l != 0
            if bad:
                raise ValueError(
                    f"kernel '{name}' (stage {stage}): global size {gs} is not a multiple of local size {ls}"
                )
        if self.enabled and queue.int_ptr not in self._checked:
            self._check_queue(queue)  # before enqueueing: a refused launch must not run untimed
        ev = cl.enqueue_nd_range_kernel(queue, kernel, gs, ls, wait_for=wait_for)
        return self._after(queue, name, stage, ev)

    def copy(
        self,
        queue: cl.CommandQueue,
        dst,
        src,
        *,
        name: str,
        stage: str,
        is_blocking: bool = False,
        wait_for=None,
    ) -> cl.Event:
        """``cl.enqueue_copy(queue, dst, src)``, named; host arrays of a non-blocking copy stay alive until
        ``end_frame``."""
        if self.enabled and queue.int_ptr not in self._checked:
            self._check_queue(queue)
        device_only = isinstance(dst, cl.MemoryObjectHolder) and isinstance(src, cl.MemoryObjectHolder)
        if device_only:  # PyOpenCL refuses is_blocking for buffer-to-buffer copies (they never block)
            ev = cl.enqueue_copy(queue, dst, src, wait_for=wait_for)
        else:
            ev = cl.enqueue_copy(queue, dst, src, is_blocking=is_blocking, wait_for=wait_for)
        if not is_blocking:
            for a in (dst, src):
                if not isinstance(a, cl.MemoryObjectHolder):
                    self._alive.append((ev, a))
        return self._after(queue, name, stage, ev)

    def record(self, name: str, stage: str, event: cl.Event) -> None:
        """Record any other command's event (a fill, a marker, a foreign library's kernel)."""
        if self.enabled:
            self._pending.append((name, stage, event))

    def end_frame(self) -> dict[str, float]:
        """Wait for this frame's commands; return per-stage ms (in order of first enqueue); keep the records.

        Disabled, it waits for nothing, returns ``{}`` and only lets go of host arrays whose copies completed.
        """
        frame = self.frame
        self.frame += 1
        if not self.enabled:
            done = cl.command_execution_status.COMPLETE
            self._alive = [(e, a) for e, a in self._alive if e.command_execution_status != done]
            return {}
        events = [e for _, _, e in self._pending] + [e for e, _ in self._alive]
        if events:
            cl.wait_for_events(events)
        records = []
        per_stage: dict[str, float] = {}
        info = cl.profiling_info
        for name, stage, ev in self._pending:
            # get_profiling_info directly: the ev.profile accessor costs four times as much per record.
            get = ev.get_profiling_info
            r = Record(name, stage, frame, get(info.QUEUED), get(info.START), get(info.END))
            records.append(r)
            per_stage[stage] = per_stage.get(stage, 0.0) + r.ms
        self._pending = []
        self._alive = []
        self._frames.append((frame, records, per_stage))
        return dict(per_stage)

    # -- reports --------------------------------------------------------------------------------------------

    @property
    def records(self) -> list[Record]:
        """Every kept record, oldest frame first, in enqueue order."""
        return [r for _, recs, _ in self._frames for r in recs]

    def frames(self) -> list[dict[str, float]]:
        """Per-stage ms of each kept frame, oldest first (what each ``end_frame`` returned)."""
        return [dict(ms) for _, _, ms in self._frames]

    def _stages(self) -> list[str]:
        return list(dict.fromkeys(s for _, _, ms in self._frames for s in ms))

    def stage_medians(self) -> dict[str, float]:
        """Median over the kept frames of each stage's ms, over the frames in which the stage ran."""
        return {s: statistics.median(ms[s] for _, _, ms in self._frames if s in ms) for s in self._stages()}

    def _summary(self) -> dict[str, dict[str, float]]:
        n = max(len(self._frames), 1)
        out = {}
        for s in self._stages():
            vals = [ms[s] for _, _, ms in self._frames if s in ms]
            calls = sum(1 for _, recs, _ in self._frames for r in recs if r.stage == s)
            out[s] = {
                "median_ms": statistics.median(vals),
                "min_ms": min(vals),
                "max_ms": max(vals),
                "calls_per_frame": calls / n,
                "frames": len(vals),
            }
        return out

    def table(self) -> str:
        """Aligned text: stage, median ms, min, max, calls/frame, and a total row (median frame sum)."""
        summ = self._summary()
        w = max([5, *(len(s) for s in summ)])
        lines = [f"{'stage':<{w}}  {'median ms':>10}  {'min':>9}  {'max':>9}  {'calls/frame':>11}"]
        for s, v in summ.items():
            lines.append(
                f"{s:<{w}}  {v['median_ms']:>10.3f}  {v['min_ms']:>9.3f}  {v['max_ms']:>9.3f}  "
                f"{v['calls_per_frame']:>11.2f}"
            )
        totals = [sum(ms.values()) for _, _, ms in self._frames]
        if totals:
            lines.append(
                f"{'total':<{w}}  {statistics.median(totals):>10.3f}  {min(totals):>9.3f}  "
                f"{max(totals):>9.3f}  {len(self.records) / len(totals):>11.2f}"
            )
        lines.append(f"({len(self._frames)} frames)")
        return "\n".join(lines)

    def to_json(self) -> dict:
        """``{"frames": n, "stages": {stage: {median_ms, min_ms, max_ms, calls_per_frame, frames}},
        "frame_ms": [{stage: ms}, ...], "records": [Record fields, ...]}``; JSON-serializable."""
        return {
            "frames": len(self._frames),
            "stages": self._summary(),
            "frame_ms": self.frames(),
            "records": [asdict(r) for r in self.records],
        }

    def chrome_trace(self) -> dict:
        """Trace-event JSON: one complete event (``ph="X"``, ``ts``/``dur`` in us) per command, one track
        (``tid``) per stage, named by metadata events; times relative to the first command queued."""
        recs = self.records
        t0 = min((r.queued_ns for r in recs), default=0)
        tids = {s: i + 1 for i, s in enumerate(dict.fromkeys(r.stage for r in recs))}
        events: list[dict] = [{"name": "process_name", "ph": "M", "pid": 1, "args": {"name": "clsdf device"}}]
        for s, tid in tids.items():
            events.append({"name": "thread_name", "ph": "M", "pid": 1, "tid": tid, "args": {"name": s}})
            events.append(
                {"name": "thread_sort_index", "ph": "M", "pid": 1, "tid": tid, "args": {"sort_index": tid}}
            )
        for r in recs:
            events.append(
                {
                    "name": r.name,
                    "cat": r.stage,
                    "ph": "X",
                    "pid": 1,
                    "tid": tids[r.stage],
                    "ts": (r.start_ns - t0) / 1e3,
                    "dur": (r.end_ns - r.start_ns) / 1e3,
                    "args": {"frame": r.frame, "queued_us": (r.queued_ns - t0) / 1e3},
                }
            )
        return {"traceEvents": events, "displayTimeUnit": "ms"}

    def write_chrome_trace(self, path: str | os.PathLike) -> None:
        """Write :meth:`chrome_trace` to ``path`` atomically (a temporary file beside it, then os.replace)."""
        write_atomically(path, json.dumps(self.chrome_trace()).encode("utf-8"))

    def reset(self) -> None:
        """Forget the kept frames (pending commands of the current frame stay)."""
        self._frames.clear()
