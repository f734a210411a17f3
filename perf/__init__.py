"""The benchmarks (perf/README.md), and what several of them share: :func:`write_json`, :func:`round_order`."""

from __future__ import annotations

import json
import os
import random
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


def write_json(path: str | os.PathLike, result: object, indent: int = 1) -> Path:
    """Write ``result`` as JSON to ``path`` (its folder made if missing) under a temporary name, then rename it:
    a run stopped half-way leaves the last complete file. Returns the path."""
    from clsdf.atomic import write_bytes

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes(path, (json.dumps(result, indent=indent) + "\n").encode())
    return path


# Seconds to wait after each frame of a peer tool (Dr.Jit, Mitsuba 3) before the next row: its thread pool spins
# for a while after a frame, on a core the next row needs. On the 2-core Zen 4 (perf.trace_bench, scene A,
# 2026-12-24) Intel p8 took 18.8 ms right after Dr.Jit and 14.7 ms after any other row, PoCL 22 against 17 ms;
# with 25 ms of sleep the rows' IQRs fell within 5 %. A sleep before every row (100 ms) slowed every row.
PEER_SETTLE_S = 0.025


def round_order(items, k: int, seed: int = 0) -> list[T]:
    """The order of ``items`` in timed round ``k``: a permutation drawn afresh each round from ``seed`` and
    ``k`` (the same for every run), so that no row always follows the same one.

    A rotation (``items[k:] + items[:k]``) keeps every row's successor: the row after a peer's process (Dr.Jit
    spins its worker threads for a while after a frame) or after another implementation's pool paid for it in
    every round. In perf.trace_bench, PoCL p8 read 25.2 ms right after Dr.Jit and 20.6 ms for the same kernel
    with x86 builtins elsewhere in the order, 2026-12-18.
    """
    items = list(items)
    return random.Random(seed * 1_000_003 + k).sample(items, len(items))
