"""Kernel sources and programs: loading from the installed ``kernels`` package, builds cached per process.

``#include "name.h"`` lines are resolved here, textually, from ``kernels/include`` (each header once), so the
compiler never needs a ``-I`` path (paths with spaces, Oclgrind, installed wheels all work the same), and the
cache key is the full text that was compiled.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
import threading
import warnings
from collections import deque
from dataclasses import dataclass
from importlib import resources

import pyopencl as cl

_INCLUDE = re.compile(r'^\s*#\s*include\s+"([A-Za-z0-9_./]+)"\s*$', re.M)


class BuildError(RuntimeError):
    """A program failed to build; the message carries the full build log."""


def kernel_text(name: str) -> str:
    """The text of ``kernels/<name>`` (a stage ``.cl`` or ``include/<x>.h``)."""
    return resources.files("kernels").joinpath(name).read_text(encoding="utf-8")


def expand_includes(src: str, extra: dict[str, str] | None = None, _seen: set[str] | None = None) -> str:
    """Replace ``#include "x.h"`` by ``kernels/include/x.h``, or by ``extra[x.h]`` for generated headers."""
    seen = set() if _seen is None else _seen
    extra = extra or {}

    def sub(m: re.Match) -> str:
        name = m.group(1)
        if name in seen:
            return f"/* {name} already included */"
        seen.add(name)
        if name in extra:
            body = extra[name]
        else:
            try:
                body = kernel_text(f"include/{name}")
            except FileNotFoundError:
                # Expansion ignores #if, so a header behind a disabled feature may be absent: fail only if
                # the preprocessor actually reaches it.
                return f'#error "kernels/include/{name} not found"'

        return f"/* begin {name} */\n" + expand_includes(body, extra, seen) + f"\n/* end {name} */"

    return _INCLUDE.sub(sub, src)


@dataclass(frozen=True)
class BuildLog:
    """What the compiler said while building one program: its build log and what it printed itself.

    ``log`` is the implementation's build log (``CL_PROGRAM_BUILD_LOG``, per device); ``printed`` is what
    the implementation wrote to the process's stderr during the build (PoCL's clang prints its "N warnings
    generated." summary there, outside the log). ``notes`` explain the diagnostics that are a choice made on
    purpose (:func:`explain`).
    """

    name: str
    device: str
    options: tuple[str, ...]
    log: str
    printed: str
    notes: tuple[str, ...]

    @property
    def empty(self) -> bool:
        return not (self.log.strip() or self.printed.strip())

    def warning_count(self) -> int:
        text = self.log + "\n" + self.printed
        return len(re.findall(r"\bwarning:", text))

    def format(self, full: bool = False) -> str:
        """A summary line, the notes, and the output itself where it holds a diagnostic (always if ``full``)."""
        head = f"{self.name} on {self.device} ({' '.join(self.options)})"
        if self.empty:
            return f"{head}: no compiler output"
        n = self.warning_count()
        lines = [f"{head}: {n} warnings"]
        lines += [f"  note: {x}" for x in self.notes]
        if full or n or re.search(r"\berror\b", self.log + self.printed):
            body = "\n".join(x for x in (self.log.strip(), self.printed.strip()) if x)
            lines += ["  | " + ln for ln in body.splitlines()]
        return "\n".join(lines)


# Diagnostics that follow from a choice made on purpose, and why they are harmless: (pattern, note).
KNOWN = (
    (
        re.compile(r"without '(avx512f|avx)' enabled changes the ABI"),
        "-Wpsabi: the packet is wider than the vector registers the compiler targets (trace.packet forced above"
        " the device profile's width), so clang notes that such vectors pass in memory between functions it"
        " does not inline. A program is one compilation unit with no external callers, so no ABI is crossed;"
        " the cost is the spills, which is why the device profile picks the native width.",
    ),
)


def explain(text: str) -> tuple[str, ...]:
    """The notes of :data:`KNOWN` whose diagnostic appears in ``text``."""
    return tuple(note for pat, note in KNOWN if pat.search(text))


_stderr_lock = threading.Lock()


def build_quietly(prg: cl.Program, options: list[str]) -> tuple[str, Exception | None]:
    """Build ``prg``, keeping what the implementation prints to fd 2 and PyOpenCL's warning out of sight.

    Returns (what was printed, the build error or None). Builds hold a lock, so two threads never swap fd 2
    under each other; what another thread writes to stderr during a build lands in that build's record.
    """
    with _stderr_lock, tempfile.TemporaryFile(mode="w+b") as tmp, warnings.catch_warnings():
        # PyOpenCL warns "Non-empty compiler output encountered" on every build with a log; the log is kept.
        warnings.filterwarnings("ignore", category=cl.CompilerWarning)
        saved = os.dup(2)
        err = None
        try:
            os.dup2(tmp.fileno(), 2)
            try:
                prg.build(options=options)
            except cl.Error as exc:
                err = exc
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        tmp.seek(0)
        return tmp.read().decode("utf-8", "replace"), err


def _logs(prg: cl.Program, ctx: cl.Context) -> str:
    logs = []
    for dev in ctx.devices:
        try:
            logs.append(prg.get_build_info(dev, cl.program_build_info.LOG))
        except cl.Error:
            pass
    return "\n".join(x.strip() for x in logs if x and x.strip())


def simulator_options(ctx: cl.Context) -> list[str]:
    """``-cl-opt-disable`` on Oclgrind: the simulator then runs the program as written, access for access.

    Oclgrind 21.10 executes some of the vector IR that its own optimizer makes wrongly: in naive.cl at packets
    8 and 16, the room's floor (object 1, the nearest object at every floor hit) came out as ``ID_NONE``, so
    the shading read the per-object tables at index 255. PoCL, Intel and Oclgrind without optimization all
    give object 1 (tests/stages/test_naive.py). What Oclgrind is for here, the accesses and values of our
    source, is checked best without the optimizer between them."""
    if any("oclgrind" in d.platform.name.lower() for d in ctx.devices):
        return ["-cl-opt-disable"]
    return []


class ProgramCache:
    """Built programs and their kernels, keyed by context, source text and options.

    Kernels are created once per program and handed out from here: each ``prg.name`` lookup in PyOpenCL
    builds a new ``cl.Kernel``. Every build is silent: what the compiler said is kept in :attr:`logs`
    (``clsdf info SCENE --build-log`` shows it) and put in full into the :class:`BuildError` of a failed
    build.
    """

    def __init__(self) -> None:
        self._programs: dict[tuple, cl.Program] = {}
        self._kernels: dict[tuple, cl.Kernel] = {}
        self.builds = 0
        self.logs: deque[BuildLog] = deque(maxlen=256)  # the latest builds; a viewer builds without end

    def program(self, ctx: cl.Context, src: str, options: list[str], name: str = "program") -> cl.Program:
        digest = hashlib.sha256(src.encode()).hexdigest()
        key = (ctx.int_ptr, digest, tuple(options))  # the simulator's options follow from the context
        prg = self._programs.get(key)
        if prg is None:
            options = [*options, *simulator_options(ctx)]
            prg = cl.Program(ctx, src)
            printed, err = build_quietly(prg, options)
            log = _logs(prg, ctx)
            if err is not None:
                text = "\n".join(x for x in (log, printed.strip()) if x) or str(err)
                raise BuildError(f"OpenCL build of {name} failed ({' '.join(options)}):\n{text}") from None
            dev = ", ".join(d.name.strip() for d in ctx.devices)
            rec = BuildLog(name, dev, tuple(options), log, printed, explain(log + printed))
            self.logs.append(rec)
            self._programs[key] = prg
            self.builds += 1
        return prg

    def kernel(self, prg: cl.Program, name: str) -> cl.Kernel:
        key = (prg.int_ptr, name)
        k = self._kernels.get(key)
        if k is None:
            k = self._kernels[key] = cl.Kernel(prg, name)
        return k


CACHE = ProgramCache()


def build(
    ctx: cl.Context, stage: str, options: list[str], generated: dict[str, str] | None = None
) -> cl.Program:
    """Build ``kernels/<stage>.cl`` with its includes expanded, through the process-wide cache."""
    src = expand_includes(kernel_text(f"{stage}.cl"), generated)
    return CACHE.program(ctx, src, options, name=f"{stage}.cl")
