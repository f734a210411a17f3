"""The ``clsdf`` command end to end in subprocesses: renders read back through OpenImageIO and compared with
the API's frame, ``info``, ``devices``, and every bad-input case (exit 2, one ``clsdf: error:`` line naming
the file, the place and the choices, no traceback, no output file, not even a temporary one).

Subprocesses cost 0.5-2 s each (imports, a kernel build), so the error cases run in one driver process that
calls ``clsdf.cli.main`` for each (the console script is ``sys.exit(main())``), and three of them also as
real processes.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from clsdf.image import read_image
from clsdf.render import Renderer
from clsdf.scene import Scene
from clsdf.settings import Settings
from tests.conftest import REPO

BAD = REPO / "tests" / "data" / "scenes" / "bad"
W, H = 32, 18

SCENE = """\
[camera]
position = [0.0, 1.5, 6.0]
target = [0.0, 0.5, 0.0]
fov = 40.0
resolution = [640, 360]

[[lights]]
position = [2.0, 5.0, 4.0]
intensity = 1.5

[materials.red]
color = [0.8, 0.2, 0.1]

[materials.grey]
color = [0.6, 0.6, 0.6]

[[objects]]
name = "ball"
material = "red"
position = [-0.8, 0.7, 0.0]
shape = { sphere = { radius = 0.7 } }

[[objects]]
name = "crate"
material = "grey"
position = [0.9, 0.5, -0.3]
rotation = [0.0, 30.0, 0.0]
shape = { round_box = { size = [1.0, 1.0, 1.0], radius = 0.1 } }

[[objects]]
name = "floor"
material = "grey"
shape = { plane = { normal = [0.0, 1.0, 0.0], offset = 0.0 } }
"""


def _env(**extra: str | None) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    for k, v in extra.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


def clsdf(*args: str, cwd: Path, **env: str | None) -> subprocess.CompletedProcess:
    """Run ``python -m clsdf.cli ARGS`` with stdin closed to anything (the CLI must never prompt)."""
    return subprocess.run(
        [sys.executable, "-m", "clsdf.cli", *args],
        cwd=cwd,
        env=_env(**env),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("scene") / "small.toml"
    p.write_text(SCENE)
    return p


@pytest.fixture(scope="module")
def api_frame(scene_file, device):
    """What the API renders for the same scene, settings and size, on the device the CLI picks."""
    cache = {}

    def get(preset=None, overrides=()):
        key = (preset, tuple(overrides))
        if key not in cache:
            sc = Scene.load(scene_file)
            s = Settings.build(preset=preset, scene_settings=sc.settings, overrides=overrides)
            cache[key] = Renderer(sc, device=device, settings=s, width=W, height=H).render()
        return cache[key]

    return get


def _only(d: Path) -> list[str]:
    return sorted(os.listdir(d))


# ---- renders -----------------------------------------------------------------------------------------------


def test_render_exr_with_aovs_profile_preset_and_set(tmp_path, scene_file, api_frame):
    r = clsdf(
        "render",
        str(scene_file),
        "-o",
        "out.exr",
        "--width",
        str(W),
        "--height",
        str(H),
        "--aov",
        "depth",
        "--aov",
        "normal",
        "--aov",
        "id",
        "--aov",
        "steps",
        "--preset",
        "fast",
        "--set",
        "trace.max_steps=64",
        "--profile",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    assert _only(tmp_path) == ["out.exr"]
    out = r.stdout.splitlines()
    assert out[0].startswith("device: ") and "packet" in out[0]
    stages = {ln.split()[0]: float(ln.split()[1]) for ln in out[1:-1]}
    assert {"trace", "shade", "total"} <= set(stages) and all(ln.split()[2] == "ms" for ln in out[1:-1])
    assert all(v >= 0 for v in stages.values())
    # each figure is printed to 0.001 ms: the printed parts and the printed total each round by up to 0.0005
    parts = [v for k, v in stages.items() if k != "total"]
    assert stages["total"] == pytest.approx(sum(parts), abs=0.0005 * (len(parts) + 1) + 1e-9)
    assert out[-1] == f"wrote out.exr ({W}x{H})"

    data, names = read_image(tmp_path / "out.exr")
    assert data.shape[:2] == (H, W)
    want = {"R", "G", "B", "A", "depth", "normal.X", "normal.Y", "normal.Z", "id", "steps"}
    assert set(names) == want and len(names) == len(want)
    ch = {n: data[..., i] for i, n in enumerate(names)}
    f = api_frame("fast", ["trace.max_steps=64"])
    # The same kernels on the same device: the file holds exactly the API's frame.
    assert np.array_equal(np.stack([ch[c] for c in "RGBA"], -1), f.color)
    assert np.array_equal(ch["depth"], f.aovs["depth"])
    assert np.array_equal(np.stack([ch[f"normal.{c}"] for c in "XYZ"], -1), f.aovs["normal"])
    assert np.array_equal(ch["id"], f.aovs["id"].astype(np.float32))
    assert np.array_equal(ch["steps"], f.aovs["steps"].astype(np.float32))
    # Consistency among the channels: hits have an object ID, a depth and unit normals; misses none.
    hit = ch["depth"] >= 0
    assert hit.any() and (~hit).any()
    assert set(np.unique(ch["id"][hit])) <= {0.0, 1.0, 2.0} and np.all(ch["id"][~hit] == 255)
    nrm = np.stack([ch[f"normal.{c}"] for c in "XYZ"], -1)
    assert np.allclose(np.linalg.norm(nrm[hit], axis=-1), 1.0, atol=1e-3)
    # --set beat the preset (fast: 96 steps): no ray took more than 64.
    assert ch["steps"].max() <= 64
    # The floor's normal points up (but where the difference stencil reaches the ball or the crate).
    floor = hit & (ch["id"] == 2)
    assert floor.any() and np.mean(nrm[floor][:, 1] > 0.99) > 0.9


@pytest.mark.parametrize("ext", [".png", ".jpg", ".tif"])
def test_render_8bit(tmp_path, scene_file, api_frame, ext):
    r = clsdf(
        "render", str(scene_file), "-o", f"out{ext}", "--width", str(W), "--height", str(H), cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"wrote out{ext} ({W}x{H})"
    assert _only(tmp_path) == [f"out{ext}"]
    data, names = read_image(tmp_path / f"out{ext}")
    assert names == ["R", "G", "B"] and data.shape == (H, W, 3)
    got = np.round(data * 255.0).astype(int)
    want = api_frame().rgb8().astype(int)
    if ext == ".jpg":
        assert np.abs(got - want).mean() < 6.0  # lossy
    else:
        assert np.array_equal(got, want)
    assert got.std() > 5  # a picture, not a flat fill


def test_info_text_and_json(tmp_path, scene_file):
    r = clsdf("info", str(scene_file), "--width", str(W), "--height", str(H), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    text = r.stdout
    for head in ("scene:", "device:", "objects:", "primitives:", "stages:", "options:", "buffers:"):
        assert head in text
    assert "objects:    3" in text and "plane, round_box, sphere" in text and "-DPW=" in text
    r = clsdf("info", str(scene_file), "--json", "--width", str(W), "--height", str(H), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["objects"] == 3
    assert info["primitives"] == ["plane", "round_box", "sphere"]
    st = info["stages"]
    assert "trace" in st and "shade" in st and st.index("trace") < st.index("shade")
    assert (
        info["build_options"] == sorted(info["build_options"]) and "-DHAS_ANALYTIC=1" in info["build_options"]
    )
    # Buffer sizes follow --width/--height: float32 depth and RGBA float32 colour per pixel.
    assert info["buffers"]["depth"] == 4 * W * H and info["buffers"]["color"] == 16 * W * H
    assert 0 < info["total_bytes"] <= sum(info["buffers"].values()) + 64
    assert _only(tmp_path) == []


def test_devices_marks_one(tmp_path):
    r = clsdf("devices", cwd=tmp_path, CLSDF_DEVICE=None, PYOPENCL_CTX=None)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    marked = [ln for ln in lines if ln.startswith("*")]
    assert len(marked) == 1 and len(lines) >= 1
    assert "Oclgrind" not in marked[0]  # never chosen automatically
    if any("Oclgrind" in ln for ln in lines):
        r = clsdf("devices", "--device", "oclgrind", cwd=tmp_path)
        marked = [ln for ln in r.stdout.splitlines() if ln.startswith("*")]
        assert len(marked) == 1 and "Oclgrind" in marked[0]


def test_devices_lists_a_device_whose_profile_cannot_be_decided(tmp_path):
    """A width no device takes (CLSDF_PACKET=3) leaves the listing whole: each device with the reason in place
    of its profile, in the table (-v) and the JSON; a render with it stays one error line (CASES)."""
    r = clsdf("devices", "--json", cwd=tmp_path, CLSDF_PACKET="3")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    devs = json.loads(r.stdout)["devices"]
    assert devs and all(d["profile"] is None and "CLSDF_PACKET" in d["profile_error"] for d in devs)
    r = clsdf("devices", "-v", cwd=tmp_path, CLSDF_PACKET="3")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert r.stdout.count("profile: none: CLSDF_PACKET") == len(devs)


# ---- bad input ---------------------------------------------------------------------------------------------

# name -> (argv after "clsdf", extra environment, substrings the one line must hold). "{out}" is the case's
# own empty output directory, "{scene}" the good scene file; every case must leave "{out}" empty.
CASES: dict[str, tuple[list[str], dict[str, str], list[str]]] = {
    "malformed_toml": (
        ["render", str(BAD / "malformed.toml"), "-o", "{out}/x.png"],
        {},
        ["malformed.toml:4:5:", "invalid TOML"],
    ),
    "unknown_key": (
        ["render", str(BAD / "unknown_key.toml"), "-o", "{out}/x.png"],
        {},
        [
            "unknown_key.toml:4:",
            "camera.fvo",
            "did you mean 'fov'",
            "expected one of: fov, position, resolution, target, up",
        ],
    ),
    "wrong_type": (
        ["render", str(BAD / "wrong_type.toml"), "-o", "{out}/x.png"],
        {},
        ["wrong_type.toml:7:", "lights[0].intensity", "got a string", "expected a number"],
    ),
    "negative_radius": (
        ["render", str(BAD / "negative_radius.toml"), "-o", "{out}/x.png"],
        {},
        ["negative_radius.toml:11:", "objects[0].shape.sphere.radius", "expected a number > 0"],
    ),
    "zero_fov": (
        ["render", str(BAD / "zero_fov.toml"), "-o", "{out}/x.png"],
        {},
        ["zero_fov.toml:4:", "camera.fov", "expected a number in (0, 180)"],
    ),
    "nan_position": (
        ["render", str(BAD / "nan_position.toml"), "-o", "{out}/x.png"],
        {},
        ["nan_position.toml:15:", "objects[1].position[1]", "expected a finite number"],
    ),
    "camera_along_up": (
        ["render", str(BAD / "camera_along_up.toml"), "-o", "{out}/x.png"],
        {},
        ["camera_along_up.toml:4:", "camera.up", "parallel", "expected an up vector"],
    ),
    "unknown_shape": (
        ["render", str(BAD / "unknown_shape.toml"), "-o", "{out}/x.png"],
        {},
        ["unknown_shape.toml:14:", "sphre", "did you mean 'sphere'", "box, capsule, cone"],
    ),
    "missing_material": (
        ["render", str(BAD / "missing_material.toml"), "-o", "{out}/x.png"],
        {},
        ["missing_material.toml:13:", "did you mean 'marble'", "expected one of: marble, stone"],
    ),
    "missing_mesh": (
        ["render", str(BAD / "missing_mesh.toml"), "-o", "{out}/x.png"],
        {},
        ["missing_mesh.toml:10:", "objects[0].mesh", "mesh file not found"],
    ),
    "not_utf8": (
        ["render", str(BAD / "not_utf8.toml"), "-o", "{out}/x.png"],
        {},
        ["not_utf8.toml:2:33:", "not valid UTF-8"],
    ),
    "missing_scene": (
        ["render", "{out}/../no_such_scene.toml", "-o", "{out}/x.png"],
        {},
        ["no_such_scene.toml", "scene file not found"],
    ),
    "missing_scene_info": (["info", "{out}/../no_such_scene.toml"], {}, ["no_such_scene.toml", "not found"]),
    "missing_output_dir": (
        ["render", "{scene}", "-o", "{out}/nodir/x.png"],
        {},
        ["nodir/x.png", "directory", "does not exist"],
    ),
    "unknown_extension": (
        ["render", "{scene}", "-o", "{out}/x.bmp"],
        {},
        ["x.bmp", "unknown image extension '.bmp'", "expected one of: .exr, .jpeg, .jpg, .png"],
    ),
    "no_extension": (["render", "{scene}", "-o", "{out}/x"], {}, ["unknown image extension", ".exr"]),
    "unknown_set_key": (
        ["render", "{scene}", "-o", "{out}/x.png", "--set", "trace.max_step=9"],
        {},
        ["--set", "unknown setting 'trace.max_step'", "did you mean 'trace.max_steps'", "expected one of:"],
    ),
    "bad_set_value": (
        ["render", "{scene}", "-o", "{out}/x.png", "--set", "trace.max_steps=lots"],
        {},
        ["--set", "trace.max_steps", "'lots'", "not an integer"],
    ),
    "set_out_of_range": (
        ["render", "{scene}", "-o", "{out}/x.png", "--set", "trace.relax=7"],
        {},
        ["--set", "trace.relax", "out of range", "1.0 to 1.95"],
    ),
    "set_without_equals": (
        ["render", "{scene}", "-o", "{out}/x.png", "--set", "trace.max_steps"],
        {},
        ["--set", "expected key=value"],
    ),
    "unknown_preset": (
        ["render", "{scene}", "-o", "{out}/x.png", "--preset", "turbo"],
        {},
        ["--preset", "'turbo'", "expected one of: balanced, fast, reference"],
    ),
    "aov_with_png": (
        ["render", "{scene}", "-o", "{out}/x.png", "--aov", "depth"],
        {},
        ["x.png", "need an .exr output"],
    ),
    "unknown_aov": (
        ["render", "{scene}", "-o", "{out}/x.exr", "--aov", "albedo"],
        {},
        ["--aov albedo", "unknown AOV", "expected one of: depth, normal, id, steps"],
    ),
    "compare_reference_aov_with_png": (
        ["render", "{scene}", "-o", "{out}/x.png", "--compare-reference", "--aov", "depth"],
        {},
        ["x.png", "need an .exr output"],
    ),
    "zero_width": (
        ["render", "{scene}", "-o", "{out}/x.png", "--width", "0", "--height", "18"],
        {},
        ["image size 0x18", "expected 1 to 16384"],
    ),
    "device_nothing": (
        ["render", "{scene}", "-o", "{out}/x.png", "--device", "nosuchdevice"],
        {},
        ["--device", "'nosuchdevice' matches nothing", "available:"],
    ),
    "device_index": (
        ["render", "{scene}", "-o", "{out}/x.png", "--device", "9:9"],
        {},
        ["--device", "'9:9' does not exist", "available:"],
    ),
    "env_device_nothing": (
        ["render", "{scene}", "-o", "{out}/x.png"],
        {"CLSDF_DEVICE": "nosuchdevice"},
        ["CLSDF_DEVICE", "'nosuchdevice' matches nothing", "available:"],
    ),
    "env_pyopencl_ctx": (
        ["render", "{scene}", "-o", "{out}/x.png"],
        {"PYOPENCL_CTX": "9:9"},
        ["PYOPENCL_CTX", "does not exist", "available:"],
    ),
    "info_device_nothing": (["info", "{scene}", "--device", "nosuchdevice"], {}, ["--device", "available:"]),
    "naive_factor_aov": (
        ["render", "{scene}", "--set", "accel.level=naive", "--aov", "shadow", "-o", "{out}/x.exr"],
        {},
        ["AOV 'shadow'", "accel.level naive", "color, depth, normal, id, steps"],
    ),
    "no_command": ([], {}, ["clsdf", "required"]),
    "unknown_option": (["render", "{scene}", "--colour", "red"], {}, ["unrecognized arguments: --colour"]),
    "bad_width_type": (
        ["render", "{scene}", "--width", "wide"],
        {},
        ["--width", "invalid int value: 'wide'"],
    ),
}
UNWRITABLE = "unwritable_output_dir"

_DRIVER = textwrap.dedent("""\
    import contextlib, io, json, os, sys, traceback
    from clsdf.cli import main
    results = []
    for argv, env in json.load(sys.stdin):
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)
        err, out = io.StringIO(), io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
                rc = main(argv)
        except BaseException:
            rc, err = "raised", io.StringIO(traceback.format_exc())
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        results.append((rc, err.getvalue(), out.getvalue()))
    print(json.dumps(results))
""")


def _unwritable_dir(base: Path) -> Path | None:
    d = base / "readonly"
    d.mkdir()
    d.chmod(0o555)
    if not os.access(d, os.W_OK):
        return d
    return Path("/proc/self") if not os.access("/proc/self", os.W_OK) else None  # root ignores modes


def _check_one_line(rc, err: str, out: str, needles: list[str], what: str) -> None:
    assert rc == 2, f"{what}: exit {rc}\n{err}"
    assert "Traceback" not in err, f"{what}: {err}"
    lines = err.splitlines()
    assert len(lines) == 1 and err.endswith("\n"), f"{what}: {err!r}"
    assert lines[0].startswith("clsdf: error: "), f"{what}: {lines[0]}"
    for n in needles:
        assert n in lines[0], f"{what}: {n!r} not in {lines[0]!r}"
    assert out == "", f"{what}: stdout {out!r}"


@pytest.fixture(scope="module")
def error_runs(tmp_path_factory, scene_file):
    """All error cases in one driver process; each in its own empty output directory."""
    base = tmp_path_factory.mktemp("errors")
    names, payload, dirs = [], [], {}
    for name, (argv, env, _n) in CASES.items():
        out = base / name
        out.mkdir()
        dirs[name] = out
        names.append(name)
        payload.append(([a.format(out=out, scene=scene_file) for a in argv], env))
    ro = _unwritable_dir(base)
    if ro is not None:
        names.append(UNWRITABLE)
        dirs[UNWRITABLE] = ro
        payload.append((["render", str(scene_file), "-o", str(ro / "x.png")], {}))
    env = _env(CLSDF_DEVICE=None, PYOPENCL_CTX=None)
    r = subprocess.run(
        [sys.executable, "-c", _DRIVER],
        input=json.dumps(payload),
        cwd=base,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    results = dict(zip(names, json.loads(r.stdout.splitlines()[-1]), strict=True))
    before = {n: _only(d) for n, d in dirs.items() if n == UNWRITABLE}
    yield results, dirs, before
    if ro is not None and ro.parent == base:
        ro.chmod(0o755)


@pytest.mark.parametrize("name", list(CASES))
def test_error_case(error_runs, name):
    results, dirs, _ = error_runs
    rc, err, out = results[name]
    _check_one_line(rc, err, out, CASES[name][2], name)
    assert _only(dirs[name]) == [], f"{name}: left {_only(dirs[name])}"


def test_error_unwritable_output_dir(error_runs):
    results, dirs, before = error_runs
    if UNWRITABLE not in results:
        pytest.skip("no unwritable directory here")
    rc, err, out = results[UNWRITABLE]
    _check_one_line(rc, err, out, ["x.png", "is not writable"], UNWRITABLE)
    assert not (dirs[UNWRITABLE] / "x.png").exists() and _only(dirs[UNWRITABLE]) == before[UNWRITABLE]


@pytest.mark.parametrize(
    ("argv", "env", "needles"),
    [
        ([str(BAD / "malformed.toml")], {}, ["malformed.toml:4:5:", "invalid TOML"]),
        (["{scene}"], {"CLSDF_DEVICE": "nosuchdevice"}, ["CLSDF_DEVICE", "matches nothing", "available:"]),
        (["{scene}", "--device", "nosuchdevice"], {"CLSDF_DEVICE": "pocl"}, ["--device", "'nosuchdevice'"]),
    ],
    ids=["malformed", "env-device", "flag-beats-env"],
)
def test_errors_as_real_processes(tmp_path, scene_file, argv, env, needles):
    """The process itself: exit status, stderr, no traceback, nothing written."""
    r = clsdf("render", *[a.format(scene=scene_file) for a in argv], "-o", "x.png", cwd=tmp_path, **env)
    _check_one_line(r.returncode, r.stderr, r.stdout, needles, " ".join(argv))
    assert _only(tmp_path) == []
