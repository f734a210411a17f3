"""Kernel sources and programs: loading from the installed ``kernels`` package, builds cached per process.

``#include "name.h"`` lines are resolved here, textually, from ``kernels/include`` (each header once), so the
compiler never needs a ``-I`` path (paths with spaces, Oclgrind, installed wheels all work the same), and the
cache key is the full text that was compiled.
"""

from __future__ import annotations

import hashlib
import re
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


class ProgramCache:
    """Built programs and their kernels, keyed by context, source text and options.

    Kernels are created once per program and handed out from here: each ``prg.name`` lookup in PyOpenCL
    builds a new ``cl.Kernel``.
    """

    def __init__(self) -> None:
        self._programs: dict[tuple, cl.Program] = {}
        self._kernels: dict[tuple, cl.Kernel] = {}
        self.builds = 0

    def program(self, ctx: cl.Context, src: str, options: list[str]) -> cl.Program:
        digest = hashlib.sha256(src.encode()).hexdigest()
        key = (ctx.int_ptr, digest, tuple(options))
        prg = self._programs.get(key)
        if prg is None:
            prg = cl.Program(ctx, src)
            try:
                prg.build(options=options)
            except cl.Error as exc:
                logs = []
                for dev in ctx.devices:
                    try:
                        logs.append(prg.get_build_info(dev, cl.program_build_info.LOG))
                    except cl.Error:
                        pass
                log = "\n".join(x for x in logs if x) or str(exc)
                raise BuildError(f"OpenCL build failed ({' '.join(options)}):\n{log}") from None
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
    return CACHE.program(ctx, src, options)
