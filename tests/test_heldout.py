"""The held-out synthetic sets: never a training run's scenes, scored by pooled pixels."""

import importlib
import pkgutil

import numpy as np
import pytest

import train.configs
from train import heldout


def _train_seeds():
    out = {}
    for m in pkgutil.iter_modules(train.configs.__path__):
        if m.name != "base":
            cfg = importlib.import_module("train.configs." + m.name).CONFIG
            out[cfg.name] = cfg.seed
    return out


def test_no_held_out_seed_is_a_training_seed():
    seeds = _train_seeds()
    assert len(seeds) >= 16
    used = {s for spec in heldout.SETS.values() for s in spec.seeds}
    assert not used & set(seeds.values()), {n: s for n, s in seeds.items() if s in used}
    # each run validates on seed + 1: the sets named after runs are those validation seeds
    assert seeds["tiny-wide-settle"] + 1 in heldout.SETS["floor-256"].seeds
    assert seeds["tiny-wide-mix"] + 1 in heldout.SETS["mix-256"].seeds
    assert seeds["tiny-wide-big"] + 1 in heldout.SETS["mix-320"].seeds


def test_sets_are_what_they_say():
    spec = heldout.HeldOut("real", (7, 8), (2, 1), (64, 128), 30.0)
    got = list(heldout.pairs(spec))
    assert spec.n == 3 and len(got) == 3
    left, right, gt, valid = got[0]
    assert left.shape == right.shape == (64, 128, 3) and left.dtype == np.uint8
    assert gt.shape == valid.shape == (64, 128) and set(np.unique(valid)) <= {0, 1}
    valid = valid > 0
    assert 0 <= gt[valid].min() and gt[valid].max() <= 30.0
    # deterministic: the same seed gives the same pair
    again = next(heldout.pairs(spec))
    assert np.array_equal(again[0], left) and np.array_equal(again[2], gt)


class _Offset:
    """A stand-in model: the ground truth plus a known error on a known share of pixels."""

    def __init__(self, spec, big, small=0.5):
        self.gts = [p[2] for p in heldout.pairs(spec)]
        self.big, self.small = big, small

    def predict(self, left, right, iters):
        gt = np.nan_to_num(self.gts.pop(0))
        err = np.full(gt.shape, self.small)
        err[:, : gt.shape[1] // 4] = self.big  # the left quarter off by `big`
        return gt + err


def test_score_pools_pixels():
    spec = heldout.HeldOut("real", (11,), (2,), (64, 128), 30.0)
    masks = [np.asarray(v, bool) & np.isfinite(g) & (g < 192) for _, _, g, v in heldout.pairs(spec)]
    share = sum(m[:, :32].sum() for m in masks) / sum(m.sum() for m in masks)
    epe, bad = heldout.score(_Offset(spec, big=3.0), spec)
    assert epe == pytest.approx(3.0 * share + 0.5 * (1 - share), rel=1e-9)
    assert bad == pytest.approx(100.0 * share, rel=1e-9)
    epe, bad = heldout.score(_Offset(spec, big=2.0), spec)  # exactly 2 px is not bad
    assert bad == 0.0 and epe == pytest.approx(2.0 * share + 0.5 * (1 - share), rel=1e-9)


def test_dense_scoring_counts_the_occluded_pixels_too():
    spec = heldout.HeldOut("holes", (11,), (2,), (64, 128), 30.0)
    vis = [np.asarray(v, bool) for _, _, _, v in heldout.pairs(spec)]
    dense = [(np.asarray(v, bool), g) for _, _, g, v in heldout.pairs(spec, dense=True)]
    assert all(m.all() for m, _ in dense) and sum(m.sum() for m in vis) < sum(m.size for m in vis)
    # the same scenes: only the mask differs
    assert all(np.array_equal(g, p[2]) for (_, g), p in zip(dense, heldout.pairs(spec)))

    class _OffOnOccluded:
        """Exact on the visible pixels, 5 px off on the occluded ones."""

        def __init__(self):
            self.gts, self.hidden = [np.nan_to_num(g) for _, g in dense], [~v for v in vis]

        def predict(self, left, right, iters):
            return self.gts.pop(0) + 5.0 * self.hidden.pop(0)

    assert heldout.score(_OffOnOccluded(), spec) == (0.0, 0.0)
    share = sum((~v).sum() for v in vis) / sum(v.size for v in vis)
    epe, bad = heldout.score(_OffOnOccluded(), spec, dense=True)
    assert epe == pytest.approx(5.0 * share, rel=1e-6) and bad == pytest.approx(100.0 * share, rel=1e-6)


def test_a_non_finite_prediction_is_not_hidden():
    spec = heldout.HeldOut("real", (11,), (1,), (64, 128), 30.0)

    class _Holes(_Offset):
        def predict(self, left, right, iters):
            out = super().predict(left, right, iters)
            out[40, 100] = np.nan
            return out

    epe, bad = heldout.score(_Holes(spec, big=0.0, small=0.0), spec)
    assert epe == float("inf") and 0 < bad < 1  # the one pixel counts as infinite error and as bad


def test_pooled_weighs_each_set_by_its_pairs():
    sets = ["mix-320", "floor-256", "floor-192", "holes-192", "far-192", "real-256", "real-240"]
    assert [heldout.SETS[s].n for s in sets] == [16, 16, 24, 24, 32, 24, 240]
    # tiny-wider-dense-settle2's dense row in the README, and its "all 376" cell
    cells = [(1.55, 8.50), (3.15, 17.20), (2.56, 15.21), (2.42, 11.88), (1.90, 9.71), (1.83, 8.24), (1.72, 9.09)]
    epe, bad = heldout.pooled(cells, sets)
    assert round(epe, 2) == 1.89 and round(bad, 2) == 9.98
    # two sets: 240 pairs against 16 pull the mean to 15 / 16 of the way
    assert heldout.pooled([(1.0, 0.0), (17.0, 16.0)], ["mix-320", "real-240"]) == pytest.approx((16.0, 15.0))
