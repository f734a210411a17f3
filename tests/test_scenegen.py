"""The benchmark scene family: N mesh objects, unique fields or instances of one field per mesh."""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.render import Renderer
from clsdf.scenegen import family, mesh_bounds, place_mesh


def test_place_mesh_puts_bottom_centre_on_point():
    lo, hi = np.array([-1.0, -2.0, 0.0]), np.array([3.0, 2.0, 5.0])
    pos = place_mesh(lo, hi, (-90.0, 0.0, 0.0), 0.5, (1.0, 0.0, 2.0))
    from clsdf.transform import transform_box

    wlo, whi = transform_box(lo, hi, pos, (-90.0, 0.0, 0.0), 0.5)
    np.testing.assert_allclose(
        [(wlo[0] + whi[0]) / 2, wlo[1], (wlo[2] + whi[2]) / 2], [1.0, 0.0, 2.0], atol=1e-12
    )


@pytest.mark.parametrize("unique", [False, True])
def test_family_fields(device, unique):
    sc = family(8, unique=unique, width=32, height=18)
    meshes = [o for o in sc.objects if o.mesh is not None]
    assert len(meshes) == 8
    r = Renderer(sc, device=device)
    # Instanced: one field per distinct mesh (4 kinds); unique: one per object.
    assert len(r.atlas) == (8 if unique else 4)
    f = r.render(("depth", "id"))
    ids = set(np.unique(f.aovs["id"][f.aovs["depth"] >= 0]).tolist())
    assert len(ids & set(range(3, 11))) >= 4  # most mesh objects are visible from the room camera


def test_mesh_bounds_matches_trimesh():
    from clsdf.scenegen import ASSETS

    lo, hi = mesh_bounds(ASSETS / "knot.ply")
    assert np.all(hi > lo) and np.allclose(hi - lo, [1.0, 0.998256, 0.483266], atol=1e-5)
