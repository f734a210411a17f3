"""perf.bake_peers: the exact winding-number reference, and rows for peers that are missing or fail."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from clsdf.bake import winding_number as device_winding_number
from clsdf.mesh import load_mesh
from perf.bake_peers import Peer, _fmt, agreement, measure_case, winding_number

MESHES = Path(__file__).resolve().parent.parent / "scenes" / "assets"


def _box_points(mesh, n: int, seed: int) -> np.ndarray:
    lo, hi = mesh.bounds
    pad = 0.1 * (hi - lo)
    return np.random.default_rng(seed).uniform(lo - pad, hi + pad, size=(n, 3))


def test_winding_number_matches_contains_on_a_closed_mesh():
    """knot.ply is watertight: w is 1 inside and 0 outside, as trimesh's ray tests say."""
    mesh = load_mesh(MESHES / "knot.ply")
    assert mesh.is_watertight
    pts = _box_points(mesh, 1500, seed=3)
    # points near the surface are where ray tests are least sure: keep those clearly off it
    dist = trimesh.proximity.closest_point(mesh, pts)[1]
    pts = pts[dist > 1e-3 * mesh.extents.max()]
    w = winding_number(mesh.vertices, mesh.faces, pts)
    inside = mesh.contains(pts)
    assert 100 < inside.sum() < len(pts) - 100  # both kinds of point are tested
    assert np.array_equal(w > 0.5, inside)
    assert np.abs(w - inside).max() < 1e-9  # exact: an integer, up to float64 rounding


def test_winding_number_on_an_open_mesh_matches_the_device_sum():
    """bowl.ply is an open shell, where w takes every value between 0 and 1; clsdf's OpenCL kernel summing
    every triangle (beta 0, float32) is an independent implementation of the same sum."""
    mesh = load_mesh(MESHES / "bowl.ply")
    pts = _box_points(mesh, 800, seed=4)
    w = winding_number(mesh.vertices, mesh.faces, pts)
    ref = device_winding_number(mesh, pts, beta=0.0).astype(np.float64)
    assert np.abs(w - ref).max() < 1e-4
    assert ((w > 0.1) & (w < 0.9)).sum() > 50  # fractional values are exercised


def test_agreement_counts_signs_and_leaves_out_pointless_ones():
    w = np.array([1.0, 0.0, 0.9, 0.2, 0.5])
    values = np.array([-1.0, 2.0, 0.5, -0.0, 3.0])  # -0.0 is inside (half rounding toward zero keeps it)
    share, wrong = agreement(values, w, keep=np.array([True, True, True, True, False]))
    assert wrong == 2 and share == 0.5


def _broken(vertices, faces):
    raise RuntimeError("this peer cannot mesh\nsecond line")


def test_rows_for_missing_and_failing_peers(device):
    """A peer that is not installed, or that fails, is a row saying so; the other tools are still measured."""
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    ref = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    peers = [
        Peer(
            "trimesh",
            "trimesh",
            "proximity.signed_distance",
            lambda v, f: lambda pts: -trimesh.proximity.signed_distance(ref, pts),
        ),
        Peer("absent", "clsdf_no_such_module", "nothing", _broken),
        Peer("broken", "numpy", "raises", _broken),
    ]
    rows = measure_case(mesh, 12, peers, dev=device, repeat=2, sample=400, rng=np.random.default_rng(0))
    by = {r["tool"]: r for r in rows}
    assert [r["tool"] for r in rows] == ["clsdf", "trimesh", "absent", "broken"]
    for name in ("clsdf", "trimesh"):
        r = by[name]
        assert r["installed"] and len(r["all_seconds"]) == 2
        assert r["nodes"] == np.prod(r["dims"]) and r["points_per_s"] == r["nodes"] / r["seconds"]
        assert r["sign_agreement"] == 1.0 and r["sign_wrong"] == 0  # a closed sphere: no excuse
    assert by["clsdf"]["reference_inside"] > 0
    absent = by["absent"]
    assert not absent["installed"] and "not installed" in absent["note"] and "seconds" not in absent
    assert "clsdf[bakepeers]" in _fmt(absent, "sphere")
    broken = by["broken"]
    assert broken["installed"] and "seconds" not in broken
    assert broken["note"] == "failed: RuntimeError: this peer cannot mesh"
