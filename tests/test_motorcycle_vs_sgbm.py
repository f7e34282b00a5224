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
