"""Mesh loading (clsdf/mesh.py): one-line UserErrors for bad input, and the watertightness diagnosis."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from clsdf.errors import UserError
from clsdf.mesh import check_mesh, diagnose, load_mesh

# The meshes the repository ships with its scenes (scenes/assets/SOURCES.md gives their origin).
MESHES = Path(__file__).resolve().parent.parent / "scenes" / "assets"


def _one_line(exc: pytest.ExceptionInfo, path) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg
    return msg


@pytest.mark.parametrize(
    "name, text, match",
    [
        ("empty.obj", "", "empty"),
        ("cloud.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces|point"),
        ("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "NaN"),
        ("inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite"),
        ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 3 2\n", "degenerate"),
        ("point.obj", "v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n", "zero extent"),
        ("mesh.xyz", "0 0 0\n", "unsupported mesh format"),
    ],
)
def test_bad_files(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(UserError, match=match) as exc:
        load_mesh(path)
    _one_line(exc, path)


def test_point_cloud_ply(tmp_path):
    path = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(20, 3))).export(path)
    with pytest.raises(UserError, match="no faces|no triangles|points") as exc:
        load_mesh(path)
    _one_line(exc, path)


def test_missing_file(tmp_path):
    with pytest.raises(UserError, match="no such file"):
        load_mesh(tmp_path / "nothing.ply")


def test_check_mesh_indices_and_faces():
    v = np.eye(3)
    with pytest.raises(UserError, match="out of range"):
        check_mesh(v, np.array([[0, 1, 3]]), "m.ply")
    with pytest.raises(UserError, match="no faces"):
        check_mesh(v, np.zeros((0, 3), int), "m.ply")
    with pytest.raises(UserError, match="no vertices"):
        check_mesh(np.zeros((0, 3)), np.zeros((0, 3), int), "m.ply")
    check_mesh(v, np.array([[0, 1, 2]]), "m.ply")  # a single good triangle is fine


def test_loads_the_shipped_meshes():
    teapot = load_mesh(MESHES / "teapot.ply")  # textured PLY: must load without Pillow
    assert len(teapot.faces) == 1024
    d = diagnose(teapot)
    assert not d.watertight and d.boundary_edges > 0 and "teapot" in d.warning("teapot")
    knot = load_mesh(MESHES / "knot.ply")
    dk = diagnose(knot)
    assert dk.watertight and dk.warning() == "" and dk.shells == 1


def test_diagnosis_counts():
    cube = trimesh.creation.box()
    d = diagnose(cube)
    assert (d.boundary_edges, d.nonmanifold_edges, d.flipped_faces, d.shells) == (0, 0, 0, 1)

    opened = trimesh.Trimesh(cube.vertices, cube.faces[1:], process=False)
    assert diagnose(opened).boundary_edges == 3

    flipped = cube.faces.copy()
    flipped[0] = flipped[0][::-1]
    df = diagnose(trimesh.Trimesh(cube.vertices, flipped, process=False))
    assert df.flipped_faces == 1 and not df.watertight

    two = trimesh.util.concatenate([cube, cube.copy().apply_translation([3, 0, 0])])
    assert diagnose(two).shells == 2

    # three triangles on one edge
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    fan = trimesh.Trimesh(v, [[0, 1, 2], [1, 0, 3], [0, 1, 4]], process=False)
    dn = diagnose(fan)
    assert dn.nonmanifold_edges == 1 and "non-manifold" in dn.warning("fan")
