"""A pytest plugin (loaded by setup.cfg's ``-p tests.skipguard``): a skip whose reason names a path outside
the repository fails instead.

A clone with nothing beside it must test everything (issue 20): a test that skips because a file outside the
repository is missing would pass quietly on every machine but the one it was written on. Skips for an ISA, an
optional implementation or a missing extra name no such path and stay skips.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

# Candidates: an absolute POSIX path, a home-relative one, or a relative path that climbs out ("../x").
_PATH = re.compile(r"(?<![\w.:/-])(?:~?/|\.\./)[\w.+@%-]*(?:/[\w.+@%-]*)*")


def outside_paths(text: str, repo: Path = REPO) -> list[str]:
    """The paths in ``text`` that lie outside ``repo``: absolute ones not under it and ``../`` ones, which are
    read from the repository's root (where the suite runs) and so climb out of it.

    Parameters
    ----------
    text : a skip reason
    repo : the repository's root

    Returns
    -------
    list of str : the offending paths, in the order they appear
    """
    root = Path(os.path.realpath(repo))
    bad = []
    for m in _PATH.finditer(text):
        tok = m.group(0).rstrip(".")
        if tok == "/":  # a slash between words ("AVX2 / AVX-512"), not a path
            continue
        p = Path(os.path.expanduser(tok))
        p = Path(os.path.realpath(p if p.is_absolute() else root / p))
        if p != root and root not in p.parents:
            bad.append(tok)
    return bad


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    if not rep.skipped or hasattr(rep, "wasxfail") or not isinstance(rep.longrepr, tuple):
        return
    reason = str(rep.longrepr[2])
    bad = outside_paths(reason)
    if bad:
        rep.outcome = "failed"
        rep.longrepr = (
            f"skip reason names a path outside the repository ({', '.join(bad)}): {reason}\n"
            "a clone with nothing beside it must run this test: ship what it needs (scenes/assets, tests/data)"
        )
