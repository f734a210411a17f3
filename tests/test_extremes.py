"""Numerical stability at the extremes (issue 8): each case of ``perf/extremes.py`` rendered on the real
device and its measured figures checked against the renderer's stated tolerances.

The contract being checked, from trace.cl: a ray hits when its distance is below hit_epsilon (0.5) pixel
footprints at its t, and a ray out of steps keeps its best candidate if that is below fallback_epsilon (8).
So ``surface_px`` (the exact float64 distance from a rendered hit point to the true surface, in footprints)
must stay below 0.5 for rays that did not run out of steps and below 8 for any ray; mesh fields add their
interpolation bound (sqrt(3)/2 cell). Every case also counts NaN/Inf over every AOV and the colour of every
frame it rendered: that count must be 0.
"""

from __future__ import annotations

import math

import pytest

from perf import extremes as ex

HIT = 0.5 + 0.02  # hit_epsilon plus float32 rounding of t (measured maxima: 0.4999 to 0.5102)
FALLBACK = 8.0 + 0.02


@pytest.fixture(autouse=True)
def _empty_cache(tmp_path, monkeypatch):
    """Mesh bakes go to a temporary field cache, never the user's."""
    monkeypatch.setenv("CLSDF_CACHE", str(tmp_path / "cache"))


def _finite(r: dict) -> None:
    assert r["frames"] > 0
    assert r["nonfinite"] == 0, f"{r['nonfinite']} NaN/Inf values in the AOVs"


def test_large_coordinates(device):
    """Translated by 1e3 to 1e12 from a scene file and by 1e7 through the API: camera-relative float64
    placement makes the kernels see the same numbers, so the images are equal (PSNR >= 50 dB stated); depths
    move by what float64 rounds the positions to at that offset, but at silhouette pixels that flip (at most
    0.5 % of pixels stated)."""
    r = ex.case_large_coordinates(device)
    _finite(r)
    assert r["error"] >= ex.PSNR_SAME
    for off in ("1e+07", "1e+09", "1e+12"):
        assert r[f"psnr_{off}"] >= ex.PSNR_SAME, (off, r[f"psnr_{off}"])
    assert r["depth_moved"] <= 0.005, r["depth_moved"]
    assert "1e+15" in r["loader_1e16"]  # the loader's documented position limit, as a one-line error


def test_scale(device):
    """The scene at 1e-4 and 1e4 times its size with its scene-unit settings scaled: the same image but at
    silhouette pixels whose refinement decision flips on float rounding (measured: 6 of 1536 pixels at one of
    the two scales, PSNR 38.8 dB; refinement off, none). Stated: at most 0.5 % moved, PSNR >= 35 dB."""
    r = ex.case_scale(device)
    _finite(r)
    assert r["error"] >= 35.0
    assert r["moved"] <= 0.005, r["moved"]
    assert r["depth_rel_max"] <= 1e-5


def test_scale_mixed(device):
    """A 1e-4 sphere and a 1e4 box in one frame: both rendered, every hit within the hit tolerance."""
    r = ex.case_scale_mixed(device)
    _finite(r)
    assert r["holes"] == 0.0
    assert r["error"] <= HIT
    assert r["sphere_px_rendered"] >= r["sphere_px"] > 0
    assert r["box_px_rendered"] > 0.9 * r["box_px"]


def test_fields_8_and_256(device):
    """Box mesh fields of 8^3 and 256^3 nodes: no holes, hits within the hit tolerance plus the trilinear
    bound."""
    r = ex.case_fields_8_256(device)
    _finite(r)
    for res in (8, 256):
        assert r[f"holes_{res}"] == 0.0
        assert r[f"beyond_bound_px_max_{res}"] <= HIT
    assert r["surface_px_max_256"] <= HIT + 0.05  # a cell of 0.008 adds at most 0.05 footprints here


def test_grazing_plane(device):
    """A camera 1e-3 above a plane: no holes or speckle at any step budget; hits past the horizon (rays out of
    steps keeping their best candidate) stay within the fallback tolerance, in a band that narrows as the
    budget grows (measured: 8.3, 3 and 1 rows at 64, 250 and 2000 steps)."""
    r = ex.case_grazing_plane(device)
    _finite(r)
    for steps in (64, 250, 2000):
        assert r[f"holes_{steps}"] == 0.0
        assert r[f"speckle_{steps}"] == 0
        assert r[f"surface_px_max_{steps}"] <= FALLBACK
        assert r[f"band_rows_{steps}"] <= 9
    assert r["band_rows_2000"] < r["band_rows_250"] < r["band_rows_64"]
    assert r["surface_px_max_2000"] <= HIT  # with enough steps no ray needs the fallback


def test_grazing_box(device):
    """A long thin box seen along its length: with the fallback no holes (the price: a halo within 8
    footprints); without it, every hit is exact and the holes are what it costs (measured 4 %)."""
    r = ex.case_grazing_box(device)
    _finite(r)
    assert r["holes_250_fb8"] == 0.0 and r["holes_2000_fb8"] == 0.0
    assert r["surface_px_max_250_fb8"] <= FALLBACK
    assert r["surface_px_max_250_fb0"] <= HIT
    assert 0.0 < r["holes_250_fb0"] < 0.1
    assert r["halo_2000_fb8"] < r["halo_250_fb8"]
    assert all(r[k] == 0 for k in r if k.startswith("speckle_"))


def test_thin_mesh(device):
    """A plate 0.02 thick: whole at cells up to 5.9x its thickness; at 11x it vanishes whole (a limit of
    sampled fields, recorded in the table), never in speckles. With ``field.thin`` (a 0.9-cell shell,
    clsdf/thin.py) it stays whole at cells 11 to 100 times its thickness, its hits within the shell and the
    interpolation bound of the plate (0.9 + sqrt(3)/2 cells)."""
    r = ex.case_thin_mesh(device)
    _finite(r)
    for res in (24, 64):
        assert r[f"missing_{res}"] <= 0.01
        assert r[f"beyond_bound_px_max_{res}"] <= HIT
    assert r["missing_16"] in (0.0, 1.0) or r["missing_16"] < 0.01
    for res in (8, 12, 16, 24):
        assert r[f"missing_{res}_thin"] <= 0.01, res
        assert r[f"depth_cells_p99_{res}_thin"] <= ex.THIN_SHELL + math.sqrt(3) / 2, res


def test_touching_overlapping(device):
    """Overlapping and nearly touching spheres on a floor: every ID names a surface within 1 footprint of the
    hit point; no holes."""
    r = ex.case_touching_overlapping(device)
    _finite(r)
    assert r["error"] == 0.0
    assert r["holes"] == 0.0
    assert r["surface_px_max"] <= HIT
    assert r["id_differs_from_nearest"] <= 0.03  # only where a silhouette's tolerance overlaps another object


def test_camera_inside_and_on_surfaces(device):
    """Inside a solid: every pixel a hit at 0 in one step. Inside a hollow box: every pixel a hit within the
    tolerance. On a surface: a hit at 0 everywhere (the distance is 0 at the eye)."""
    r = ex.case_camera_inside(device)
    _finite(r)
    assert r["solid_hit_fraction"] == 1.0 and r["solid_depth_max"] == 0.0 and r["solid_steps_max"] == 1
    assert r["hollow_hit_fraction"] == 1.0 and r["hollow_surface_px_max"] <= HIT
    for side in ("surface_out", "surface_in"):
        assert r[f"{side}_depth_max"] == 0.0
        assert r[f"{side}_steps_max"] <= 2, "a camera on a surface must not spin through every step"


def test_far_plane(device):
    """The far plane just before, just after and beyond the nearest surface: no hit beyond it, none missing
    before it (the hit tolerance may keep a surface less than a footprint behind it)."""
    r = ex.case_far_plane(device)
    _finite(r)
    for far in ("3.999", "4.001", "5"):
        assert r[f"holes_{far}"] == 0.0
        assert r[f"beyond_{far}"] <= 0.03
        assert r[f"depth_max_{far}"] <= float(far)
        assert r[f"surface_px_max_{far}"] <= HIT
    # No pixel's ray meets the sphere before 4.0026 (the nearest point, at 4, lies between rays): at far =
    # 4.001 a hit is one kept within the hit tolerance, which a march that lands on the surface (the start
    # pass's, trace.start_tile) does not need; none is missing (holes above).
    assert r["hits_3.999"] == 0 and r["hits_5"] > 0


def test_light_inside_object(device):
    """A light inside a solid sphere: the floor gets no direct light (shadow 0) and equals the unlit frame."""
    r = ex.case_light_inside(device)
    _finite(r)
    assert r["floor_px"] > 0
    assert r["shadow_max"] == 0.0
    assert r["error"] <= 1e-6


@pytest.fixture(scope="module")
def half_limits(device, tmp_path_factory):
    """One run of the half-precision case for the two tests below (bakes go to a temporary cache)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("CLSDF_CACHE", str(tmp_path_factory.mktemp("cache")))
    try:
        yield ex.case_half_limits(device)
    finally:
        mp.undo()


def test_half_precision_limits(half_limits):
    """Distances beyond half's 65504 clamp (rounded toward zero, still a bound) and render like float."""
    r = half_limits
    _finite(r)
    assert r["field_absmax_half"] == 65504.0 and r["field_absmax_float"] > 65504.0
    assert r["hit_mismatch"] == 0.0
    assert r["error"] <= 1.0


def test_tiny_meshes(half_limits):
    """A mesh 2e-8 across: in float its field is true (no hits where there is no surface); in half, where
    every distance would round to zero, the bake refuses with a one-line error that names the way out."""
    tiny = half_limits["tiny_float"]
    assert isinstance(tiny, dict), tiny
    assert tiny["holes"] == 0.0 and tiny["spurious"] <= 0.02 and tiny["zero_nodes"] < 0.2
    msg = half_limits["tiny_half"]
    assert isinstance(msg, str) and "precision 'half'" in msg and "'float'" in msg and "\n" not in msg


def test_image_sizes(device):
    """1x1, 7x5, 33x17 (no multiple of the tile or packet) and 4096x2160 (depth): right shapes, no holes,
    every hit within the tolerance."""
    r = ex.case_sizes(device)
    _finite(r)
    for size in ("1x1", "7x5", "33x17", "4096x2160"):
        s = r[size]
        assert s["shape_ok"] and s["holes"] == 0.0, size
        assert s["surface_px_max"] <= HIT, size


def test_object_counts(device):
    """0, 1, 255, 256 and 1000 spheres: 8-bit IDs to 255 objects, 16-bit from 256; every visible sphere
    seen with its own ID, misses ID_NONE, no holes."""
    r = ex.case_object_counts(device)
    _finite(r)
    for n in (0, 1, 255, 256, 1000):
        c = r[str(n)]
        assert c["id_bits"] == (8 if n <= 255 else 16)
        assert c["id_dtype"] == ("uint8" if n <= 255 else "uint16")
        assert c["ids_seen"] == n and c["misses_are_none"]
        assert c["holes"] == 0.0 and c["id_mismatch"] == 0.0
        assert c["surface_px_max"] <= HIT


def test_cross_device(device):
    """The same frame on PoCL's default work-group method and with POCL_WORK_GROUP_METHOD=cbs (each in its
    own process: PoCL reads it when it loads): equal within float noise. Oclgrind against PoCL is
    test_feature_sets_clean_under_oclgrind (perf.extremes runs both here)."""
    if not device.profile.is_pocl:
        pytest.skip("the work-group method is a PoCL setting")
    r = ex.case_cross_device(device, oclgrind=False)
    assert r["nonfinite"] == 0
    assert "cbs" in r, r.get("cbs_error")
    assert r["cbs"]["psnr"] >= 60.0 and r["cbs"]["depth"] <= 1e-4 and r["cbs"]["id_mismatch"] == 0.0


def test_soak_short(device):
    """50 frames with two mesh instances moving (perf/soak.py --quick): the device pool holds the same bytes
    every frame, the Python heap does not grow, and RSS stays within a few MiB (allocator settling)."""
    from perf import soak

    r = soak.soak(50, device=device)
    assert r["pool_bytes_min"] == r["pool_bytes_max"] == r["pool_bytes_first"] > 0
    assert r["py_objects_growth"] <= 50
    assert r["rss_growth"] <= 16 * 2**20
    assert r["ids_last_frame"][:4] == [0, 1, 2, 3]  # both moving instances still in view


def _feature_scene(on: bool):
    """All features on (mesh and analytic objects, SSS, a light with shadows, AO, TAA, motion blur, tetra
    normals, relaxation, tile culling) or all off (one analytic sphere, nothing else)."""
    from clsdf.scene import Scene
    from tests.conftest import REPO

    if not on:
        return Scene.from_dict(
            {
                "camera": {"position": [0, 0, 5], "target": [0, 0, 0], "resolution": [5, 3]},
                "materials": {"m": {"color": [0.8, 0.8, 0.8]}},
                "objects": [{"shape": {"sphere": {"radius": 1.0}}, "material": "m"}],
                "settings": {"ao": {"enabled": 0}, "shadow": {"enabled": 0}},
            }
        )
    tetra = str(REPO / "tests" / "data" / "scenes" / "assets" / "tetra.obj")
    return Scene.from_dict(
        {
            "camera": {"position": [0, 1, 5], "target": [0, 0, 0], "resolution": [5, 3]},
            "lights": [{"position": [2, 4, 3], "radius": 0.2}],
            "materials": {
                "m": {"color": [0.8, 0.8, 0.8]},
                "jade": {"color": [0.3, 0.8, 0.4], "sss": {"color": [1, 1, 1], "density": 1.5}},
            },
            "objects": [
                {"shape": {"plane": {"normal": [0, 1, 0], "offset": -1.0}}, "material": "m"},
                {
                    "shape": {
                        "op": "smooth_union",
                        "k": 0.2,
                        "a": {"sphere": {"radius": 0.6}},
                        "b": {"box": {"size": [0.8, 0.8, 0.8]}},
                    },
                    "position": [-0.8, 0, 0],
                    "material": "jade",
                },
                {
                    "mesh": tetra,
                    "field": {"resolution": 8},
                    "position": [0.9, 0, 0],
                    "scale": 0.5,
                    "material": "m",
                },
            ],
            "settings": {
                "taa": {"enabled": 1},
                "motion_blur": {"enabled": 1},
                "trace": {"normal": "tetra", "relax": 1.5},
                "accel": {"level": "culled"},
            },
        }
    )


@pytest.mark.oclgrind
@pytest.mark.parametrize("on", [True, False], ids=["all_on", "all_off"])
def test_feature_sets_clean_under_oclgrind(capfd, device, on):
    """Every stage of a 5x3 frame, with the all-on and all-off feature sets, in the GPU form (packet 1): no
    invalid access or data race (Oclgrind), no NaN/Inf, and the same G-buffer as PoCL."""
    import numpy as np

    from clsdf.render import Renderer
    from tests.conftest import assert_oclgrind_clean, oclgrind_device

    sc = _feature_scene(on)
    ref = Renderer(sc, device=device).render()  # also bakes the mesh into the (temporary) cache on PoCL
    dev = oclgrind_device(1)
    capfd.readouterr()
    f = Renderer(sc, device=dev).render()
    dev.queue.finish()
    assert_oclgrind_clean(capfd.readouterr().err)
    assert ex.nonfinite(f) == 0 and ex.nonfinite(ref) == 0
    assert np.array_equal(f.aovs["id"], ref.aovs["id"])
    assert np.allclose(f.aovs["depth"], ref.aovs["depth"], rtol=1e-4, atol=1e-5)
