"""User-facing errors. The CLI prints their message as one line and exits with status 2."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class UserError(ValueError):
    """A mistake in what the user gave us (a file, an option, a value), not a bug.

    The message names the file, the place and the valid choices, on one line.
    """


def nearest(word: str, choices: Iterable[str]) -> str:
    """``" (did you mean 'x'?)"`` for the closest choice, or ``""`` when none is close."""
    m = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{m[0]}'?)" if m else ""


def choices(items: Iterable[str]) -> str:
    """Sorted, comma-separated valid choices for an error message."""
    return ", ".join(sorted(items))
