"""Find the line of every key path in a TOML text, so scene errors can name a line.

``tomllib`` returns plain dicts with no positions. This is a small scanner over the *already validated* text
that records where each key, table header and array element starts::

    [[objects]]                   ("objects", 0)            -> line 1
    name = "lamp"                 ("objects", 0, "name")    -> line 2
    shape = { sphere = { radius = 1.0 } }
                                  ("objects", 0, "shape", "sphere", "radius") -> line 3
    children = [ {...}, {...} ]   ("objects", 0, "shape", "children", 1)    -> that element's line

It understands headers, arrays of tables (a header below ``[[a]]`` refers to the last ``a``), dotted keys,
inline tables, arrays and every string form. It is best effort: on anything it does not follow it stops and
keeps what it found, because a missing line number must never turn into a crash while reporting an error.
"""

from __future__ import annotations

import bisect
import re

Path = tuple[str | int, ...]

_BARE = re.compile(r"[A-Za-z0-9_-]+")
# A scalar (number, bool, date) runs up to the next delimiter; dates may hold one space.
_SCALAR_END = re.compile(r"[,\]}\n#]|\r\n")


class _Stop(Exception):
    """The scanner met text it does not follow; keep what was found."""


class _Scanner:
    def __init__(self, text: str) -> None:
        self.s = text
        self.n = len(text)
        self.found: dict[Path, int] = {}
        self._starts = [0] + [m.end() for m in re.finditer(r"\n", text)]
        # count of [[a.b]] headers seen per resolved path, to index arrays of tables
        self._aot: dict[Path, int] = {}

    def line(self, pos: int) -> int:
        return bisect.bisect_right(self._starts, pos)

    def mark(self, path: Path, pos: int) -> None:
        self.found.setdefault(path, self.line(pos))

    # -- low-level skipping -------------------------------------------------------------------------
    def ws(self, i: int) -> int:
        while i < self.n and self.s[i] in " \t":
            i += 1
        return i

    def ws_nl(self, i: int) -> int:
        """Skip whitespace, newlines and comments (inside arrays, and between statements)."""
        while i < self.n:
            c = self.s[i]
            if c in " \t\r\n":
                i += 1
            elif c == "#":
                j = self.s.find("\n", i)
                i = self.n if j < 0 else j + 1
            else:
                break
        return i

    def string(self, i: int) -> tuple[str, int]:
        """Read a string of any of the four forms at ``i``; returns its raw body (escapes left as-is)."""
        q = self.s[i]
        if self.s.startswith(q * 3, i):
            j = i + 3
            while True:
                k = self.s.find(q * 3, j)
                if k < 0:
                    raise _Stop
                if q == '"' and _escaped(self.s, k):
                    j = k + 1
                    continue
                # a closing run may be up to five quotes: the last three close the string
                while k + 3 < self.n and self.s[k + 3] == q:
                    k += 1
                return self.s[i + 3 : k], k + 3
        j = i + 1
        while j < self.n:
            c = self.s[j]
            if c == "\\" and q == '"':
                j += 2
                continue
            if c == q:
                return self.s[i + 1 : j], j + 1
            if c == "\n":
                raise _Stop
            j += 1
        raise _Stop

    # -- keys and values ---------------------------------------------------------------------------
    def key(self, i: int) -> tuple[list[str], int]:
        parts: list[str] = []
        while True:
            i = self.ws(i)
            if i < self.n and self.s[i] in "\"'":
                body, i = self.string(i)
                parts.append(_unescape(body) if self.s[i - 1] == '"' else body)
            else:
                m = _BARE.match(self.s, i)
                if not m:
                    raise _Stop
                parts.append(m.group())
                i = m.end()
            i = self.ws(i)
            if i < self.n and self.s[i] == ".":
                i += 1
                continue
            return parts, i

    def keyval(self, i: int, base: Path) -> int:
        """``key = value`` at ``i`` below ``base``; returns the position after the value."""
        start = i
        parts, i = self.key(i)
        for n in range(1, len(parts) + 1):
            self.mark(base + tuple(parts[:n]), start)
        if i >= self.n or self.s[i] != "=":
            raise _Stop
        return self.value(self.ws(i + 1), base + tuple(parts))

    def value(self, i: int, path: Path) -> int:
        if i >= self.n:
            raise _Stop
        c = self.s[i]
        if c in "\"'":
            return self.string(i)[1]
        if c == "{":
            i = self.ws(i + 1)
            if i < self.n and self.s[i] == "}":
                return i + 1
            while True:
                i = self.ws(self.keyval(self.ws(i), path))
                if i < self.n and self.s[i] == ",":
                    i += 1
                elif i < self.n and self.s[i] == "}":
                    return i + 1
                else:
                    raise _Stop
        if c == "[":
            i, index = i + 1, 0
            while True:
                i = self.ws_nl(i)
                if i < self.n and self.s[i] == "]":
                    return i + 1
                self.mark(path + (index,), i)
                i = self.ws_nl(self.value(i, path + (index,)))
                index += 1
                if i < self.n and self.s[i] == ",":
                    i += 1
                elif i < self.n and self.s[i] == "]":
                    return i + 1
                else:
                    raise _Stop
        m = _SCALAR_END.search(self.s, i)
        end = self.n if m is None else m.start()
        if end == i:
            raise _Stop
        return end

    # -- statements --------------------------------------------------------------------------------
    def resolve(self, parts: list[str]) -> Path:
        """A header's key path with the index of the last element of every array of tables it crosses."""
        path: Path = ()
        for p in parts:
            path += (p,)
            if path in self._aot:
                path += (self._aot[path] - 1,)
        return path

    def document(self) -> None:
        i, base = 0, ()
        while True:
            i = self.ws_nl(i)
            if i >= self.n:
                return
            start = i
            if self.s.startswith("[[", i):
                parts, i = self.key(i + 2)
                if not self.s.startswith("]]", i):
                    raise _Stop
                i += 2
                array = self.resolve(parts[:-1]) + (parts[-1],)
                self.mark(array, start)
                self._aot[array] = self._aot.get(array, 0) + 1
                base = array + (self._aot[array] - 1,)
                self.mark(base, start)
            elif self.s[i] == "[":
                parts, i = self.key(i + 1)
                if i >= self.n or self.s[i] != "]":
                    raise _Stop
                i += 1
                base = self.resolve(parts)
                for n in range(1, len(base) + 1):
                    self.mark(base[:n], start)
            else:
                i = self.keyval(i, base)
            # the rest of the line may hold only a comment
            i = self.ws(i)
            if i < self.n and self.s[i] == "#":
                j = self.s.find("\n", i)
                i = self.n if j < 0 else j
            if i < self.n and self.s[i] not in "\r\n":
                raise _Stop


def _escaped(s: str, k: int) -> bool:
    """Whether the quote at ``k`` is preceded by an odd number of backslashes."""
    n = 0
    while k - n - 1 >= 0 and s[k - n - 1] == "\\":
        n += 1
    return n % 2 == 1


def _unescape(body: str) -> str:
    # Quoted keys are rare in scenes; resolve the common escapes and leave the rest as written.
    return body.replace('\\"', '"').replace("\\\\", "\\")


def locate_keys(text: str) -> dict[Path, int]:
    """Map every key path found in ``text`` to its 1-based line.

    Parameters
    ----------
    text : str
        TOML source that ``tomllib`` has accepted.

    Returns
    -------
    dict
        ``{("objects", 0, "shape"): 7, ...}``; array elements are keyed by their int index. Paths the scanner
        could not reach are absent.
    """
    sc = _Scanner(text)
    try:
        sc.document()
    except (_Stop, IndexError, ValueError, RecursionError):
        pass
    return sc.found


def line_of(found: dict[Path, int], path: Path) -> int | None:
    """The line of ``path``, or of its longest located prefix (the table holding a missing key)."""
    for n in range(len(path), 0, -1):
        line = found.get(path[:n])
        if line is not None:
            return line
    return None
