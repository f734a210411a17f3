"""Kernel sources and programs: loading from the installed ``kernels`` package, builds cached per process.

``#include "name.h"`` lines are resolved here, textually, from ``kernels/include`` (each header once), so the
compiler never needs a ``-I`` path (paths with spaces, Oclgrind, installed wheels all work the same), and the
cache key is the full text that was compiled.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
from collections import deque
from dataclasses import dataclass
from importlib import resources

import pyopencl as cl

from hostsched.files import write_atomically
from hostsched.quiet import build_quietly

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
    # Loaded from clsdf's binary cache (:func:`binary_cache_dir`); the log is then the original build's.
    cached: bool = False

    @property
    def empty(self) -> bool:
        return not (self.log.strip() or self.printed.strip())

    def warning_count(self) -> int:
        text = self.log + "\n" + self.printed
        return len(re.findall(r"\bwarning:", text))

    def format(self, full: bool = False) -> str:
        """A summary line, the notes, and the output itself where it holds a diagnostic (always if ``full``)."""
        head = f"{self.name} on {self.device} ({' '.join(self.options)})"
        if self.cached:
            head += ", from the binary cache"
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


# -- binaries kept between processes, for the implementations that keep none ---------------------------------
# Intel's CPU runtime keeps no build from one process to the next, so every process compiled every program
# again (`clsdf render scenes/room.toml --device intel`: 7.2-8.1 s a process, 1.2 s with the binaries kept,
# on the 2-core Zen 4 EPYC; PoCL from its own cache 1.4 s). PyOpenCL's binary cache would keep them, but ./run turns it
# off (PoCL caches its builds itself, and under PyOpenCL's cache it compiled twice), and it keys a program by
# the device's names alone, not by the CPU that CL_CONFIG_CPU_TARGET_ARCH tells Intel's runtime to compile for:
# an AVX-512 binary would be handed to a process told core-avx2. So clsdf keeps these binaries itself, keyed by
# the device, the driver, that target, the options and the whole source, each written under a temporary name and
# renamed, the oldest removed past BINARY_CACHE_MAX. A binary that no longer loads or builds is built again
# from source and replaced. CLSDF_PROGRAM_CACHE=0 turns it off.
BINARY_CACHE_VERSION = 1
BINARY_CACHE_MAX = 512


def binary_cache_dir() -> str | None:
    """``$CLSDF_CACHE/programs`` (default ``~/.cache/clsdf/programs``); None when ``CLSDF_PROGRAM_CACHE=0``."""
    if os.environ.get("CLSDF_PROGRAM_CACHE", "1") == "0":
        return None
    base = os.environ.get("CLSDF_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "clsdf")
    return os.path.join(base, "programs")


def keeps_no_builds(dev: cl.Device) -> bool:
    """Whether clsdf keeps ``dev``'s binaries: Intel's CPU runtime. PoCL and the GPU drivers cache their own
    builds; Oclgrind builds unoptimized for its checks, which take no time to speak of."""
    from hostsched.device import _is_intel_cpu

    return _is_intel_cpu(dev)


def binary_key(device: tuple[str, ...], options: list[str] | tuple[str, ...], src: str) -> str:
    """The cache key: ``device`` (:func:`device_identity`), the build options and the source, hashed."""
    h = hashlib.sha256()
    for part in (str(BINARY_CACHE_VERSION), *device, "\x1f".join(options), src):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def device_identity(dev: cl.Device) -> tuple[str, ...]:
    """What a binary was built for: platform, device and driver, and the CPU its compiler was told to target."""
    from hostsched.device import target_cpu

    plat = dev.platform
    return (plat.name, plat.version, dev.name, dev.version, dev.driver_version, target_cpu(dev) or "auto")


def _load_binary(ctx: cl.Context, path: str, options: list[str]) -> tuple[cl.Program, str, str] | None:
    """(program, log, printed) from ``path``.bin and .json, or None where absent, unreadable or refused."""
    import json

    try:
        with open(path + ".bin", "rb") as f:
            binary = f.read()
        with open(path + ".json", encoding="utf-8") as f:
            said = json.load(f)
        prg = cl.Program(ctx, ctx.devices, [binary])
    except (OSError, ValueError, cl.Error):
        return None
    _printed, err = build_quietly(prg, options)
    if err is not None:
        return None
    with contextlib.suppress(OSError):  # a read-only cache is still read
        os.utime(path + ".bin")  # recently used: the oldest are what BINARY_CACHE_MAX removes
    return prg, str(said.get("log", "")), str(said.get("printed", ""))


def _save_binary(prg: cl.Program, path: str, log: str, printed: str) -> None:
    """Keep ``prg``'s binary at ``path``.bin (its log in .json, written first); a cache that cannot be written
    is skipped, never an error."""
    import json

    try:
        (binary,) = prg.get_info(cl.program_info.BINARIES)
        folder = os.path.dirname(path)
        os.makedirs(folder, exist_ok=True)
        write_atomically(path + ".json", json.dumps({"log": log, "printed": printed}).encode())
        write_atomically(path + ".bin", bytes(binary))
        bins = [os.path.join(folder, n) for n in os.listdir(folder) if n.endswith(".bin")]
        if len(bins) > BINARY_CACHE_MAX:
            bins.sort(key=lambda b: os.stat(b).st_mtime)
            for b in bins[: len(bins) - BINARY_CACHE_MAX]:
                for ext in (".bin", ".json"):
                    with contextlib.suppress(OSError):
                        os.unlink(b[: -len(".bin")] + ext)
    except (OSError, ValueError, cl.Error):
        pass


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
        self.loaded = 0  # of those, programs loaded from the binary cache (binary_cache_dir)
        self.logs: deque[BuildLog] = deque(maxlen=256)  # the latest builds; a viewer builds without end

    def program(self, ctx: cl.Context, src: str, options: list[str], name: str = "program") -> cl.Program:
        digest = hashlib.sha256(src.encode()).hexdigest()
        key = (ctx.int_ptr, digest, tuple(options))  # the simulator's options follow from the context
        prg = self._programs.get(key)
        if prg is None:
            options = [*options, *simulator_options(ctx)]
            folder = binary_cache_dir()
            path = None
            if folder and len(ctx.devices) == 1 and keeps_no_builds(ctx.devices[0]):
                path = os.path.join(folder, binary_key(device_identity(ctx.devices[0]), options, src))
            loaded = _load_binary(ctx, path, options) if path else None
            if loaded is not None:
                prg, log, printed = loaded
                self.loaded += 1
            else:
                prg = cl.Program(ctx, src)
                printed, err = build_quietly(prg, options)
                log = _logs(prg, ctx)
                if err is not None:
                    text = "\n".join(x for x in (log, printed.strip()) if x) or str(err)
                    raise BuildError(
                        f"OpenCL build of {name} failed ({' '.join(options)}):\n{text}"
                    ) from None
                if path:
                    _save_binary(prg, path, log, printed)
            dev = ", ".join(d.name.strip() for d in ctx.devices)
            rec = BuildLog(
                name, dev, tuple(options), log, printed, explain(log + printed), loaded is not None
            )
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
