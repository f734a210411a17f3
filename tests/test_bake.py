"""Baking (clsdf/bake.py, kernels/bake.cl) against float64 numpy references: brute-force point-triangle
distances (Ericson's closest point, pruned by a k-d tree over centroids) and the exact generalized winding
number (every triangle's solid angle), on the real OpenCL device; plus the field cache and the CLI."""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from clsdf.bake import Field, bake, quantize_half_rtz, signed_distance
from clsdf.errors import UserError

# The meshes the repository ships with its scenes (scenes/assets/SOURCES.md gives their origin).
MESHES = Path(__file__).resolve().parent.parent / "scenes" / "assets"
WATERTIGHT = {"knot", "man"}


# ------------------------------------------------------------------------------------------ references


def ref_tri_dist(p, a, b, c):
    """Distance from p to triangle abc, all (n, 3) float64 (Ericson, Real-Time Collision Detection 5.1.5)."""
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(all="ignore"):
        q = a + ab * (vb / denom)[:, None] + ac * (vc / denom)[:, None]
    inside = (va >= 0) & (vb >= 0) & (vc >= 0) & (denom > 0)

    def seg(x, y):
        e = y - x
        t = np.clip(((p - x) * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-300), 0, 1)
        return (((x + e * t[:, None]) - p) ** 2).sum(-1)

    edge = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
    face = np.where(inside, ((p - np.nan_to_num(q)) ** 2).sum(-1), np.inf)
    return np.sqrt(np.minimum(edge, face))


def ref_unsigned(vertices, faces, pts):
    """Exact float64 distance from each point to the mesh (every triangle within reach is tested)."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    cen = tri.mean(1)
    rmax = np.linalg.norm(tri - cen[:, None], axis=2).max()
    tree = cKDTree(cen)
    _, i0 = tree.query(pts)
    ub = ref_tri_dist(pts, tri[i0, 0], tri[i0, 1], tri[i0, 2])
    out = np.empty(len(pts))
    for i, p in enumerate(pts):
        t = tri[tree.query_ball_point(p, ub[i] + rmax)]
        out[i] = ref_tri_dist(np.broadcast_to(p, (len(t), 3)), t[:, 0], t[:, 1], t[:, 2]).min()
    return out


def ref_winding(vertices, faces, pts, chunk=3_000_000):
    """Exact float64 generalized winding number: sum of every triangle's solid angle / 4 pi."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    A, B, C = (tri[:, k].T.copy() for k in range(3))  # (3, m)
    out = np.zeros(len(pts))
    step = max(1, chunk // len(tri))
    for s in range(0, len(pts), step):
        p = pts[s : s + step]
        ax, ay, az = (A[k][None] - p[:, k : k + 1] for k in range(3))
        bx, by, bz = (B[k][None] - p[:, k : k + 1] for k in range(3))
        cx, cy, cz = (C[k][None] - p[:, k : k + 1] for k in range(3))
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lc = np.sqrt(cx * cx + cy * cy + cz * cz)
        det = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        den = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (ax * cx + ay * cy + az * cz) * lb
        den += (bx * cx + by * cy + bz * cz) * la
        out[s : s + step] = np.arctan2(det, den).sum(1) / (2 * np.pi)
    return out


def node_points(f: Field, idx: np.ndarray) -> np.ndarray:
    nx, ny, _ = f.dims
    ijk = np.stack([idx % nx, (idx // nx) % ny, idx // (nx * ny)], axis=1)
    return f.origin + f.cell * ijk


def load(name: str) -> trimesh.Trimesh:
    from clsdf.mesh import load_mesh

    return load_mesh(MESHES / f"{name}.ply")


# ------------------------------------------------------------------------------------------ real meshes


@pytest.mark.parametrize("name", ["dragon", "mannequin", "teapot", "knot", "man"])
def test_mesh_distances_and_signs(device, name):
    mesh = load(name)
    ext = float(mesh.extents.max())
    f = bake(mesh, resolution=32, precision="float", device=device)
    rng = np.random.default_rng(1)
    idx = rng.choice(f.values.size, size=min(2000, f.values.size), replace=False)
    pts = node_points(f, idx)
    truth = ref_unsigned(mesh.vertices, mesh.faces, pts)
    got = f.values.reshape(-1)[idx].astype(np.float64)
    assert np.abs(np.abs(got) - truth).max() <= 1e-4 * ext
    sub = slice(0, 1000)
    w = ref_winding(mesh.vertices, mesh.faces, pts[sub])
    inside = w > 0.5
    on_surface = truth[sub] <= 1e-6 * ext
    agree = ((got[sub] < 0) == inside) | on_surface
    assert agree.mean() >= 0.999, f"{(~agree).sum()} sign disagreements of {len(agree)}"
    if name in WATERTIGHT:
        away = truth[sub] > 1e-3 * ext
        assert agree[away].all()
    # somewhere inside: these solids are not empty shells
    assert inside.any() and (got < 0).any()

    # the same nodes baked in half: never above the truth in magnitude; below the float value by less than one
    # half ulp (rounding toward zero) plus the float32 rounding guard bake subtracts first
    h = bake(mesh, resolution=32, precision="half", device=device)
    hv = h.values.reshape(-1)[idx].astype(np.float64)
    assert (np.abs(hv) <= truth + 1e-12).all()
    ulp = np.spacing(np.abs(got).astype(np.float16)).astype(np.float64)
    assert (np.abs(hv - got) <= ulp + 1e-6 * ext).all()
    assert (np.sign(hv) * np.sign(got) >= 0).all()


def test_random_points_off_the_grid(device):
    """signed_distance() at arbitrary points, not only at nodes."""
    mesh = load("teapot")
    lo, hi = mesh.bounds
    rng = np.random.default_rng(2)
    pts = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), size=(1500, 3))
    got = signed_distance(mesh, pts, device=device).astype(np.float64)
    truth = ref_unsigned(mesh.vertices, mesh.faces, pts)
    assert np.abs(np.abs(got) - truth).max() <= 1e-4 * float(mesh.extents.max())
    w = ref_winding(mesh.vertices, mesh.faces, pts)
    assert ((got < 0) == (w > 0.5)).mean() >= 0.999


def test_scalar_and_packet_kernels_agree(device, scalar_device):
    mesh = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3)
    a = bake(mesh, resolution=20, precision="float", device=device)
    b = bake(mesh, resolution=20, precision="float", device=scalar_device)
    assert np.abs(a.values - b.values).max() <= 1e-6


# ------------------------------------------------------------------------------------------ analytic checks


def test_icosphere_against_sphere(device):
    mesh = trimesh.creation.icosphere(subdivisions=4)
    f = bake(mesh, resolution=28, precision="float", device=device)
    p = node_points(f, np.arange(f.values.size))
    exact = np.linalg.norm(p, axis=1) - 1.0
    tri = mesh.vertices[mesh.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inradius = np.abs((n * tri[:, 0]).sum(1) / np.linalg.norm(n, axis=1)).min()
    tess = 1.0 - inradius  # the polytope lies between radius inradius and 1
    assert np.abs(f.values.reshape(-1) - exact).max() <= tess + 1e-5
    assert (f.values.reshape(-1)[exact < -tess - 1e-5] < 0).all()
    assert (f.values.reshape(-1)[exact > 1e-5] > 0).all()


def box_sdf(p, h=1.0):
    q = np.abs(p) - h
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def test_cube_nodes_on_edges_and_vertices(device):
    """Nodes exactly on the cube's faces, edges and vertices: the classic ray-parity failure."""
    cube = trimesh.creation.box(extents=(2, 2, 2))
    f = bake(cube, cell=0.25, border=2, precision="float", device=device)
    assert np.allclose(f.origin, -1.5) and f.dims == (13, 13, 13)
    p = node_points(f, np.arange(f.values.size))
    exact = box_sdf(p)
    v = f.values.reshape(-1)
    assert np.abs(v - exact).max() <= 1e-6
    assert (v[exact < 0] < 0).all() and (v[exact > 0] > 0).all() and (v[exact == 0] == 0).all()
    on_edges = (np.isclose(np.abs(p), 1).sum(1) >= 2) & (np.abs(p) <= 1).all(1)
    assert (
        on_edges.sum() == 12 * 9 - 2 * 8 and (v[on_edges] == 0).all()
    )  # 12 edges of 9 nodes; 8 corners in 3


def test_mesh_with_a_hole(device):
    sphere = trimesh.creation.icosphere(subdivisions=3)
    keep = np.ones(len(sphere.faces), bool)
    keep[np.argsort(sphere.triangles_center[:, 2])[-6:]] = False  # open a small cap at the top
    holed = trimesh.Trimesh(sphere.vertices, sphere.faces[keep], process=False)
    f = bake(holed, resolution=24, precision="float", device=device)
    p = node_points(f, np.arange(f.values.size))
    r = np.linalg.norm(p, axis=1)
    v = f.values.reshape(-1)
    assert (v[r < 0.8] < 0).all()
    assert (v[r > 1.2] > 0).all()


def test_duplicated_faces(device):
    cube = trimesh.creation.box(extents=(2, 2, 2))
    dup = trimesh.Trimesh(cube.vertices, np.concatenate([cube.faces, cube.faces]), process=False)
    a = bake(cube, cell=0.25, border=2, precision="float", device=device)
    b = bake(dup, cell=0.25, border=2, precision="float", device=device)
    assert np.array_equal(np.sign(a.values), np.sign(b.values))
    assert np.abs(a.values - b.values).max() <= 1e-6


def test_zero_volume_quad(device):
    """A flat square has no inside: the field is its unsigned distance everywhere."""
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    quad = trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)
    f = bake(quad, resolution=17, border=3, precision="float", device=device)
    p = node_points(f, np.arange(f.values.size))
    q = np.abs(p[:, :2]) - 1
    exact = np.sqrt((np.maximum(q, 0) ** 2).sum(1) + p[:, 2] ** 2)
    assert (f.values >= 0).all()
    assert np.abs(f.values.reshape(-1) - exact).max() <= 1e-5


def test_grid_properties(device):
    cube = trimesh.creation.box(extents=(2, 1, 0.5))
    f = bake(cube, resolution=20, border=3, device=device)
    assert max(f.dims) == 20 and f.values.shape == f.dims[::-1]
    lo, hi = f.bounds
    assert (lo <= np.array([-1, -0.5, -0.25]) - 3 * f.cell + 1e-9).all()
    assert (hi >= np.array([1, 0.5, 0.25]) + 3 * f.cell - 1e-9).all()
    assert f.nbytes == f.values.size * 2 and f.precision == "half"
    assert f.settings["border"] == 3 and f.settings["resolution"] == 20
    assert np.array_equal(quantize_half_rtz(f.values), f.values)  # half values are exact halves


def test_too_large_is_refused_before_allocating(device):
    cube = trimesh.creation.box(extents=(1, 1, 1))
    with pytest.raises(UserError, match=r"needs .*GiB"):
        bake(cube, resolution=6000, device=device)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"resolution": 5, "border": 3}, "too small"),
        ({"resolution": None, "cell": -1.0}, "cell"),
        ({"border": 0}, "border"),
        ({"precision": "double"}, "precision"),
    ],
)
def test_bad_settings(device, kw, match):
    cube = trimesh.creation.box(extents=(1, 1, 1))
    with pytest.raises(UserError, match=match):
        bake(cube, device=device, **kw)


# ------------------------------------------------------------------------------------------ cache and CLI


def _write_cube(path: Path) -> Path:
    trimesh.creation.box(extents=(1, 2, 1)).export(path)
    return path


def test_cache_roundtrip_corruption_and_staleness(tmp_path, monkeypatch, device):
    from clsdf import fieldcache

    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))
    mesh_path = _write_cube(tmp_path / "cube.stl")
    f1 = fieldcache.get_field(mesh_path, resolution=16, device=device)
    entries = list((tmp_path / "cache").glob("*.npz"))
    assert len(entries) == 1
    f2 = fieldcache.get_field(mesh_path, resolution=16, device=device)
    assert np.array_equal(f1.values, f2.values) and f2.mesh_hash == f1.mesh_hash
    # other settings: another entry
    fieldcache.get_field(mesh_path, resolution=18, device=device)
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 2

    # corrupt one byte of the values: detected, reported, rebaked, replaced
    entry = entries[0]
    data = bytearray(entry.read_bytes())
    data[len(data) // 2] ^= 0xFF
    entry.write_bytes(bytes(data))
    with pytest.raises(fieldcache.FieldFileError):
        fieldcache.load_field(entry)
    with pytest.warns(fieldcache.CacheWarning):
        f3 = fieldcache.get_field(mesh_path, resolution=16, device=device)
    assert np.array_equal(f3.values, f1.values)
    fieldcache.load_field(entry)  # whole again

    # stale: a valid field of another mesh under this key
    other = bake(trimesh.creation.box(extents=(1, 1, 1)), resolution=16, device=device)
    fieldcache.save_field(entry, other)
    with pytest.warns(fieldcache.CacheWarning, match="stale"):
        f4 = fieldcache.get_field(mesh_path, resolution=16, device=device)
    assert f4.mesh_hash == f1.mesh_hash and np.array_equal(f4.values, f1.values)

    # truncated file and a non-field npz
    entry.write_bytes(entry.read_bytes()[:100])
    with pytest.raises(fieldcache.FieldFileError, match="unreadable"):
        fieldcache.load_field(entry)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", fieldcache.CacheWarning)
        fieldcache.get_field(mesh_path, resolution=16, device=device)
    fieldcache.load_field(entry)


def test_save_load_float_field(tmp_path, device):
    from clsdf.fieldcache import load_field, save_field

    f = bake(trimesh.creation.box(extents=(1, 1, 1)), resolution=12, precision="float", device=device)
    save_field(tmp_path / "f.npz", f)
    g = load_field(tmp_path / "f.npz")
    assert g.precision == "float" and np.array_equal(g.values, f.values) and g.cell == f.cell
    assert np.array_equal(g.origin, f.origin) and g.settings == f.settings
    with pytest.raises(UserError, match=".npz"):
        save_field(tmp_path / "f.bin", f)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.npz"]  # no temporary files left


def _cli(argv):
    from clsdf.bake_cmd import register

    parser = argparse.ArgumentParser(prog="clsdf")
    register(parser.add_subparsers(dest="cmd", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_bake_and_info(tmp_path, capsys):
    mesh_path = _write_cube(tmp_path / "cube.stl")
    out = tmp_path / "cube.npz"
    assert _cli(["bake", str(mesh_path), "-o", str(out), "--resolution", "16", "--precision", "float"]) == 0
    assert out.exists()
    assert _cli(["field-info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "16 x" in text or "x 16" in text
    assert "MiB" in text and "interpolation" in text
    with pytest.raises(UserError):
        _cli(["bake", str(mesh_path), "-o", str(tmp_path / "x.png")])
    with pytest.raises(UserError):
        _cli(["bake", str(tmp_path / "missing.ply"), "-o", str(tmp_path / "m.npz")])
    with pytest.raises(UserError, match="needs"):
        _cli(["bake", str(mesh_path), "-o", str(tmp_path / "big.npz"), "--resolution", "6000"])
    assert not (tmp_path / "big.npz").exists() and not (tmp_path / "m.npz").exists()
    with pytest.raises(SystemExit):
        _cli(["bake", str(mesh_path), "-o", str(out), "--resolution", "16", "--cell", "0.1"])
