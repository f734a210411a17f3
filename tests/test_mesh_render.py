"""Mesh objects in the trace stage: depth against exact ray-mesh intersection, instancing, IDs."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from clsdf.render import Renderer
from clsdf.settings import Settings
from clsdf.transform import rotation_matrix
from tests.conftest import REPO
from tests.util import scene

ASSETS = REPO / "scenes" / "assets"


def _exact_depth(cam, mesh, rotation_deg, position, scale):
    """First hit of every primary ray with the transformed mesh (trimesh ray queries, embree if present)."""
    rays = cam.rays().reshape(-1, 3)
    r = rotation_matrix(rotation_deg)
    # world = R (s local) + t  ->  local = R^T (world - t) / s; distances scale by s.
    o_local = (r.T @ (cam.position - np.asarray(position))) / scale
    d_local = rays @ r  # R^T d for each row
    origins = np.repeat(o_local[None], len(rays), 0)
    locs, idx, _ = mesh.ray.intersects_location(origins, d_local, multiple_hits=False)
    t = np.full(len(rays), np.nan)
    t[idx] = np.linalg.norm(locs - o_local, axis=1) * scale / np.linalg.norm(d_local[idx], axis=1)
    return t.reshape(cam.height, cam.width)


@pytest.mark.parametrize(
    "name,rotation", [("knot.ply", (20.0, 30.0, 0.0)), ("teapot.ply", (-90.0, 25.0, 0.0))]
)
def test_mesh_depth_against_ray_mesh(device, name, rotation):
    mesh = trimesh.load(str(ASSETS / name), process=False)
    scale = 2.0 / float(mesh.extents.max())
    center = mesh.bounds.mean(0)
    position = -(rotation_matrix(rotation) @ center) * scale  # mesh centred on the origin
    res = 48
    sc = scene(
        [
            {
                "mesh": str(ASSETS / name),
                "field": {"resolution": res},
                "position": list(position),
                "rotation": list(rotation),
                "scale": scale,
            }
        ],
        camera={"resolution": [48, 36], "position": [0.0, 0.5, 4.0], "fov": 40.0},
    )
    # At 48x36 the default half-pixel hit epsilon is itself about one field cell at this distance; a small one
    # isolates the field's error from the hit test's.
    r = Renderer(sc, device=device, settings=Settings.build(overrides={"trace.hit_epsilon": 0.05}))
    f = r.render(("depth", "id"))
    cam = r.camera()
    truth = _exact_depth(cam, mesh, rotation, position, scale)
    depth = f.aovs["depth"]
    cell = r.fields[0].cell * scale
    both = (depth >= 0) & np.isfinite(truth)
    assert both.sum() > 100
    err = np.abs(depth[both] - truth[both])
    # Within one field cell for 99% of the pixels that both hit.
    assert np.quantile(err, 0.99) <= cell, (np.quantile(err, 0.99), cell)
    # Hit/miss disagreements only near silhouettes: few, relative to the hit count.
    disagree = (depth >= 0) != np.isfinite(truth)
    assert disagree.sum() <= 0.1 * both.sum()
    assert np.all(f.aovs["id"][depth >= 0] == 0)


def test_instances_share_one_field(device):
    path = str(ASSETS / "knot.ply")
    objs = [
        {"mesh": path, "field": {"resolution": 24}, "position": [x, 0.0, 0.0], "scale": 0.8}
        for x in (-1.2, 0.0, 1.2)
    ]
    objs.append({"shape": {"sphere": {"radius": 0.3}}, "position": [0.0, 1.0, 0.0]})
    sc = scene(objs, camera={"resolution": [40, 20], "position": [0.0, 0.5, 5.0]})
    r = Renderer(sc, device=device)
    assert len(r.atlas) == 1  # one copy of the field on the device for three objects
    f = r.render(("depth", "id"))
    ids = f.aovs["id"][f.aovs["depth"] >= 0]
    assert set(np.unique(ids)) == {0, 1, 2, 3}


@pytest.mark.parametrize("level", ["deferred", "naive"])
def test_bound_skip_is_lossless(device, level):
    """accel.bound_skip (mesh unions skip the fields whose box bound cannot beat the running minimum) leaves
    every AOV bit for bit; the talk's levels (naive, deferred) leave it off, the accelerated ones on."""
    path = str(ASSETS / "knot.ply")
    objs = [{"shape": {"plane": {"normal": [0.0, 1.0, 0.0], "offset": -0.9}}}]
    objs += [
        {"mesh": path, "field": {"resolution": 16}, "position": [x, 0.1 * (i % 2), z], "scale": 0.5}
        for i, (x, z) in enumerate((x, z) for x in (-1.4, -0.4, 0.6, 1.6) for z in (-1.0, 0.0, 1.0))
    ]
    sc = scene(
        objs, camera={"resolution": [40, 24], "position": [0.3, 1.6, 4.0]}, lights=[{"position": [2, 4, 3]}]
    )
    out = {}
    for skip in ("level", "on", "off"):
        s = Settings.build(overrides={"accel.level": level, "accel.bound_skip": skip})
        r = Renderer(sc, device=device, settings=s)
        assert r.features.bound_skip == (skip == "on")
        out[skip] = r.render(("color", "depth", "normal", "id", "steps")).aovs
    for k in out["on"]:
        assert np.array_equal(out["on"][k], out["off"][k]), k
    assert (out["on"]["depth"] >= 0).mean() > 0.5 and len(np.unique(out["on"]["id"])) > 6
    culled = Renderer(sc, device=device, settings=Settings.build(overrides={"accel.level": "culled"}))
    assert culled.features.bound_skip == 1
