"""Bakes of many meshes, on Dask workers and here, into the field cache; the cache entry under concurrent
writers (two workers baking one mesh at once; processes racing renames while another reads)."""

from __future__ import annotations

import multiprocessing as mp
import shutil
from pathlib import Path

import numpy as np
import pytest

from clsdf.bake import Field
from clsdf.cli import main
from clsdf.fieldcache import FieldFileError, load_field, save_field

REPO = Path(__file__).resolve().parent.parent
TETRA = REPO / "tests" / "data" / "scenes" / "assets" / "tetra.obj"


def test_bake_folder_on_workers_into_cache(tmp_path, monkeypatch, capsys):
    """Two names for one mesh, baked at once by two workers, and a second mesh: the cache ends with one
    valid entry per content, equal to a bake in this process, and no temporary files."""
    pytest.importorskip("distributed", reason="the dist extra (dask[distributed]) is not installed")
    import trimesh

    meshes = tmp_path / "meshes"
    meshes.mkdir()
    shutil.copy(TETRA, meshes / "a.obj")
    shutil.copy(TETRA, meshes / "b.obj")
    trimesh.creation.box(extents=(1.0, 2.0, 0.5)).export(meshes / "box.ply")
    (meshes / "notes.txt").write_text("not a mesh")
    cache = tmp_path / "cache"
    monkeypatch.setenv("CLSDF_CACHE", str(cache))
    args = ["bake", str(meshes), "--resolution", "20", "--device", "pocl"]
    assert main([*args, "--workers", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [ln.split(":")[0] for ln in lines] == [str(meshes / n) for n in ("a.obj", "b.obj", "box.ply")]
    assert lines[0].split(" -> ")[1].split()[0] == lines[1].split(" -> ")[1].split()[0]  # one entry
    entries = sorted(cache.iterdir())
    assert len(entries) == 2 and all(p.suffix == ".npz" for p in entries)  # no temporary file left
    dist = {p.name: load_field(p) for p in entries}  # each validates (checksum, shapes)
    # The same bake in this process, into another cache: identical fields under identical names.
    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache1"))
    assert main(args) == 0
    assert "baked in" in capsys.readouterr().out
    one = {p.name: load_field(p) for p in sorted((tmp_path / "cache1").iterdir())}
    assert set(one) == set(dist)
    for k in one:
        assert np.array_equal(one[k].values, dist[k].values) and one[k].dims == dist[k].dims
    # Again: everything is found in the cache, nothing rebaked.
    assert main(args) == 0
    assert capsys.readouterr().out.count("already in the cache") == 3


def test_bake_many_bad_input(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    for argv, expect in (
        (["bake", str(tmp_path / "empty")], "no mesh files in this folder"),
        (["bake", str(tmp_path / "missing.obj"), str(TETRA)], "no such mesh file or folder"),
        (["bake", str(TETRA), str(TETRA), "-o", str(tmp_path / "f.npz")], "for one mesh"),
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("clsdf: error:") and expect in err and "\n" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def _field(seed: int) -> Field:
    rng = np.random.default_rng(seed)
    values = rng.standard_normal((24, 20, 16)).astype(np.float32)
    return Field(values, np.zeros(3), 0.1, "float", f"mesh{seed}", {"resolution": 16}, {"seed": seed})


def _writer(path: str, seed: int, n: int) -> None:
    f = _field(seed)
    for _ in range(n):
        save_field(path, f)


def _reader(path: str, n: int, q) -> None:
    seen, bad = set(), 0
    for _ in range(n):
        try:
            seen.add(int(load_field(path).info["seed"]))
        except FieldFileError:
            bad += 1
    q.put((sorted(seen), bad))


def test_entry_whole_under_racing_writers(tmp_path):
    """Three processes rename different fields onto one entry 40 times each while a fourth reads it: every
    read is one whole, valid field (no checksum or zip error), and the entry ends valid."""
    path = tmp_path / "entry.npz"
    save_field(path, _field(0))
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    procs = [ctx.Process(target=_writer, args=(str(path), s, 40)) for s in (1, 2, 3)]
    procs.append(ctx.Process(target=_reader, args=(str(path), 300, q)))
    for p in procs:
        p.start()
    seen, bad = q.get(timeout=120)
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    assert bad == 0 and set(seen) <= {0, 1, 2, 3} and seen
    assert int(load_field(path).info["seed"]) in (1, 2, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["entry.npz"]
