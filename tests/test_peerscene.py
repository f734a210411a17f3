"""perf/peerscene.py, the peer benchmark restated: its numpy sphere tracer against exact ray-sphere and ray-box
intersections, its scene B grids against the torus they sample, and the one-line errors of the peers' folder."""

from __future__ import annotations

import numpy as np
import pytest

from perf import peerscene as ps


def _ray_sphere(o, d, c, r):
    """Exact first hit t of unit rays d from o on the sphere (c, r); inf on a miss (float64)."""
    oc = o.astype(np.float64) - c
    b = (d * oc).sum(1)
    disc = b * b - ((oc * oc).sum() - r * r)
    t = -b - np.sqrt(np.maximum(disc, 0))
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def test_march_meets_exact_sphere_hits():
    o, d = ps.camera_rays(64, 36)
    sph = np.array([[0.0, 0.0, 0.0, 12.0]], np.float32)
    box = np.array([[1e4, 1e4, 1e4, 0.1, 0.1, 0.1]], np.float32)  # far away: scene A's layout with one sphere
    depth, nrm, steps = ps.march(o, d, lambda p: ps.sdf_a(p, sph, box))
    exact = _ray_sphere(o, d.astype(np.float64), np.zeros(3), 12.0)
    hit = depth > 0
    # grazing rays may stop within the hit band short of a silhouette, or run out of steps beside it
    clear = np.isfinite(exact) & (exact < 0.999 * np.sqrt((o.astype(np.float64) ** 2).sum()))
    assert hit[clear].all() and not hit[~np.isfinite(exact)].any()
    t = depth[clear].astype(np.float64)
    # the contract: stop before the surface (never past the exact hit), where the exact distance < 1e-3 t
    p = o + t[:, None] * d[clear].astype(np.float64)
    dist = np.linalg.norm(p, axis=1) - 12.0
    assert (t <= exact[clear] + 1e-4).all() and (dist > -1e-4).all() and (dist < 1e-3 * t + 1e-4).all()
    true_n = p / np.linalg.norm(p, axis=1, keepdims=True)
    assert ((nrm[clear] * true_n).sum(1) > 0.9999).all()
    assert (steps >= 1).all() and steps.max() <= ps.MAX_STEPS


def test_scene_a_box_distances_are_exact():
    sph, box = ps.scene_a()
    rng = np.random.default_rng(3)
    p = rng.uniform(-12, 12, (4000, 3)).astype(np.float32)
    q = np.abs(p[:, None, :].astype(np.float64) - box[None, :, :3]) - box[None, :, 3:]
    db = np.linalg.norm(np.maximum(q, 0), axis=2) + np.minimum(q.max(2), 0)
    ds = np.linalg.norm(p[:, None, :].astype(np.float64) - sph[None, :, :3], axis=2) - sph[None, :, 3]
    truth = np.minimum(db.min(1), ds.min(1))
    assert np.abs(ps.sdf_a(p, sph, box) - truth).max() < 1e-4
    assert sph.shape == (20, 4) and box.shape == (20, 6) and (box[:, 3:] > 0).all()


def test_scene_b_grids_sample_their_torus():
    inst, grids = ps.scene_b(3)
    assert inst.shape == (3, 4) and grids.shape == (3, 64, 64, 64)
    # at a grid node the trilinear sample is the node value itself, scaled to world units (one grid alone)
    k, (i, j, m) = 1, (10, 40, 33)  # grid, then x, y, z node indices
    sdf = ps.sdf_b(inst[k : k + 1], grids[k : k + 1])
    world = (inst[k, :3] + inst[k, 3] * (-1 + 2 * np.array([i, j, m]) / 63)).astype(np.float32)
    assert sdf(world[None])[0] == pytest.approx(grids[k, m, j, i] * inst[k, 3], rel=1e-5, abs=1e-6)
    # every torus is a ring: the grid holds both signs, its minimum is minus the minor radius at most
    assert (grids < 0).any(axis=(1, 2, 3)).all() and (grids.min(axis=(1, 2, 3)) >= -0.25 - 1e-6).all()
    # outside the box: at least the distance to the box plus the margin, in world units
    far = (inst[k, :3] + inst[k, 3] * np.array([3.0, 0.0, 0.0])).astype(np.float32)
    assert sdf(far[None])[0] >= inst[k, 3] * (2.0 + float(ps.GMARGIN)) - 1e-4


def test_compare_counts_agreement():
    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 50, 1000).astype(np.float32)
    depth[:100] = -1
    nrm = rng.normal(size=(1000, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    steps = rng.integers(1, 50, 1000)
    ref = {"depth": depth, "nrm": nrm, "steps": steps}
    a = ps.compare(ref, ref)
    assert a["hit_agree"] == 1.0 and a["pix_agree"] == 1.0 and a["nrm_agree"] == 1.0 and a["steps_rel"] == 1.0
    other = {"depth": depth.copy(), "nrm": -nrm, "steps": 2 * steps}
    other["depth"][100:110] = -1  # ten hits lost
    b = ps.compare(ref, other)
    assert b["hit_agree"] == pytest.approx(0.99) and b["nrm_agree"] == 0.0 and b["steps_rel"] == 2.0


def test_peers_folder_errors_and_absence(tmp_path, monkeypatch):
    monkeypatch.delenv(ps.ENV, raising=False)
    assert ps.peers_dir(None) is None
    common, compare, tool, source = ps.load(None)
    assert common is ps and "no peers' folder" in source
    with pytest.raises(ps.PeersError, match=r"--peers: .* has no common.py") as e:
        ps.peers_dir(tmp_path)
    assert "\n" not in str(e.value)
    monkeypatch.setenv(ps.ENV, str(tmp_path))
    with pytest.raises(ps.PeersError, match=r"^CLSDF_PEERS: "):
        ps.peers_dir(None)


def test_trace_bench_without_peers_says_so_in_one_line(tmp_path, monkeypatch, capsys):
    """No peers' folder: a bad --variants is one line and exit 2; the help names the option and variable."""
    from perf import trace_bench

    monkeypatch.delenv(ps.ENV, raising=False)
    assert trace_bench.main(["--variants", "p99", "--json", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "p99" in err and "p8" in err
    assert trace_bench.main(["--peers", str(tmp_path), "--json", str(tmp_path / "x.json")]) == 2
    assert "has no common.py" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
