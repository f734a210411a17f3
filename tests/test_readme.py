"""The README's Quick start: exactly two commands; the first renders the default scene, the second is CI's."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import time

import numpy as np

from clsdf.image import read_image
from clsdf.scene import Scene
from tests.conftest import REPO


def quick_start() -> list[str]:
    """The command lines of the fenced block that directly follows the "## Quick start" heading."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    m = re.search(r"^## Quick start[ \t]*\n\s*```[^\n]*\n(.*?)^```", text, re.M | re.S)
    assert m, "README.md: no fenced block right after '## Quick start'"
    return [ln.strip() for ln in m.group(1).splitlines() if ln.strip()]


def ci_command() -> list[str]:
    """The test command of .ci/run: its one line that runs pytest (it also installs, and gates the gallery)."""
    lines = [ln.strip() for ln in (REPO / ".ci" / "run").read_text().splitlines()]
    cmds = [ln for ln in lines if ln and not ln.startswith("#") and "pytest" in ln.split()[:3]]
    assert len(cmds) == 1, cmds
    return shlex.split(cmds[0])


def test_exactly_two_commands():
    cmds = quick_start()
    assert len(cmds) == 2, cmds
    assert all(c.startswith("./run ") for c in cmds)  # both go through the bootstrapping script


def test_second_command_is_what_ci_runs():
    readme = shlex.split(quick_start()[1])
    ci = ci_command()
    assert ci[: len(readme)] == readme, (ci, readme)
    # CI may only make pytest quieter or louder, never select other tests.
    assert set(ci[len(readme) :]) <= {"-q", "-v", "-ra"}, ci


def test_first_command_renders_the_default_scene():
    argv = shlex.split(quick_start()[0])
    assert argv[:3] == ["./run", "clsdf", "render"]
    out = REPO / argv[argv.index("-o") + 1]
    scene = REPO / argv[3]
    existed = out.exists()
    t0 = time.time()
    try:
        # Run as written, from the repository root, inside the venv ./run already made.
        env = {k: v for k, v in os.environ.items() if k not in ("CLSDF_DEVICE", "PYOPENCL_CTX")}
        r = subprocess.run(
            argv, cwd=REPO, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300
        )
        assert r.returncode == 0, r.stderr
        assert out.is_file() and out.stat().st_mtime >= t0 - 1
        data, names = read_image(out)
        w, h = Scene.load(scene).camera.resolution
        assert data.shape == (h, w, 3) and names == ["R", "G", "B"]
        # A lit room, not a blank frame: many distinct colours, neither black nor saturated on the whole.
        px = np.round(data * 255).astype(int).reshape(-1, 3)
        assert len(np.unique(px, axis=0)) > 500
        assert 0.05 < data.mean() < 0.95
        assert r.stdout.strip().endswith(f"({w}x{h})")
    finally:
        if not existed and out.exists():
            out.unlink()
