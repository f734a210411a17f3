"""The benchmarks (perf/README.md), and what several of them share: :func:`write_json`."""

from __future__ import annotations

import json
import os
from pathlib import Path


def write_json(path: str | os.PathLike, result: object, indent: int = 1) -> Path:
    """Write ``result`` as JSON to ``path`` (its folder made if missing) under a temporary name, then rename it:
    a run stopped half-way leaves the last complete file. Returns the path."""
    from clsdf.atomic import write_bytes

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes(path, (json.dumps(result, indent=indent) + "\n").encode())
    return path
