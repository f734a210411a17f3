"""Device buffers for frame-graph plans, reused across frames and plans.

``BufferPool.buffers(plan)`` returns one ``cl.Buffer`` per resource of the plan:

- transient resources get their slot's buffer (residents of one slot share one ``cl.Buffer`` object). Slot
  buffers are pooled: a plan's slots take, largest first, the smallest held buffer that is big enough, so the
  same plan gets the same buffers every frame and a smaller plan reuses a bigger one's. When nothing fits, a
  too-small idle buffer is released and a new one made (a resize); buffers no plan asked for stay idle until
  :meth:`BufferPool.trim`. Transient contents are undefined at the start of a frame.
- persistent resources own a buffer, kept with its contents across frames and plans while name, dtype and
  shape stay the same. Any change reallocates it, zero-filled: the resource is then *reset*, and its name is
  listed in ``pool.last_resets`` (and logged at INFO) so that, for instance, TAA can restart its accumulation.
- external resources own a buffer too (zero-filled when made, then the host's to fill, kept across frames like
  persistent ones), unless the caller passes its own in ``buffers(plan, external={name: buf})``.

The pool never blocks and needs no queue: zero-filled buffers are made with ``COPY_HOST_PTR``. Releasing a
buffer while queued commands still use it is safe (OpenCL frees it after they complete).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping

import numpy as np
import pyopencl as cl

from hostsched.graph import GraphError, Plan, Resource

log = logging.getLogger(__name__)

_RW = cl.mem_flags.READ_WRITE


class BufferPool:
    """Allocates and keeps the OpenCL buffers of :class:`~hostsched.graph.Plan` objects on one context."""

    def __init__(self, context: cl.Context) -> None:
        self.context = context
        self._slots: list[cl.Buffer] = []  # pooled transient buffers, any plan's
        self._owned: dict[str, tuple[Resource, cl.Buffer]] = {}  # persistent and external, by name
        self.last_resets: list[str] = []
        self.allocations = 0  # buffers made so far: a test and a debug aid for reuse

    def _alloc(self, nbytes: int, zero: bool) -> cl.Buffer:
        self.allocations += 1
        if zero:
            return cl.Buffer(
                self.context, _RW | cl.mem_flags.COPY_HOST_PTR, hostbuf=np.zeros(nbytes, np.uint8)
            )
        return cl.Buffer(self.context, _RW, size=nbytes)

    @staticmethod
    def _match(sizes: list[int], free: list[cl.Buffer]) -> list[cl.Buffer | None]:
        """Largest slot first, the smallest free buffer that fits it (None if none does), taken from free."""
        out: list[cl.Buffer | None] = [None] * len(sizes)
        for s in sorted(range(len(sizes)), key=lambda s: (-sizes[s], s)):
            fits = [b for b in free if b.size >= sizes[s]]
            if fits:
                out[s] = min(fits, key=lambda b: b.size)
                free.remove(out[s])
        return out

    def _slot_buffers(self, sizes: list[int]) -> list[cl.Buffer]:
        free = list(self._slots)
        out = self._match(sizes, free)
        for s, buf in enumerate(out):
            if buf is None:
                if free:  # replace the largest idle buffer that is too small: a resize, not a leak
                    old = max(free, key=lambda b: b.size)
                    free.remove(old)
                    self._slots.remove(old)
                    old.release()
                out[s] = self._alloc(sizes[s], zero=False)
                self._slots.append(out[s])
        return out  # type: ignore[return-value]

    def _owned_buffer(self, r: Resource) -> cl.Buffer:
        held = self._owned.get(r.name)
        if held is not None and held[0] == r:
            return held[1]
        if held is not None:
            held[1].release()
            self.last_resets.append(r.name)
            log.info(
                "persistent/external '%s' changed to %s %s: reallocated and reset to zeros",
                r.name,
                r.dtype,
                r.shape,
            )
        buf = self._alloc(r.nbytes, zero=True)
        self._owned[r.name] = (r, buf)
        return buf

    def buffers(self, plan: Plan, external: Mapping[str, cl.Buffer] | None = None) -> dict[str, cl.Buffer]:
        """The buffers of every resource in ``plan``, by name.

        Parameters
        ----------
        plan : Plan
        external : dict of str to cl.Buffer, optional
            Host-owned buffers for external resources (each at least the resource's ``nbytes``); the pool then
            neither allocates nor keeps them.

        Returns
        -------
        dict of str to cl.Buffer
            Aliased transient resources map to the same ``cl.Buffer``. ``last_resets`` lists the persistent
            and external resources this call reset to zeros (reallocated for a new dtype or shape).
        """
        external = dict(external or {})
        for name, buf in external.items():
            r = plan.resources.get(name)
            if r is None or not r.external:
                raise GraphError(f"buffers: '{name}' is not an external resource of this plan")
            if buf.size < r.nbytes:
                raise GraphError(
                    f"buffers: external '{name}' needs {r.nbytes} bytes, the given buffer has {buf.size}"
                )
        self.last_resets = []
        slot_bufs = self._slot_buffers(plan.slot_bytes)
        out: dict[str, cl.Buffer] = {}
        for name, r in plan.resources.items():
            if name in plan.slots:
                out[name] = slot_bufs[plan.slots[name]]
            elif name in external:
                out[name] = external[name]
            else:
                out[name] = self._owned_buffer(r)
        return out

    def reset_persistent(self, names: Iterable[str] | None = None) -> None:
        """Zero persistent resources (all of them, or those named) by replacing their buffers.

        The next :meth:`buffers` call hands out the new, zero-filled buffers; fetch them again each frame.
        """
        held = {n for n, (r, _) in self._owned.items() if r.persistent}
        chosen = held if names is None else set(names)
        for n in sorted(chosen):
            if n not in held:
                raise GraphError(
                    f"reset_persistent: '{n}' is not a persistent resource of this pool; "
                    f"held: {', '.join(sorted(held)) or 'none'}"
                )
            r, buf = self._owned[n]
            buf.release()
            self._owned[n] = (r, self._alloc(r.nbytes, zero=True))

    def trim(self, keep: Plan | None = None) -> None:
        """Release what ``keep`` does not use (everything when None): idle slots, persistent and external."""
        need = list(keep.slot_bytes) if keep is not None else []
        kept = {id(b) for b in self._match(need, list(self._slots)) if b is not None}
        for b in [b for b in self._slots if id(b) not in kept]:
            self._slots.remove(b)
            b.release()
        names = set(keep.resources) if keep is not None else set()
        for n in [n for n in self._owned if n not in names]:
            self._owned.pop(n)[1].release()

    def nbytes(self) -> int:
        """Device bytes currently held by the pool (slots, persistent and external buffers it made)."""
        return sum(b.size for b in self._slots) + sum(b.size for _, b in self._owned.values())

    def release(self) -> None:
        """Release every buffer; the pool may be used again afterwards (it starts empty)."""
        self.trim(None)
