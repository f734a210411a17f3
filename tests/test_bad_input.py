"""Bad input (issue 8): every file of the generated corpus ``tests/data/bad/`` through the CLI, and hypothesis
fuzzing of the scene loader and the CLI's argument parsing.

Each corpus case must give exit status 2 and one ``clsdf: error:`` line naming the file, with no traceback,
nothing written to its output directory and nothing in the field cache (``CLSDF_CACHE`` points at an empty
directory for the run). The cases run in one driver process that calls ``clsdf.cli.main`` (the console script
is ``sys.exit(main())``), as in tests/test_cli.py: a process per case would cost a second each.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from clsdf.cli import main
from clsdf.errors import UserError
from clsdf.scene import Scene
from tests.conftest import REPO

BAD = REPO / "tests" / "data" / "bad"
CASES: dict[str, dict] = json.loads((BAD / "cases.json").read_text())

_DRIVER = textwrap.dedent("""\
    import contextlib, io, json, sys, traceback
    from clsdf.cli import main
    results = []
    for argv in json.load(sys.stdin):
        err, out = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
                rc = main(argv)
        except BaseException:
            rc, err = "raised", io.StringIO(traceback.format_exc())
        results.append((rc, err.getvalue(), out.getvalue()))
    print(json.dumps(results))
""")


def _argv(rel: str, command: str, out: Path) -> list[str]:
    target = out / ("x.npz" if command == "bake" else "x.png")
    return [command, str(BAD / rel), "-o", str(target)]


@pytest.fixture(scope="module")
def corpus_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("bad")
    cache = base / "cache"
    cache.mkdir()
    names, payload, dirs = [], [], {}
    for rel, case in CASES.items():
        out = base / "out" / rel.replace("/", "_")
        out.mkdir(parents=True)
        names.append(rel)
        dirs[rel] = out
        payload.append(_argv(rel, case["command"], out))
    env = dict(
        os.environ,
        CLSDF_CACHE=str(cache),
        PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
    )
    for k in ("CLSDF_DEVICE", "PYOPENCL_CTX"):
        env.pop(k, None)
    r = subprocess.run(
        [sys.executable, "-c", _DRIVER],
        input=json.dumps(payload),
        cwd=base,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    results = dict(zip(names, json.loads(r.stdout.splitlines()[-1]), strict=True))
    return results, dirs, cache


def test_corpus_is_what_the_script_writes(tmp_path):
    """The committed corpus is exactly tests/data/make_bad.py's output (regenerate it after editing that)."""
    sys.path.insert(0, str(REPO / "tests" / "data"))
    try:
        import make_bad
    finally:
        sys.path.pop(0)
    n = make_bad.write(tmp_path / "bad")
    got = {
        p.relative_to(tmp_path / "bad"): p.read_bytes() for p in (tmp_path / "bad").rglob("*") if p.is_file()
    }
    have = {p.relative_to(BAD): p.read_bytes() for p in BAD.rglob("*") if p.is_file()}
    assert len(got) == n and got.keys() == have.keys()
    assert [k for k in got if got[k] != have[k]] == []
    assert len(CASES) >= 200  # every kind of bad file, every key with every wrong type


@pytest.mark.parametrize("rel", list(CASES))
def test_bad_file(corpus_runs, rel):
    results, dirs, cache = corpus_runs
    rc, err, out = results[rel]
    assert rc == 2, f"{rel}: exit {rc}\n{err[-2000:]}"
    assert "Traceback" not in err, err
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), f"{rel}: {err!r}"
    assert lines[0].startswith("clsdf: error: ")
    assert "No module named" not in lines[0] and "Errno" not in lines[0], lines[0]  # says what is wrong
    for needle in CASES[rel]["needles"]:
        assert needle in lines[0], f"{rel}: {needle!r} not in {lines[0]!r}"
    assert out == ""
    assert os.listdir(dirs[rel]) == [], f"{rel}: wrote {os.listdir(dirs[rel])}"


def test_nothing_cached(corpus_runs):
    """No field baked from a bad file is kept. The programs folder may hold kernel builds (Intel's runtime, whose
    binaries clsdf keeps: hostsched.program), which no input file changes."""
    _, _, cache = corpus_runs
    kept = [p for p in cache.rglob("*") if p.relative_to(cache).parts[0] != "programs"]
    assert sorted(p.name for p in kept) == []
    for p in (cache / "programs").glob("*"):  # whole entries only: a binary and its log, no temporary file
        assert p.suffix in (".bin", ".json") and not p.name.startswith("."), p.name


# ---- fuzzing ------------------------------------------------------------------------------------------

_KEYS = [
    "camera",
    "position",
    "target",
    "up",
    "fov",
    "resolution",
    "lights",
    "color",
    "intensity",
    "radius",
    "materials",
    "m",
    "specular",
    "sss",
    "density",
    "objects",
    "name",
    "material",
    "rotation",
    "scale",
    "shape",
    "sphere",
    "box",
    "size",
    "op",
    "union",
    "a",
    "b",
    "children",
    "mesh",
    "field",
    "sky",
    "settings",
    "trace",
    "max_steps",
    "timeline",
    "fps",
    "frames",
    "animation",
    "frame",
    "x",
]
_SCALARS = (
    st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.sampled_from(["m", "sphere", "box", "union", "half", "../x.obj"])
)
_VALUES = st.recursive(
    _SCALARS,
    lambda kids: (
        st.lists(kids, max_size=4)
        | st.dictionaries(st.sampled_from(_KEYS) | st.text(max_size=6), kids, max_size=5)
    ),
    max_leaves=30,
)
_GOOD = (BAD / "types" / "camera.fov__zero.toml").read_text().replace("fov = 0.0", "fov = 40.0")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.dictionaries(
        st.sampled_from(_KEYS[:1] + ["lights", "materials", "objects", "sky", "settings", "timeline"]),
        _VALUES,
        max_size=6,
    )
)
def test_fuzz_scene_dict(data):
    """Random nested tables: the loader returns a scene or raises its one-line UserError, nothing else."""
    try:
        Scene.from_dict(data)
    except UserError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, len(_GOOD)), st.integers(0, 40), st.text(max_size=20))
def test_fuzz_scene_text(at, cut, insert):
    """The good scene's text with a slice replaced by random text."""
    text = _GOOD[:at] + insert + _GOOD[at + cut :]
    try:
        Scene.loads(text, path=BAD / "types" / "fuzz.toml")
    except UserError as exc:
        assert "\n" not in str(exc)


_TOKENS = [
    "render",
    "info",
    "bake",
    "devices",
    "field-info",
    "--width",
    "--height",
    "--set",
    "--preset",
    "--accel",
    "--aov",
    "--device",
    "-o",
    "--output",
    "--resolution",
    "--cell",
    "--border",
    "--precision",
    "trace.max_steps=8",
    "trace.relax=9",
    "=",
    "x.png",
    "x.exr",
    "x.npz",
    "0",
    "-1",
    "1e9",
    "nan",
    "depth",
    "fast",
    "naive",
    "pocl",
    "nosuchdevice",
    "half",
    str(BAD / "toml" / "garbage.toml"),
    str(BAD / "meshes" / "garbage.obj"),
    str(BAD / "nonexistent.toml"),
    "",
]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(_TOKENS) | st.text(max_size=8), max_size=8))
def test_fuzz_cli_arguments(tmp_path_factory, argv):
    """Random argument lists (never naming a valid scene or mesh, so nothing renders): the CLI returns 0 or 2
    and on 2 prints one line; it never raises."""
    if any(a in ("devices",) for a in argv[:1]):
        argv = ["devices", "--device", "nosuchdevice"]  # listing devices is valid; keep the case an error
    out = tmp_path_factory.mktemp("fuzz")
    cwd = os.getcwd()
    err, std = io.StringIO(), io.StringIO()
    try:
        os.chdir(out)  # a relative -o lands here, and must not land at all
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
            rc = main(list(argv))
    except SystemExit as exc:  # argparse's --help / -h
        assert exc.code == 0 and ({"-h", "--help"} & set(argv) or any(a.startswith("--h") for a in argv)), (
            argv
        )
        return
    finally:
        os.chdir(cwd)
    assert rc in (0, 2), (argv, rc, err.getvalue())
    if rc == 2:
        assert len(err.getvalue().splitlines()) == 1 and err.getvalue().startswith("clsdf: error: "), argv
    assert os.listdir(out) == [], (argv, os.listdir(out))
