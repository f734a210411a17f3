"""Quiet builds: what an OpenCL implementation prints while it compiles, kept out of the process's stderr.

Its own module so that both hostsched.program (every kernel build) and hostsched.device (the one-work-item ISA
probe) use it without importing each other.
"""

from __future__ import annotations

import os
import tempfile
import threading
import warnings

import pyopencl as cl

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
