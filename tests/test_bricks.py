"""Sparse brick fields (clsdf/bricks.py, field.h's brick sampler): quantized nodes against the dense bake of
the same grid, the device sampler (PW 1 and packets) against its float64 twin, and both against exact float64
distances (Ericson closest points, exact winding numbers): within the quantization step in the band, never
above the truth on the coarse level."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from clsdf.bake import bake
from clsdf.bricks import BRICK_CELLS, CODE_ZERO, bake_bricks, decode, quantize, sample
from hostsched.atlas import Atlas
from tests.test_bake import ref_unsigned, ref_winding
from tests.test_field import _sample, trilinear_twin

ASSETS = Path(__file__).resolve().parents[1] / "scenes" / "assets"


@pytest.fixture(scope="module")
def teapot():
    return trimesh.load(str(ASSETS / "teapot.ply"), process=False)


@pytest.fixture(scope="module")
def baked(teapot, device):
    """The teapot at 48 nodes: bricks, and the dense float field of the same grid."""
    bf = bake_bricks(teapot, resolution=48, device=device)
    dense = bake(teapot, resolution=48, precision="float", device=device)
    return bf, dense


def test_quantize_toward_zero():
    band = 0.25
    d = np.linspace(-0.4, 0.4, 10001)
    v = decode(quantize(d, band), band).astype(np.float64)
    assert (np.abs(v) <= np.abs(d)).all() and (np.sign(v) * np.sign(d) >= 0).all()
    inside = np.abs(d) <= band
    assert np.abs(v - d)[inside].max() < band / CODE_ZERO
    assert np.abs(v[~inside]).max() <= band


def test_nodes_against_dense(baked):
    """Every stored node is the dense bake's node (another kernel, the same grid) quantized toward zero."""
    bf, dense = baked
    assert bf.dims == dense.dims and np.allclose(bf.origin, dense.origin) and bf.cell == dense.cell
    nx, ny, nz = bf.dims
    kz, ky, kx = np.nonzero(bf.index >= 0)
    n = np.arange(BRICK_CELLS + 1)
    lz, ly, lx = np.meshgrid(n, n, n, indexing="ij")
    gx, gy, gz = (BRICK_CELLS * b[:, None, None, None] + loc for b, loc in ((kx, lx), (ky, ly), (kz, lz)))
    inside = (gx < nx) & (gy < ny) & (gz < nz)
    v = decode(bf.codes[bf.index[kz, ky, kx]], bf.band)[inside].astype(np.float64)
    d = dense.values[gz[inside], gy[inside], gx[inside]].astype(np.float64)
    # two kernels' float32 node coordinates: distances agree to a few ulps of the mesh's extent
    ulps = 8 * 2.0**-24 * float(np.ptp(np.asarray(dense.bounds), axis=0).max())
    assert np.abs(v - np.clip(d, -bf.band, bf.band)).max() <= bf.step + ulps
    assert (np.abs(v) <= np.abs(d) + ulps).all()
    # the band is covered: every dense node within the band lies in a stored brick
    per_axis = [
        np.minimum(np.arange(s) // BRICK_CELLS, m - 1)
        for s, m in zip((nz, ny, nx), bf.index.shape, strict=True)
    ]
    zz, yy, xx = np.meshgrid(*per_axis, indexing="ij")
    near = np.abs(dense.values) <= bf.band
    assert (bf.index[zz, yy, xx][near] >= 0).all()
    occupancy = bf.n_bricks / bf.index.size
    assert 0 < occupancy < 1


def _points(bf, n, seed):
    rng = np.random.default_rng(seed)
    lo, hi = bf.bounds
    return lo + (hi - lo) * rng.random((n, 3))


@pytest.mark.parametrize("form", ["packet", "scalar"])
@pytest.mark.parametrize("precision", ["half", "float"])
def test_device_sampler_against_twin_and_exact(request, baked, teapot, form, precision):
    """field.h's brick sampler equals the float64 twin; against exact distances it is within the step (plus
    the dense field's own interpolation error) in the band, and never above the truth on the coarse level."""
    dev = request.getfixturevalue("device" if form == "packet" else "scalar_device")
    bf, dense = baked
    atlas = Atlas(precision)
    atlas.add(dense.grid())  # a dense field first: the brick sections follow its elements
    fi = atlas.add(bf.grid())
    surf, tri_i = trimesh.sample.sample_surface(teapot, 2000, seed=2)
    off = np.random.default_rng(3).uniform(-0.25, 0.25, (2000, 1)) * bf.cell
    pts = np.concatenate([_points(bf, 3000, 1), surf + off * teapot.face_normals[tri_i]])
    got = _sample(dev, atlas, fi, pts.astype(np.float32)).astype(np.float64)
    twin = sample(bf, pts)
    assert np.abs(got - twin).max() <= 1e-5 * max(1.0, float(np.abs(twin).max()))
    v, f = np.asarray(teapot.vertices, np.float64), np.asarray(teapot.faces)
    exact = ref_unsigned(v, f, pts) * np.where(ref_winding(v, f, pts) > 0.5, -1.0, 1.0)
    dense_s = trilinear_twin(dense.values, dense.origin, dense.cell, pts)
    lo = bf.bounds[0]
    b = np.clip(((pts - lo) / bf.cell // BRICK_CELLS).astype(int), 0, np.array(bf.brick_dims) - 1)
    stored = bf.index[b[:, 2], b[:, 1], b[:, 0]] >= 0
    interp = np.sqrt(3) / 2 * bf.cell
    tol = 1e-5
    # within the quantization step of the dense field where its corners (sqrt(3) cell away at most) are
    # within the band
    band_pts = stored & (np.abs(exact) <= bf.band - 2 * interp)
    assert band_pts.sum() > 1000
    assert np.abs(got - dense_s)[band_pts].max() <= bf.step + tol
    # a positive value is never above the truth by more than the dense field's error plus one step; a negative
    # one never below it (inside, magnitudes are lower bounds too: the SSS march steps by them)
    pos, neg = got > 0, got < 0
    assert (got <= np.maximum(dense_s + bf.step, exact) + tol)[pos].all()
    assert (got <= exact + interp + bf.step + tol)[pos].all()
    assert (got >= np.minimum(dense_s - bf.step, exact) - tol)[neg].all()
    # the coarse level (empty bricks) is a bound: never above the truth, never larger in magnitude
    coarse = ~stored
    assert coarse.sum() > 100
    assert (np.abs(got[coarse]) <= np.abs(exact[coarse]) + tol).all()
    assert (np.sign(got[coarse]) * np.sign(exact[coarse]) >= 0).all()
    assert (got[coarse & (exact > 0)] <= exact[coarse & (exact > 0)] + tol).all()


def test_outside_the_box_is_a_lower_bound(baked, teapot, device):
    """field.h's outside term on a brick field: never above the exact distance."""
    bf, _ = baked
    atlas = Atlas("half")
    fi = atlas.add(bf.grid())
    lo, hi = bf.bounds
    rng = np.random.default_rng(5)
    c, ext = (lo + hi) / 2, (hi - lo)
    pts = c + ext * (rng.random((3000, 3)) * 3 - 1.5)
    got = _sample(device, atlas, fi, pts.astype(np.float32)).astype(np.float64)
    v, f = np.asarray(teapot.vertices, np.float64), np.asarray(teapot.faces)
    exact = ref_unsigned(v, f, pts) * np.where(ref_winding(v, f, pts) > 0.5, -1.0, 1.0)
    out = np.any((pts < lo) | (pts > hi), axis=1)
    assert out.sum() > 1000
    assert (got[out] <= exact[out] + bf.step + 1e-5).all()


def _mesh_scene(storage: str):
    from tests.util import scene

    objs = [{"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": -1.0}}}]
    for name, x, rot in (("teapot.ply", -1.1, (-90.0, 25.0, 0.0)), ("knot.ply", 1.1, (20.0, 30.0, 0.0))):
        mesh = trimesh.load(str(ASSETS / name), process=False)
        scale = 1.8 / float(mesh.extents.max())
        objs.append(
            {
                "mesh": str(ASSETS / name),
                "field": {"resolution": 48, "storage": storage},
                "position": [x, 0.0, 0.0],
                "rotation": list(rot),
                "scale": scale,
                "material": "skin",
            }
        )
    mats = {
        "m": {"color": [0.8, 0.8, 0.8]},
        "skin": {"color": [0.9, 0.6, 0.5], "sss": {"color": [1, 0.3, 0.2], "density": 2.0}},
    }
    return scene(
        objs,
        camera={"resolution": [64, 36], "position": [0.0, 0.8, 5.0]},
        lights=[{"position": [2.0, 4.0, 3.0]}],
        materials=mats,
    )


@pytest.mark.parametrize(
    "level", ["naive", "deferred", "culled", "undersampled", "world", "tight", "perbox", "hybrid"]
)
def test_render_bricks_against_dense(device, level):
    """Every accel level on bricks against dense (the same grid): depth of mesh hits within a quarter cell for
    99 % (measured 0.04-0.07 cell), IDs equal at 99 % of pixels (measured 99.96-100 %), colours (shadows, AO
    and SSS read the same field) within 0.01 on average (measured 0.002). A small hit epsilon, as in
    test_mesh_render, isolates the fields' difference from where in the hit band a march stops."""
    from clsdf.render import Renderer
    from clsdf.settings import Settings

    s = Settings.build(overrides={"accel.level": level, "trace.hit_epsilon": 0.05})
    out = {}
    for storage in ("dense", "bricks"):
        r = Renderer(_mesh_scene(storage), device=device, settings=s)
        fr = r.render(("color", "depth", "id"))
        out[storage] = dict(fr.aovs, color=fr.color)
        assert {r.fields[i].storage for i in r.fields} == {storage}
        cell = max(r.fields[i].cell * r.scene.objects[i].scale for i in r.fields)
    d, b = out["dense"], out["bricks"]
    mesh_px = (d["id"] >= 1) & (d["depth"] >= 0)
    assert mesh_px.sum() > 150
    both = mesh_px & (b["depth"] >= 0)
    assert both.sum() >= 0.99 * mesh_px.sum()
    err = np.abs(d["depth"][both] - b["depth"][both])
    assert np.quantile(err, 0.99) <= 0.25 * cell, (np.quantile(err, 0.99), cell)
    assert (d["id"] == b["id"]).mean() >= 0.99
    assert np.abs(d["color"] - b["color"]).mean() <= 0.01


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet", [1, 16])
def test_brick_frame_oclgrind_clean(capfd, packet):
    """A frame of a brick scene (both meshes' empty and stored bricks, the box's outside) under Oclgrind:
    no invalid access through the atlas's byte and int2 views, no data race."""
    from clsdf.render import Renderer
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    dev = oclgrind_device(packet)
    r = Renderer(_mesh_scene("bricks"), device=dev, width=6, height=4)
    f = r.render()
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert np.all(np.isfinite(f.color)) and (f.aovs["id"] >= 1).any()


def _same_bricks(a, b) -> bool:
    return (
        np.array_equal(a.index, b.index)
        and np.array_equal(a.centre, b.centre)
        and np.array_equal(a.codes, b.codes)
        and a.band == b.band
        and a.dims == b.dims
    )


def test_cache_versions_and_corruption(tmp_path, monkeypatch, device):
    """Brick fields in the cache: their own entry beside the dense one; a foreign format and a corrupt file
    each give one warning line and a rebake; a format-1 (dense, before bricks) file still reads."""
    from clsdf import fieldcache

    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))
    mesh = str(ASSETS / "knot.ply")
    rep: dict = {}
    b1 = fieldcache.get_field(mesh, resolution=24, storage="bricks", device=device, report=rep)
    assert rep["baked"] and b1.storage == "bricks"
    d1 = fieldcache.get_field(mesh, resolution=24, device=device)
    assert d1.storage == "dense" and len(list((tmp_path / "cache").glob("*.npz"))) == 2
    b2 = fieldcache.get_field(mesh, resolution=24, storage="bricks", device=device, report=rep)
    assert not rep["baked"] and _same_bricks(b1, b2)
    entry = rep["entry"]

    # a foreign (say, newer) format: refused with one line, rebaked, replaced
    monkeypatch.setattr(fieldcache, "FORMAT", "clsdf-field-99")
    fieldcache.save_field(entry, b1)
    monkeypatch.undo()
    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))
    with pytest.raises(fieldcache.FieldFileError, match="clsdf-field-99"):
        fieldcache.load_field(entry)
    with pytest.warns(fieldcache.CacheWarning) as w:
        b3 = fieldcache.get_field(mesh, resolution=24, storage="bricks", device=device, report=rep)
    assert rep["baked"] and _same_bricks(b1, b3) and len(w) == 1 and "\n" not in str(w[0].message)
    fieldcache.load_field(entry)

    # a corrupt byte in the codes, then a truncated file: each one line and a rebake
    for damage in ("flip", "truncate"):
        data = bytearray(Path(entry).read_bytes())
        if damage == "flip":
            data[len(data) // 2] ^= 0xFF
        else:
            data = data[: len(data) // 3]
        Path(entry).write_bytes(bytes(data))
        with pytest.warns(fieldcache.CacheWarning) as w:
            b4 = fieldcache.get_field(mesh, resolution=24, storage="bricks", device=device)
        assert _same_bricks(b1, b4) and len(w) == 1 and "\n" not in str(w[0].message), [
            str(x.message) for x in w
        ]

    # format 1 (dense only, before bricks) still reads
    old = tmp_path / "old.npz"
    monkeypatch.setattr(fieldcache, "FORMAT", "clsdf-field-1")
    fieldcache.save_field(old, d1)
    monkeypatch.undo()
    assert np.array_equal(fieldcache.load_field(old).values, d1.values)
    with pytest.raises(Exception, match="storage 'sparse' is unknown"):
        fieldcache.get_field(mesh, resolution=24, storage="sparse", device=device)


def _cli(argv):
    import argparse

    from clsdf.bake_cmd import register

    parser = argparse.ArgumentParser(prog="clsdf")
    register(parser.add_subparsers(dest="cmd", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_bake_bricks_and_field_info(tmp_path, monkeypatch, capsys, device):
    """clsdf bake --storage bricks -o, and clsdf field-info on the file, on a mesh and on a scene."""
    from clsdf import fieldcache

    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))
    mesh = str(ASSETS / "knot.ply")
    out = tmp_path / "knot.npz"
    assert (
        _cli(["bake", mesh, "-o", str(out), "--resolution", "40", "--storage", "bricks", "--band", "3"]) == 0
    )
    f = fieldcache.load_field(out)
    bx, by, bz = f.brick_dims
    assert f.storage == "bricks" and f.band == pytest.approx(3 * f.cell)
    first = capsys.readouterr().out.strip().splitlines()
    assert len(first) == 1 and f"bricks {f.n_bricks} of {bx * by * bz}" in first[0]
    assert _cli(["field-info", str(out)]) == 0
    info = capsys.readouterr().out
    assert f"{f.n_bricks} of {bx * by * bz} used" in info and "band       +-" in info
    assert f"bricks {f.codes.size / 2**20:.3f} MiB" in info and "coarse: a bound" in info
    # a mesh: its cached field with these settings; a scene: each mesh object's
    assert _cli(["field-info", mesh, "--resolution", "40", "--storage", "bricks", "--band", "3"]) == 0
    assert f"{f.n_bricks} of {bx * by * bz} used" in capsys.readouterr().out
    scene = tmp_path / "s.toml"
    scene.write_text(
        "[camera]\nposition = [0, 1, 5]\ntarget = [0, 0, 0]\n[materials.m]\ncolor = [0.8, 0.8, 0.8]\n"
        f'[[objects]]\nmaterial = "m"\nmesh = "{mesh}"\nfield = {{ resolution = 24, storage = "bricks" }}\n'
        f'[[objects]]\nmaterial = "m"\nmesh = "{mesh}"\nfield = {{ resolution = 24 }}\n'
    )
    assert _cli(["field-info", str(scene)]) == 0
    text = capsys.readouterr().out
    assert text.count("field      objects[") == 2 and text.count("storage    bricks") == 1


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["field-info", "{tmp}/none.npz"], "no such field file, mesh or scene"),
        (["field-info", "{tmp}/x.txt"], "not a field file, mesh or scene"),
        (["field-info", "{tmp}/bad.npz"], "not a clsdf field"),
        (
            ["bake", "{mesh}", "-o", "{tmp}/o.npz", "--band", "2"],
            "--band 2: applies to --storage bricks only",
        ),
        (
            ["bake", "{mesh}", "-o", "{tmp}/o.npz", "--storage", "bricks", "--band", "9"],
            "expected a number in",
        ),
        (["bake", "{mesh}", "-o", "{tmp}/o.npz", "--storage", "brick"], "invalid choice: 'brick'"),
    ],
)
def test_cli_bad_input_one_line(tmp_path, monkeypatch, capsys, argv, needle):
    """Bad input: exit 2, one line on stderr naming the problem, no traceback, nothing written."""
    from clsdf.cli import main

    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))
    (tmp_path / "x.txt").write_text("x")
    np.savez(tmp_path / "bad.npz", a=np.zeros(3))  # noqa: TID251
    try:
        rc = main([a.format(tmp=tmp_path, mesh=ASSETS / "knot.ply") for a in argv])
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("warning:", "usage:", "  "))]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err
    assert not (tmp_path / "o.npz").exists()


def test_instances_and_mixed_storages(device):
    """Three instances of one brick field store it once; a dense field of the same mesh beside it is its own
    field, and the two render the same object within a quarter cell."""
    from clsdf.render import Renderer
    from tests.util import scene

    path = str(ASSETS / "knot.ply")
    objs = [
        {
            "mesh": path,
            "field": {"resolution": 24, "storage": "bricks"},
            "position": [x, 0.0, 0.0],
            "scale": 0.8,
        }
        for x in (-1.2, 0.0, 1.2)
    ]
    objs.append({"mesh": path, "field": {"resolution": 24}, "position": [0.0, 1.2, 0.0], "scale": 0.8})
    sc = scene(objs, camera={"resolution": [48, 32], "position": [0.0, 0.6, 5.0]})
    r = Renderer(sc, device=device)
    assert len(r.atlas) == 2  # the brick field once for three objects, and the dense one
    f = r.render(("depth", "id"))
    assert set(np.unique(f.aovs["id"][f.aovs["depth"] >= 0])) == {0, 1, 2, 3}
    assert r.atlas.nbytes == r.fields[0].nbytes + 2 * int(np.prod(r.fields[3].dims))


def test_brick_depth_against_ray_mesh(device):
    """A mesh on bricks against exact ray-mesh intersection (trimesh): within one field cell for 99 % of the
    pixels that both hit, as test_mesh_render asks of dense fields."""
    from clsdf.render import Renderer
    from clsdf.settings import Settings
    from clsdf.transform import rotation_matrix
    from tests.test_mesh_render import _exact_depth
    from tests.util import scene

    mesh = trimesh.load(str(ASSETS / "teapot.ply"), process=False)
    rotation = (-90.0, 25.0, 0.0)
    scale = 2.0 / float(mesh.extents.max())
    position = -(rotation_matrix(rotation) @ mesh.bounds.mean(0)) * scale
    obj = {
        "mesh": str(ASSETS / "teapot.ply"),
        "field": {"resolution": 48, "storage": "bricks"},
        "position": list(position),
        "rotation": list(rotation),
        "scale": scale,
    }
    sc = scene([obj], camera={"resolution": [48, 36], "position": [0.0, 0.5, 4.0], "fov": 40.0})
    r = Renderer(sc, device=device, settings=Settings.build(overrides={"trace.hit_epsilon": 0.05}))
    assert r.fields[0].storage == "bricks"
    depth = r.render(("depth",)).aovs["depth"]
    truth = _exact_depth(r.camera(), mesh, rotation, position, scale)
    both = (depth >= 0) & np.isfinite(truth)
    assert both.sum() > 100
    cell = r.fields[0].cell * scale
    assert np.quantile(np.abs(depth[both] - truth[both]), 0.99) <= cell
    assert ((depth >= 0) != np.isfinite(truth)).sum() <= 0.1 * both.sum()


_UNINIT = """
import sys
sys.path.insert(0, {repo!r})
from clsdf.render import Renderer
from clsdf.settings import Settings
from hostsched.device import shared_device
from tests.test_bricks import _mesh_scene
dev = shared_device("oclgrind", packet={packet})
r = Renderer(_mesh_scene("bricks"), device=dev, width=6, height=4,
             settings=Settings.build(overrides={{"accel.level": "deferred"}}))
r.render(("depth", "normal", "id", "steps"))
dev.queue.finish()
print("done")
"""


@pytest.mark.oclgrind
@pytest.mark.parametrize("packet", [1, 16])
def test_brick_trace_no_uninitialized_reads(packet, tmp_path):
    """The trace on bricks with Oclgrind's uninitialized-value checks (a subprocess, as test_oclgrind's):
    an empty lane's corner codes are set, never read unset."""
    import os
    import subprocess
    import sys

    from tests.conftest import REPO, assert_oclgrind_clean, oclgrind_device

    oclgrind_device(packet)
    env = dict(os.environ, OCLGRIND_UNINITIALIZED="1", OCLGRIND_DATA_RACES="1")
    code = _UNINIT.format(repo=str(REPO), packet=packet)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "done" in res.stdout
    assert_oclgrind_clean(res.stderr)


@pytest.mark.oclgrind
def test_brick_bake_oclgrind_clean(capfd):
    """The brick bake's point kernel (the capped search included) under Oclgrind, on a small sphere: clean,
    and the field within a cell of the sphere's distance at its stored nodes."""
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    dev = oclgrind_device(1)
    sphere = trimesh.creation.icosphere(subdivisions=1)
    bf = bake_bricks(sphere, resolution=20, device=dev)
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    kz, ky, kx = np.nonzero(bf.index >= 0)
    assert len(kz) > 0
    n = np.arange(BRICK_CELLS + 1)
    lz, ly, lx = np.meshgrid(n, n, n, indexing="ij")
    g = np.stack(
        [BRICK_CELLS * b[:, None, None, None] + loc for b, loc in ((kx, lx), (ky, ly), (kz, lz))], -1
    )
    p = bf.origin + bf.cell * g.reshape(-1, 3)
    v = decode(bf.codes[bf.index[kz, ky, kx]], bf.band).reshape(-1)
    exact = np.clip(np.linalg.norm(p, axis=1) - 1.0, -bf.band, bf.band)
    assert np.abs(v - exact).max() <= bf.cell  # the icosphere lies within 0.1 of the unit sphere


def test_info_names_brick_fields(tmp_path, monkeypatch, capsys):
    """``clsdf info`` on a scene with a brick field and a dense one of the same mesh: each row says which."""
    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))
    mesh = str(ASSETS / "knot.ply")
    scene = tmp_path / "s.toml"
    scene.write_text(
        "[camera]\nposition = [0, 1, 5]\ntarget = [0, 0, 0]\n[materials.m]\ncolor = [0.8, 0.8, 0.8]\n"
        f'[[objects]]\nname = "b"\nmaterial = "m"\nmesh = "{mesh}"\nfield = {{ resolution = 24, storage = "bricks" }}\n'
        f'[[objects]]\nname = "d"\nmaterial = "m"\nmesh = "{mesh}"\nfield = {{ resolution = 24 }}\n'
    )
    from clsdf.cli import main

    assert main(["info", str(scene), "--width", "32", "--height", "18"]) == 0
    rows = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines() if "cell" in ln and "KiB" in ln}
    assert "bricks, 8-bit" in rows["b"] and "half" in rows["d"] and "bricks" not in rows["d"]


def test_band_bound_counts_the_bakes_bricks(baked):
    """perf.bricks' memory bound (what any band storage of a field could save) counts, from the dense values,
    the bricks that hold a node within the band plus half a cell's diagonal: the bricks the brick bake keeps
    (those, among the ones whose centre is near enough to be computed), so at 8 cells at least the bake's
    count and at most a few more (measured 68 against 66 here). Its one-byte ratio is dense half's 2 bytes
    over the band's share of nodes."""
    from perf.bricks import field_bound

    bf, dense = baked
    row = field_bound(dense.values, dense.cell, (4, 8))
    assert row["dims"] == list(bf.dims)
    b8 = row["bricks_8"]
    assert b8["cells"] == bf.index.size
    assert bf.n_bricks <= b8["stored"] <= 1.05 * bf.n_bricks + 1, (b8["stored"], bf.n_bricks)
    v = np.abs(dense.values) / dense.cell
    assert row["one_byte_ratio"] == pytest.approx(2.0 / np.mean(v <= 3.0))
    # 4-cell bricks store fewer cells but pay more border a cell: at 48 nodes they take more bytes
    assert row["bricks_4"]["stored"] * 4**3 < b8["stored"] * 8**3
    assert row["bricks_4"]["bytes"] > b8["bytes"]


@pytest.mark.parametrize("level", ["culled", "deferred", "perbox", "naive"])
def test_hit_band_wider_than_the_brick_band(device, level):
    """Where the hit band (hit_epsilon x footprint x t) is wider than the brick band, a value at the band's
    clamp is a lower bound, not a distance: the tracers step by it and never stop there (field.h field_dist_lb).
    They stopped there before, up to the band short of the surface: the room at 96x54 had 43 % of its mesh
    hits within a cell of exact ray-mesh depth against dense 77 %. Here (teapot, 192 nodes, 64x36 at the
    default hit epsilon, a hit band wider than the brick band), against exact ray-mesh intersection (trimesh):
    bricks as close as dense, or closer (the silhouettes that dense's wide band grazes, bricks march past)."""
    import math

    from clsdf.render import Renderer
    from clsdf.settings import Settings
    from tests.test_mesh_render import _exact_depth
    from tests.util import scene

    mesh = trimesh.load(str(ASSETS / "teapot.ply"), process=False)
    scale = 2.0 / float(mesh.extents.max())
    position = list(-mesh.bounds.mean(0) * scale)
    rotation = (0.0, 0.0, 0.0)
    out, cell, band, truth = {}, None, None, None
    for storage in ("dense", "bricks"):
        obj = {
            "mesh": str(ASSETS / "teapot.ply"),
            "field": {"resolution": 192, "storage": storage},
            "position": position,
            "rotation": list(rotation),
            "scale": scale,
        }
        sc = scene([obj], camera={"resolution": [64, 36], "position": [0.0, 0.6, 5.0], "fov": 40.0})
        r = Renderer(sc, device=device, settings=Settings.build(overrides={"accel.level": level}))
        out[storage] = r.render(("depth",)).aovs["depth"]
        cell = r.fields[0].cell * scale
        if storage == "bricks":
            band = r.fields[0].band * scale
            truth = _exact_depth(r.camera(), mesh, rotation, position, scale)
    # the case this is about: the hit band at the teapot (t about 4) is wider than the brick band
    hit_band = 0.5 * 2.0 * math.tan(math.radians(20.0)) / 36 * 4.0
    assert hit_band > band, (hit_band, band)
    hit = np.isfinite(truth)
    stats = {}
    for k, depth in out.items():
        both = (depth >= 0) & hit
        stats[k] = (float(np.mean(np.abs(depth - truth)[both] <= cell)), int(((depth >= 0) != hit).sum()))
    assert hit.sum() > 100
    assert stats["bricks"][0] >= stats["dense"][0] - 0.03, stats
    assert stats["bricks"][1] <= stats["dense"][1] + 1, stats


def test_hit_band_wider_than_the_box_margin(device):
    """A field's value outside its box (e + margin, or the clamped point's sample less slack and e) is a lower
    bound too (field.h field_dist_lb): where the hit band is wider than the bake's margin (3 cells), rays
    stopped on it and every small far object grew by its box. scenes/field.toml (a thousand knots at 32 nodes)
    at 160x90 had 61.5 % of its mesh hits within a cell of exact and 66 pixels hit where the float64
    reference missed or the reverse; now 66.9 % and 28. Here 24 teapots at 32 nodes, three pixels each,
    against exact ray-mesh intersection (measured: within a cell 82 % of the pixels both hit, median error 0.12
    cell, 121 pixels hit beside 77 true ones; on the box's margin before: 74 %, 0.34 cell, 149). The hit band
    itself widens every silhouette by half a pixel, so the pixels hit beside the truth stay many."""
    from clsdf.render import Renderer
    from clsdf.transform import rotation_matrix
    from tests.test_mesh_render import _exact_depth
    from tests.util import scene

    mesh = trimesh.load(str(ASSETS / "teapot.ply"), process=False)
    scale = 1.5 / float(mesh.extents.max())
    rotation = (-90.0, 25.0, 0.0)
    centre = -(rotation_matrix(rotation) @ mesh.bounds.mean(0)) * scale
    spots = [(4.0 * (i - 2.5), 3.0 * (j - 1.5), 0.0) for i in range(6) for j in range(4)]
    objs = [
        {
            "mesh": str(ASSETS / "teapot.ply"),
            "field": {"resolution": 32},
            "position": list(centre + np.array(s)),
            "rotation": list(rotation),
            "scale": scale,
        }
        for s in spots
    ]
    sc = scene(objs, camera={"resolution": [64, 36], "position": [0.0, 0.0, 22.0], "fov": 40.0})
    r = Renderer(sc, device=device)
    depth = r.render(("depth",)).aovs["depth"]
    cam = r.camera()
    truth = np.fmin.reduce(
        [_exact_depth(cam, mesh, rotation, list(centre + np.array(s)), scale) for s in spots]
    )
    cell = r.fields[0].cell * scale
    hit = np.isfinite(truth)
    assert hit.sum() > 60
    # the case this is about: half a pixel at the knots is wider than the field's box margin
    assert 0.5 * 2.0 * np.tan(np.radians(20.0)) / 36 * 22.0 > 3 * cell
    false_hits = int(((depth >= 0) & ~hit).sum())
    both = (depth >= 0) & hit
    err = np.abs(depth - truth)[both] / cell
    assert false_hits <= 1.75 * hit.sum(), (false_hits, int(hit.sum()))
    assert np.mean(err <= 1.0) >= 0.78 and np.median(err) <= 0.25, (np.mean(err <= 1.0), np.median(err))
