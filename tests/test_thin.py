"""clsdf/thin.py: the shell around thin parts that a field lost, against analytic plates and boxes.

The fields here are exact distances sampled at nodes in float64 (numpy twins of a baked field), so what the
shell does is separated from what a bake does; tests/test_extremes.py renders the baked plate.
"""

from __future__ import annotations

import numpy as np
import pytest

from clsdf.thin import WHOLE_SHELL, lost_nodes, thicken, thin_nodes
from tests.conftest import REPO


def _grid(n: int, cell: float) -> np.ndarray:
    """(n, n, n, 3) node positions, centred on the origin, z slowest (the field's (nz, ny, nx) order)."""
    a = (np.arange(n) - (n - 1) / 2) * cell
    z, y, x = np.meshgrid(a, a, a, indexing="ij")
    return np.stack([x, y, z], -1)


def _box(p: np.ndarray, half: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Exact signed distance to a box of half-extents ``half`` rotated by ``rot`` (float64)."""
    q = np.abs(p @ rot) - half
    out = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return out + np.minimum(q.max(-1), 0.0)


def _rot(deg_y: float, deg_x: float) -> np.ndarray:
    a, b = np.radians(deg_y), np.radians(deg_x)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    return ry @ rx


def _trilinear(v: np.ndarray, cell: float, q: np.ndarray) -> np.ndarray:
    """The field's trilinear interpolant at points ``q`` (..., 3), as field.h samples it (float64 here)."""
    n = v.shape[0]
    g = q / cell + (n - 1) / 2
    i0 = np.clip(np.floor(g).astype(int), 0, n - 2)
    f = g - i0
    out = np.zeros(q.shape[:-1])
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                w = (
                    (f[..., 0] if dx else 1 - f[..., 0])
                    * (f[..., 1] if dy else 1 - f[..., 1])
                    * (f[..., 2] if dz else 1 - f[..., 2])
                )
                out += w * v[i0[..., 2] + dz, i0[..., 1] + dy, i0[..., 0] + dx]
    return out


@pytest.mark.parametrize("s", [0.5, 0.9, 1.0])
@pytest.mark.parametrize("tilt", [(0.0, 0.0), (30.0, 0.0), (23.0, 41.0)])
def test_a_plate_the_field_lost_comes_back_within_the_shell(tilt, s):
    """Lines through the plate's middle along its normal: where the interpolant stays above zero on a line,
    a ray along it passes through the plate. Before: most lines pass; after: none, and the zero is within the
    shell of the plate."""
    cell, t = 0.1, 0.004  # the plate 1/25 of a cell thick
    p = _grid(24, cell)
    rot = _rot(*tilt)
    v = _box(p, np.array([0.8, 0.8, t / 2]), rot).astype(np.float32)
    rng = np.random.default_rng(7)
    uv = rng.uniform(-0.6, 0.6, (400, 2))
    w = np.linspace(-2 * cell, 2 * cell, 161)
    local = np.concatenate(
        [np.repeat(uv[:, None], w.size, 1), np.broadcast_to(w[None, :, None], (400, w.size, 1))], -1
    )
    lines = local @ rot.T  # plate frame to the grid's

    def crossing(field):
        """Per line: the |w| of the first sample where the interpolant is <= 0 (inf where none)."""
        f = _trilinear(field, cell, lines)
        return np.where(f <= 0, np.abs(w)[None, :], np.inf).min(1)

    before = np.isfinite(crossing(v)).mean()
    assert before < 0.5, "the sampled field has lost most of the plate"
    out, info = thicken(v, cell, s)
    assert info["thin_nodes"] > 0 and info["shell"] == pytest.approx(s * cell)
    assert (out <= v).all(), "the shell only ever lowers a distance: a lower bound stays one"
    assert (v - out).max() <= np.float32(s * cell) * (1 + 1e-6)
    after = crossing(out)
    # from sqrt(3)/2 cell on the interpolant's overshoot is covered everywhere; a thinner shell leaves a few
    # lines through (measured at 0.5: none at two tilts, 2 of 400 at (23, 41))
    need = 1.0 if s >= np.sqrt(3) / 2 else 0.98
    met = float(np.isfinite(after).mean())
    assert met >= need, f"{before:.2f} of the lines meet the plate before, {met:.4f} after"
    assert after[np.isfinite(after)].max() <= s * cell + t / 2 + 1e-9, (
        "the surface within the shell of the plate"
    )


def test_thick_parts_keep_their_distances_bit_for_bit():
    cell = 0.1
    p = _grid(24, cell)
    v = _box(p, np.array([0.6, 0.4, 0.3]), _rot(17.0, 9.0)).astype(np.float32)
    out, info = thicken(v, cell, 1.0)
    assert info["thin_nodes"] == 0
    assert out is v


def test_only_the_thin_part_of_a_mixed_field_moves():
    """A thick block and, apart from it, a lost sheet: the block's nodes are untouched."""
    cell = 0.1
    p = _grid(32, cell)
    block = _box(p - [-0.8, 0.0, 0.0], np.array([0.4, 0.4, 0.4]), np.eye(3))
    sheet = _box(p - [0.9, 0.0, 0.0], np.array([0.003, 0.6, 0.6]), np.eye(3))
    v = np.minimum(block, sheet).astype(np.float32)
    out, info = thicken(v, cell, 0.5)
    moved = out != v
    assert info["thin_nodes"] == int(moved.sum()) > 0
    assert not moved[p[..., 0] < 0.2].any()
    assert (out[p[..., 0] > 0.5] <= 0).any()


def test_lost_nodes_count_the_lost_part_alone():
    """clsdf.thin.lost_nodes, which decides whether a field is whole (Field.whole, the mesh band of
    kernels/include/march.h): a block is whole at any tilt, a sheet 0.03 cell thick beside it is not, and a
    sheet 0.3 cell thick that nodes fall into is whole again."""
    cell = 0.1
    p = _grid(32, cell)
    for tilt in (0.0, 17.0, 41.0):
        block = _box(p - [-0.8, 0.0, 0.0], np.array([0.4, 0.4, 0.4]), _rot(tilt, 9.0))
        assert lost_nodes(block.astype(np.float32), cell) == 0
        for half, lost in ((0.0015, True), (0.15, False)):  # sheets 0.03 and 3 cells thick
            sheet = _box(p - [0.9, 0.0, 0.0], np.array([half, 0.6, 0.6]), _rot(tilt, 0.0))
            n = lost_nodes(np.minimum(block, sheet).astype(np.float32), cell)
            assert (n > 0) == lost, (tilt, half, n)


def test_bricks_count_lost_parts_as_dense_does_or_more(device):
    """A brick field's count (clsdf.bricks.lost_nodes, one brick layer at a time) against its dense twin's:
    equal on the teapot at 64 nodes (1 node) and the dragon at 96 (0: whole); on the man at 64 the codes'
    rounding toward zero reads a few nodes as lost that dense does not (19 against 3), never the other way."""
    from clsdf import fieldcache

    assets = REPO / "scenes" / "assets"
    for mesh, res in (("teapot.ply", 64), ("dragon.ply", 96), ("man.ply", 64)):
        dense = fieldcache.get_field(assets / mesh, resolution=res, device=device)
        bricks = fieldcache.get_field(assets / mesh, resolution=res, storage="bricks", device=device)
        from clsdf.bricks import lost_nodes as brick_lost

        nd, nb = lost_nodes(dense.values, dense.cell), brick_lost(bricks)
        assert nd == dense.lost_nodes and nb == bricks.lost_nodes
        assert nb >= nd and (nb == 0) == (nd == 0), (mesh, nd, nb)
        if mesh != "man.ply":
            assert nb == nd, (mesh, nd, nb)
        assert dense.whole == bricks.whole == (nd == 0)


def test_off_is_the_identity():
    v = np.linspace(-1, 1, 8**3, dtype=np.float32).reshape(8, 8, 8)
    out, info = thicken(v, 0.1, 0.0)
    assert out is v and info["thin_nodes"] == 0
    assert not thin_nodes(v, 0.1, 0.0).any()


_SCENE = (
    "[camera]\nposition = [0, 1, 5]\ntarget = [0, 0, 0]\n[materials.m]\ncolor = [0.8, 0.8, 0.8]\n"
    '[[objects]]\nmaterial = "m"\nmesh = "{mesh}"\nfield = {field}\n'
)


@pytest.mark.parametrize(
    ("field", "needle"),
    [
        ("{ thin = -1 }", "objects[0].field.thin"),
        ("{ thin = 5 }", "objects[0].field.thin"),
        ('{ thin = "a" }', "objects[0].field.thin"),
        ('{ thin = 1, storage = "bricks" }', 'storage = "dense"'),
    ],
)
def test_bad_thin_is_one_line_naming_the_key(tmp_path, field, needle):
    from clsdf.scene import Scene, SceneError

    mesh = REPO / "scenes" / "assets" / "knot.ply"
    with pytest.raises(SceneError) as e:
        Scene.loads(_SCENE.format(mesh=mesh, field=field), tmp_path / "s.toml")
    msg = str(e.value)
    assert needle in msg and "\n" not in msg.strip(), msg


def test_the_shell_is_baked_into_the_cached_field(tmp_path, monkeypatch, device):
    """``field.thin`` reaches the bake through the scene and the cache: a plate 1/20 of a cell thick is lost
    without it and seen with it, and the two are separate cache entries (thin 0 keeps the old entry's name)."""
    import trimesh

    from clsdf import fieldcache
    from clsdf.scene import Scene

    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))
    plate = tmp_path / "plate.ply"
    trimesh.creation.box(extents=[2.0, 2.0, 0.01]).export(plate)
    fields = {}
    for thin in (0.0, 0.9):
        sc = Scene.loads(
            _SCENE.format(mesh=plate, field=f"{{ resolution = 12, thin = {thin} }}"), tmp_path / "s.toml"
        )
        m = sc.objects[0].mesh
        assert m.thin == thin
        rep = {}
        fields[thin] = fieldcache.get_field(
            m.path, resolution=m.resolution, thin=m.thin, device=device, report=rep
        )
        assert rep["baked"]
    off, on = fields[0.0], fields[0.9]
    assert "thin" not in off.settings and on.settings["thin"] == 0.9
    assert off.info["thin_nodes"] == 0 < on.info["thin_nodes"]
    # the plate is lost without the shell and whole with it (WHOLE_SHELL = sqrt(3)/2 cell: 0.9 is above it)
    assert off.lost_nodes > 0 and not off.whole
    assert on.whole and 0.9 >= WHOLE_SHELL
    assert (off.values > 0).mean() > 0.99 and (on.values <= 0).any()
    again = fieldcache.get_field(plate, resolution=12, thin=0.9, device=device, report=(rep := {}))
    assert not rep["baked"] and np.array_equal(again.values, on.values)
