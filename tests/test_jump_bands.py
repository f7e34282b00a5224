"""docs/jump_bands.py: Bad-2 by distance from the nearest disparity jump."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bands():
    sys.path.insert(0, str(ROOT / "docs"))  # the script imports its sibling motorcycle_vs_sgbm
    try:
        spec = importlib.util.spec_from_file_location("jump_bands", ROOT / "docs" / "jump_bands.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path.remove(str(ROOT / "docs"))
    return mod


def _step(h=30, w=120, x0=60):
    """A nearer surface (40 px) right of column x0 over a far one (10 px)."""
    gt = np.full((h, w), 10.0, np.float32)
    gt[:, x0:] = 40.0
    return gt


def test_bands_split_the_visible_pixels_by_distance_from_the_jump(bands):
    gt = _step()
    counts = bands.band_counts(gt, gt)  # an exact prediction
    occ = bands.occluded(gt)
    assert counts[:, 0].sum() == (~occ).sum()  # every visible pixel in exactly one band
    assert counts[:, 1].sum() == 0
    # wrong by 5 px on the columns 12-17 px right of the jump (the visible nearer surface;
    # the background left of it is hidden in the right view from column 30 on)
    assert occ[:, 30:60].all() and not occ[:, 60:].any()
    pred = gt.copy()
    pred[:, 60 + 12:60 + 18] += 5.0
    counts = bands.band_counts(pred, gt)
    i = [k for k, (lo, hi) in enumerate(bands.BANDS) if lo == 10][0]
    assert counts[i, 1] == 30 * 6 and counts[:, 1].sum() == 30 * 6
    dist = bands.band_of(gt)
    assert dist[0, 59] == 0 and dist[0, 60] == 0 and dist[0, 50] == 9


def test_occluded_and_unknown_pixels_are_not_scored(bands):
    gt = _step()
    pred = gt + 10.0  # wrong everywhere
    keep = np.ones(gt.shape, bool)
    keep[:, :20] = False
    counts = bands.band_counts(pred, gt, keep)
    occ = bands.occluded(gt)
    assert counts[:, 1].sum() == (keep & ~occ).sum()
    unknown = gt.copy()
    unknown[:, :20] = np.inf
    np.testing.assert_array_equal(bands.band_counts(pred, unknown), counts)


def test_a_pair_without_jumps_is_all_far(bands):
    gt = np.full((20, 40), 5.0, np.float32)
    counts = bands.band_counts(gt + 3.0, gt)
    assert counts[-1, 0] == counts[:, 0].sum() > 0 and counts[-1, 1] == counts[-1, 0]
