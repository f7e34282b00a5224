"""docs/motorcycle_vs_sgbm.py: the hole filling SGBM is scored with."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("motorcycle_vs_sgbm", ROOT / "docs" / "motorcycle_vs_sgbm.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_fill_left_takes_the_nearest_valid_pixel_to_the_left(script):
    n = np.nan
    d = np.array([[n, 1, n, n, 4, n],
                  [n, n, n, n, n, n],
                  [2, n, 3, n, n, n]], np.float32)
    zero = script.fill_left(d)
    np.testing.assert_array_equal(zero, [[0, 1, 1, 1, 4, 4], [0] * 6, [2, 2, 3, 3, 3, 3]])
    right = script.fill_left(d, "right")
    np.testing.assert_array_equal(right, [[1, 1, 1, 1, 4, 4], [0] * 6, [2, 2, 3, 3, 3, 3]])
    assert np.isnan(d[0, 0])  # the input is left as it was
    with pytest.raises(ValueError, match="row_start"):
        script.fill_left(d, "left")


def test_sgbm_grid_names_real_modes(script):
    import cv2

    assert {m for m, _, _ in script.SGBM_GRID} == set(script.SGBM_MODES)
    assert script.SGBM_MODES["3WAY"] == cv2.STEREO_SGBM_MODE_SGBM_3WAY


def test_occluded_marks_what_a_nearer_surface_hides_in_the_right_view(script):
    """A frontal square at 6 px on a 2 px background: the background just left of the
    square is hidden in the right view (the square moved 4 px further left there), and
    the left edge band whose match leaves the image is occluded too."""
    gt = np.full((12, 30), 2.0)
    gt[3:9, 15:21] = 6.0
    occ = script.occluded(gt)
    assert occ[:, :2].all() and not occ[:, 2:11].any()  # x - d < 0 for x < 2
    assert occ[3:9, 11:15].all() and not occ[:3, 11:15].any()  # hidden by the square, rows 3..8 only
    assert not occ[3:9, 15:21].any() and not occ[:, 21:].any()  # the square and the background behind it
    gt[0, 5] = np.nan
    assert not script.occluded(gt)[0, 5]  # no ground truth: not a scored pixel
    edges = script.near_edges(gt, radius=1)
    assert edges[5, 13:16].all() and edges[5, 20:23].all() and not edges[5, 25:].any()


def test_region_rows_cover_every_scored_pixel(script):
    rng = np.random.default_rng(0)
    gt = np.full((20, 40), 3.0)
    gt[5:15, 20:30] = 9.0
    gt[0, :5] = np.inf
    known = np.isfinite(gt)
    pred = np.where(known, gt, 0) + rng.normal(0, 1.5, gt.shape)
    rows = script.region_rows(pred, gt)
    assert abs(sum(r[1] for r in rows) - 100) < 1e-9
    total_bad = 100 * (np.abs(pred - np.where(known, gt, 0))[known] > 2).mean()
    assert abs(sum(r[4] for r in rows) - total_bad) < 1e-9
