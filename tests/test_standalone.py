"""The repository stands alone (issue 20): nothing it documents, prints or tests needs a file beside it.

Checks the documentation (README, docs/, perf/README, the assets' SOURCES), every ``--help`` of the CLI and of
the benchmarks, and the sources of the tests and benchmarks for paths that leave the repository; and the skip
guard (tests/skipguard.py) on a small suite of its own, run by pytest in a subprocess.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.skipguard import REPO, outside_paths

# The development folder's name, spelled in pieces so that this file does not match its own search.
_DEV = "sha" + "red"
SHARED = re.compile(r"\.\./" + _DEV + r"\b|\b" + _DEV + r"/(?:DESIGN|STYLE|notes|peers|meshes|devices)\b")
# A path climbing out of the folder of the file that names it.
CLIMB = re.compile(r"(?<![\w./-])(?:\.\./)+[\w./-]*")

DOCS = [REPO / "README.md", REPO / "perf" / "README.md", REPO / "scenes" / "assets" / "SOURCES.md"]
DOCS += sorted((REPO / "docs").rglob("*.md"))


def _leaks(text: str, base: Path) -> list[str]:
    """Mentions of the development folder, and relative paths that, read from ``base``, leave the repository
    for something that is there (a folder beside this checkout) or are a Markdown link's target. A placeholder
    for the user's own path (``--ab ../other-checkout``) names nothing beside the repository and passes."""
    bad = [m.group(0) for m in SHARED.finditer(text)]
    links = set(re.findall(r"\]\(([^)#\s]+)\)", text))
    for m in CLIMB.finditer(text):
        tok = m.group(0)
        p = Path(os.path.realpath(base / tok))
        if p != REPO and REPO not in p.parents and (p.exists() or tok in links):
            bad.append(tok)
    return bad


def test_docs_exist_and_readme_links_the_architecture():
    arch = REPO / "docs" / "architecture.md"
    assert arch.is_file()
    assert "docs/architecture.md" in (REPO / "README.md").read_text()


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_docs_point_inside_the_repository(path):
    text = path.read_text()
    assert not _leaks(text, path.parent), f"{path.relative_to(REPO)}: {_leaks(text, path.parent)}"
    # Markdown links to files must name files that exist in the repository
    for target in re.findall(r"\]\(([^)#\s]+)\)", text):
        if "://" in target:
            continue
        assert (path.parent / target).exists(), f"{path.relative_to(REPO)}: broken link {target}"


def _help_texts(parser: argparse.ArgumentParser, prefix: str = "") -> dict[str, str]:
    """``--help`` of a parser and of each of its subcommands, by command line."""
    out = {prefix or parser.prog: parser.format_help()}
    for act in parser._actions:
        if isinstance(act, argparse._SubParsersAction):
            for name, sub in act.choices.items():
                out.update(_help_texts(sub, f"{prefix or parser.prog} {name}"))
    return out


BENCHES = ("bake", "trace_bench", "ladder", "scene_b")


def test_cli_help_points_inside_the_repository():
    from clsdf.cli import build_parser

    texts = _help_texts(build_parser(), "clsdf")
    assert {"clsdf render", "clsdf info", "clsdf devices", "clsdf bake"} <= set(texts)
    for cmd, text in texts.items():
        assert not _leaks(text, REPO), f"{cmd} --help: {_leaks(text, REPO)}"


@pytest.mark.parametrize("bench", BENCHES)
def test_benchmark_help_points_inside_the_repository(bench):
    import importlib

    mod = importlib.import_module(f"perf.{bench}")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), pytest.raises(SystemExit) as e:
        mod.main(["--help"])
    assert e.value.code == 0
    text = buf.getvalue()
    assert "usage" in text and not _leaks(text, REPO), f"perf.{bench} --help: {_leaks(text, REPO)}"


def test_tests_and_benchmarks_read_only_the_repository():
    """No source of the tests or benchmarks builds a path to a folder beside the repository."""
    climb3 = "parent.parent" + ".parent"
    me = {Path(__file__).resolve(), REPO / "tests" / "skipguard.py"}
    for folder in ("tests", "perf"):
        for src in sorted((REPO / folder).rglob("*.py")):
            if src.resolve() in me:
                continue
            text = src.read_text()
            assert climb3 not in text and not SHARED.search(text), f"{src.relative_to(REPO)} reaches outside"


def test_outside_paths():
    assert outside_paths("/nowhere/meshes/dragon.ply is absent") == ["/nowhere/meshes/dragon.ply"]
    assert outside_paths("../beside/meshes absent") == ["../beside/meshes"]
    assert outside_paths(f"{REPO}/scenes/assets/dragon.ply is absent") == []
    assert outside_paths("scenes/assets/x.ply is absent") == []  # relative to the root: inside
    assert outside_paths("CLSDF_BUILTINS=1 needs AVX-512 / avx512f") == []
    assert outside_paths("Oclgrind is not installed (pip install 'clsdf[oclgrind]')") == []
    assert outside_paths("see https://example.org/a/b") == []


SUITE = """
import pytest

def test_outside():
    pytest.skip("/nowhere/beside/meshes/dragon.ply is absent")

def test_climbs():
    pytest.skip("../beside/meshes absent")

@pytest.mark.skipif(True, reason="needs AVX-512 (avx512f)")
def test_isa():
    pass

def test_inside():
    pytest.skip("{repo}/scenes/assets is empty")

@pytest.mark.xfail(reason="/nowhere/x", strict=True)
def test_xfail():
    assert False

def test_runs():
    pass
"""


def test_skip_guard_fails_skips_that_need_outside_files(tmp_path):
    (tmp_path / "test_mini.py").write_text(SUITE.replace("{repo}", str(REPO)))
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "tests.skipguard", "-p", "no:cacheprovider", "-rA", "-q"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = p.stdout
    assert p.returncode == 1, out
    assert re.search(r"2 failed, 1 passed, 2 skipped, 1 xfailed", out), out
    assert "FAILED test_mini.py::test_outside" in out and "FAILED test_mini.py::test_climbs" in out
    assert "skip reason names a path outside the repository" in out
