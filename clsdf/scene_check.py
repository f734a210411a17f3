"""Checks for values read from a scene file, and the one error they raise.

Every reader takes the raw value and its key path (``("objects", 3, "shape", "sphere", "radius")``), checks
type and range, and returns a clean Python value, or raises :class:`SceneError` naming the file, the line, the
place and the valid choices on one line::

    room.toml:42: objects[3].shape.sphere.radius: -1 is out of range; expected a number > 0

Limits that protect the float32 kernels: every number has magnitude at most ``MAX_ABS``, and quantities that
must be positive are at least ``MIN_POSITIVE`` (the code generator formats them as float32 literals). Positions
(camera, target, lights, objects and their animation keys: :func:`position`) are the exception: they reach the
kernels only as float64 differences from the camera or the scene code's anchor (clsdf/render.py), so they may
be any finite number up to ``MAX_POSITION``; what reaches the kernels is then the scene's own extent, whose
sizes and offsets keep ``MAX_ABS``.
"""

from __future__ import annotations

import datetime
import json
import math
import numbers
import re
from collections.abc import Collection, Iterable, Mapping
from typing import Any, NoReturn

from clsdf.errors import UserError, choices, nearest
from clsdf.scene_locate import Path, line_of, locate_keys

MAX_ABS = 1.0e6
MIN_POSITIVE = 1.0e-6
# Positions: float64 spacing at 1e12 is 1.2e-4, a ten-thousandth of the 1-unit scenes placed there; a
# position beyond 1e15 (spacing 0.125) could no longer hold a scene at the sizes MAX_ABS allows to be small.
MAX_POSITION = 1.0e15

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+\Z")


class SceneError(UserError):
    """A scene file (or dict) that is not a valid scene.

    The message is one line: ``"<file>:<line>: <place>: <problem>; expected <choices>"``; the line is left out
    where it is unknown (a scene built from a dict), the expected part where there is no list of choices.

    Attributes
    ----------
    file : str
        The scene file as the user named it, or ``"<scene>"`` for a dict.
    line : int or None
        1-based line of ``place`` in the file, best effort.
    column : int or None
        1-based column, only for malformed TOML (``"<file>:<line>:<col>: invalid TOML: <msg>"``).
    place : str
        Key path in the scene, ``"objects[3].shape.a.sphere.radius"``; ``""`` for whole-file problems.
    problem, expected : str
        The two halves of the message after the place.
    """

    def __init__(
        self,
        file: str,
        line: int | None,
        place: str,
        problem: str,
        expected: str | None = None,
        column: int | None = None,
    ) -> None:
        self.file, self.line, self.place, self.problem, self.expected = file, line, place, problem, expected
        self.column = column
        head = file if line is None else f"{file}:{line}"
        if line is not None and column is not None:
            head += f":{column}"
        msg = f"{head}: {place}: {problem}" if place else f"{head}: {problem}"
        if expected:
            msg += f"; expected {expected}"
        # one line, whatever the user's strings held
        super().__init__(msg.replace("\r", " ").replace("\n", " "))


def format_place(path: Path) -> str:
    """``("objects", 3, "shape")`` -> ``"objects[3].shape"``; odd keys are quoted as TOML would."""
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            key = p if _BARE_KEY.match(p) else json.dumps(p[:60], ensure_ascii=False)
            out += key if not out else f".{key}"
    return out


def quote(s: str, limit: int = 60) -> str:
    """A user string made safe for a one-line message: quoted, escaped, shortened."""
    return repr(s[:limit]) + ("..." if len(s) > limit else "")


def describe(v: Any) -> str:
    """What a raw value is, for "got ..." messages."""
    if isinstance(v, bool):
        return f"a boolean ({str(v).lower()})"
    if isinstance(v, int):
        return f"an integer ({show(v)})"
    if isinstance(v, float):
        return f"a float ({show(v)})"
    if isinstance(v, str):
        return f"a string ({quote(v, 30)})"
    if isinstance(v, list | tuple):
        return f"an array of {len(v)}"
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, datetime.date | datetime.time):
        return "a date/time"
    return f"a {type(v).__name__}"


def show(v: Any) -> str:
    """A number as the message shows it."""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, int):
        s = str(v)
        return s if len(s) <= 20 else s[:17] + "..."
    if isinstance(v, float):
        return f"{v:g}"
    return describe(v)


class Ctx:
    """Where errors go: the file label and the located lines of its text."""

    def __init__(self, file: str, text: str | None) -> None:
        self.file = file
        self._lines = locate_keys(text) if text else {}

    def line(self, path: Path) -> int | None:
        return line_of(self._lines, path)

    def fail(self, path: Path, problem: str, expected: str | None = None) -> NoReturn:
        raise SceneError(self.file, self.line(path), format_place(path), problem, expected)


def table(ctx: Ctx, v: Any, path: Path, what: str = "a table") -> dict[str, Any]:
    """``v`` as a dict with string keys."""
    if not isinstance(v, dict):
        ctx.fail(path, f"got {describe(v)}", what)
    for k in v:
        if not isinstance(k, str):
            ctx.fail(path, f"key {show(k)} is not a string", "string keys")
    return v


def keys(
    ctx: Ctx, d: Mapping[str, Any], path: Path, allowed: Collection[str], required: Iterable[str] = ()
) -> None:
    """Reject unknown keys (with the nearest valid one) and missing required keys."""
    for k in d:
        if k not in allowed:
            ctx.fail(path + (k,), f"unknown key{nearest(k, allowed)}", f"one of: {choices(allowed)}")
    for k in required:
        if k not in d:
            ctx.fail(path, f"missing key '{k}'", f"keys: {choices(allowed)}")


def _range_text(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return ""


def number(
    ctx: Ctx,
    v: Any,
    path: Path,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    max_abs: float = MAX_ABS,
) -> float:
    """A finite int or float (never a bool or a string) within the given bounds, as a float.

    ``lo=0, lo_open=True`` (a size) also demands at least ``MIN_POSITIVE``; every number has magnitude at most
    ``max_abs`` (``MAX_ABS``, or ``MAX_POSITION`` for positions).
    """
    rng = _range_text(lo, hi, lo_open, hi_open)
    want = f"a number {rng}".rstrip()
    # numbers.Real also admits numpy scalars from generators; bool is a Real too, so it is excluded by name
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        ctx.fail(path, f"got {describe(v)}", want)
    if isinstance(v, numbers.Integral) and abs(int(v)) > max_abs:
        # checked before float(), which overflows on huge TOML integers
        ctx.fail(path, f"{show(int(v))} is too large", f"a magnitude <= {max_abs:g}")
    try:
        x = float(v)
    except (OverflowError, ValueError):
        ctx.fail(path, f"{show(v)} is too large", f"a magnitude <= {max_abs:g}")
    if not math.isfinite(x):
        ctx.fail(path, f"{show(x)} is not a finite number", f"a finite number {rng}".rstrip())
    if (lo is not None and (x <= lo if lo_open else x < lo)) or (
        hi is not None and (x >= hi if hi_open else x > hi)
    ):
        ctx.fail(path, f"{show(v)} is out of range", want)
    if abs(x) > max_abs:
        ctx.fail(path, f"{show(v)} is too large", f"a magnitude <= {max_abs:g}")
    if lo == 0 and lo_open and x < MIN_POSITIVE:
        ctx.fail(path, f"{show(v)} is too small", f"a number >= {MIN_POSITIVE:g}")
    return x


def integer(ctx: Ctx, v: Any, path: Path, lo: int, hi: int) -> int:
    """A TOML integer (not a float, not a bool) in ``[lo, hi]``."""
    want = f"an integer in [{lo}, {hi}]"
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        ctx.fail(path, f"got {describe(v)}", want)
    if not lo <= int(v) <= hi:
        ctx.fail(path, f"{show(int(v))} is out of range", want)
    return int(v)


def array(ctx: Ctx, v: Any, path: Path, n: int, what: str) -> list[Any] | tuple[Any, ...]:
    """An array of exactly ``n`` items; ``what`` names its form in the message (``"[x, y, z]"``)."""
    if getattr(v, "ndim", None) == 1 and hasattr(v, "tolist"):
        v = v.tolist()  # a numpy vector from a generator
    if not isinstance(v, list | tuple):
        ctx.fail(path, f"got {describe(v)}", f"an array of {n} numbers {what}")
    if len(v) != n:
        ctx.fail(path, f"got {len(v)} numbers", f"an array of {n} numbers {what}")
    return v


def vec3(ctx: Ctx, v: Any, path: Path, **bounds: Any) -> tuple[float, float, float]:
    """Three finite numbers ``[x, y, z]``, each within ``bounds`` (as for :func:`number`)."""
    a = array(ctx, v, path, 3, "[x, y, z]")
    x, y, z = (number(ctx, c, path + (i,), **bounds) for i, c in enumerate(a))
    return (x, y, z)


def position(ctx: Ctx, v: Any, path: Path) -> tuple[float, float, float]:
    """A point in the world: three finite numbers of magnitude at most ``MAX_POSITION`` (module docstring)."""
    a = array(ctx, v, path, 3, "[x, y, z]")
    x, y, z = (number(ctx, c, path + (i,), max_abs=MAX_POSITION) for i, c in enumerate(a))
    return (x, y, z)


def string(
    ctx: Ctx, v: Any, path: Path, allowed: Collection[str] | None = None, what: str = "a string"
) -> str:
    """A string; with ``allowed``, one of them, returned as the canonical constant from ``allowed``."""
    if not isinstance(v, str):
        exp = what if allowed is None else f"one of: {choices(allowed)}"
        ctx.fail(path, f"got {describe(v)}", exp)
    if allowed is None:
        return v
    for a in allowed:
        if a == v:
            # the constant from our own table, so no user string object survives
            return a
    ctx.fail(path, f"unknown value {quote(v)}{nearest(v, allowed)}", f"one of: {choices(allowed)}")
