"""clsdf.metrics on tiny arrays whose answers are worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clsdf import metrics


def test_depth_error_units():
    # 2x2: one miss in the test, one miss in the reference, two pixels hit by both.
    depth = np.array([[2.0, -1.0], [4.5, 3.0]])
    ref = np.array([[2.1, 1.0], [4.0, -1.0]])
    m = metrics.depth_error(depth, ref, footprint=0.01, cell=0.25)
    # Both hit at (0,0): |2.0-2.1| = 0.1 and (1,0): 0.5. Footprints: 0.1/(0.01*2.1), 0.5/(0.01*4.0).
    px = sorted([0.1 / 0.021, 0.5 / 0.04])
    assert m["depth_abs_median"] == pytest.approx(0.3)
    assert m["depth_abs_max"] == pytest.approx(0.5)
    assert m["depth_px_median"] == pytest.approx((px[0] + px[1]) / 2)
    assert m["depth_px_max"] == pytest.approx(12.5)
    # numpy's linear quantile at 0.99 of two values: a + 0.99 (b - a).
    assert m["depth_px_p99"] == pytest.approx(px[0] + 0.99 * (px[1] - px[0]))
    assert m["depth_cell_max"] == pytest.approx(2.0)
    assert "depth_cell_max" not in metrics.depth_error(depth, ref, 0.01)


def test_depth_error_no_common_hit_is_nan():
    m = metrics.depth_error(np.full((2, 2), -1.0), np.ones((2, 2)), 0.01)
    assert math.isnan(m["depth_px_median"])


def test_normal_error_degrees():
    n = np.zeros((1, 3, 3))
    r = np.zeros((1, 3, 3))
    n[0, 0] = [0, 0, 1]
    r[0, 0] = [0, 0, 1]  # 0 degrees
    n[0, 1] = [1, 0, 0]
    r[0, 1] = [0, 1, 0]  # 90 degrees
    a = math.radians(1e-4)  # tiny angles are where arccos(dot) loses everything; atan2 does not
    n[0, 2] = [math.sin(a), 0, math.cos(a)]
    r[0, 2] = [0, 0, 1]
    m = metrics.normal_error(n, r, np.ones((1, 3), bool))
    assert m["normal_deg_max"] == pytest.approx(90.0)
    assert m["normal_deg_median"] == pytest.approx(1e-4, rel=1e-6)
    only_first = metrics.normal_error(n, r, np.array([[True, False, False]]))
    assert only_first["normal_deg_max"] == 0.0


def test_id_and_silhouette_rates():
    depth = np.array([[1.0, 1.0, -1.0, 1.0]])
    ref = np.array([[1.0, 1.0, 1.0, -1.0]])
    ids = np.array([[3, 4, 255, 1]], np.uint8)
    rids = np.array([[3, 5, 2, 255]], np.uint8)
    # Both hit at pixels 0 and 1; pixel 1 differs: 1/2. Hit/miss differs at pixels 2 and 3: 2/4.
    assert metrics.id_mismatch(ids, rids, depth, ref) == 0.5
    assert metrics.silhouette_error(depth, ref) == 0.5
    assert metrics.silhouette_error(ref, ref) == 0.0
    assert metrics.silhouette_error(np.array([[np.nan]]), np.array([[-1.0]])) == 0.0  # NaN is a miss


def test_step_histogram():
    steps = np.array([[0, 1, 2, 3], [3, 3, 7, 8]], np.uint16)
    h = metrics.step_histogram(steps, bins=4, max_steps=8)
    assert h["edges"] == [0.0, 2.0, 4.0, 6.0, 8.0]
    assert h["counts"] == [2, 4, 0, 2]  # [0,2) [2,4) [4,6) [6,8]
    assert h["mean"] == pytest.approx(27 / 8)
    assert h["max"] == 8


def test_psnr():
    a = np.zeros((2, 2, 3))
    b = a.copy()
    b[0, 0, 0] = 0.5  # MSE = 0.25 / 12
    assert metrics.psnr(b, a) == pytest.approx(10 * math.log10(12 / 0.25))
    assert metrics.psnr(a, a) == math.inf
    with pytest.raises(ValueError):
        metrics.psnr(a, np.zeros((2, 3, 3)))


def test_flip_zero_for_equal_and_grows_with_difference():
    rng = np.random.default_rng(1)
    a = rng.random((16, 16, 3)).astype(np.float32)
    mean, err = metrics.flip(a, a)
    assert mean == 0.0 and err.shape == (16, 16) and not err.any()
    small = np.clip(a + 0.02, 0, 1)
    large = np.clip(a + 0.3, 0, 1)
    assert 0.0 < metrics.flip(small, a)[0] < metrics.flip(large, a)[0] <= 1.0


def test_geometry_metrics_normals_only_where_ids_agree():
    depth = np.array([[1.0, 1.0]])
    ref = np.array([[1.0, 1.0]])
    n = np.array([[[0, 0, 1], [1, 0, 0]]], np.float64)
    rn = np.array([[[0, 0, 1], [0, 0, 1]]], np.float64)
    ids = np.array([[0, 1]])
    rids = np.array([[0, 2]])
    m = metrics.geometry_metrics(
        {"depth": depth, "normal": n, "id": ids}, {"depth": ref, "normal": rn, "id": rids}, footprint=0.01
    )
    assert m["normal_deg_max"] == 0.0  # the 90-degree pixel is an ID mismatch, counted there
    assert m["id_mismatch"] == 0.5
    assert m["hits"] == 2 and m["ref_hits"] == 2


def test_heatmap_range():
    e = np.array([[0.0, 0.5, 1.0, 2.0]])
    h = metrics.heatmap(e, vmax=1.0)
    assert h.shape == (1, 4, 3)
    assert np.all(h[0, 0] == 0) and np.allclose(h[0, 2], 1) and np.allclose(h[0, 3], 1)
    assert 0 < h[0, 1, 0] <= 1 and h[0, 1, 2] == 0
