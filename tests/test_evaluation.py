"""The evaluation library: the timed runner and the evaluation loop."""

from types import SimpleNamespace

import numpy as np
import pytest

from ps_jax import datasets, metrics
from ps_jax.evaluation import Runner, evaluate
from test_cli import ConstModel


def test_runner_compile_once_per_padded_shape():
    model = ConstModel()
    r = Runner(model, iters=2)
    for h, w in [(20, 30), (25, 31), (40, 30), (20, 30)]:  # padded 32x32, 32x32, 64x32, 32x32
        r(np.zeros((h, w, 3), np.uint8), np.zeros((h, w, 3), np.uint8))
    assert list(r.compile_s) == [(32, 32), (64, 32)]
    assert len(model.calls) == 4 + 2  # one rerun per new shape
    assert len(r.times) == 4
    report = "\n".join(r.report())
    assert "32x32 padded" in report and "64x32 padded" in report and "mean of 4" in report
    r2 = Runner(SimpleNamespace(predict=model.predict), iters=1, retime=False)  # no padded_shape method
    assert r2.padded_shape(375, 1242) == (384, 1248)
    r2(np.zeros((5, 5, 3)), np.zeros((5, 5, 3)))
    assert r2.times == [] and "n/a" in r2.report()[-1]


class _Samples(list):
    """An in-memory dataset: ``ds[i]`` raises where the item is an exception."""

    name = "KITTI2015"

    def __getitem__(self, i):
        item = super().__getitem__(i)
        if isinstance(item, Exception):
            raise item
        return item


def _sample(name, h=20, w=30, gt=None):
    img = np.zeros((h, w, 3), np.uint8)
    valid = None if gt is None else np.ones((h, w), np.float32)
    return datasets.Sample(name, img, img, gt, valid)


def test_evaluate_scores_by_the_protocol_and_streams():
    gt = np.full((20, 30), 1.0, np.float32)
    gt[0, :10] = 250.0  # at or above the protocol's 192: not scored
    bad = datasets.DatasetError("cannot decode", "b.png")
    ds = _Samples([_sample("a", gt=gt), bad, _sample("c")])
    scores = metrics.MetricAccumulator(3.0, 192)
    skipped = []
    out = list(evaluate(ConstModel(value=5.0), ds, iters=1, scores=scores,
                        on_bad=lambda i, e: skipped.append((i, e))))
    assert [x.index for x in out] == [0, 2] and skipped == [(1, bad)]
    a, c = out
    assert a.result.valid_pixels == 20 * 30 - 10 and a.result.epe == pytest.approx(4.0)
    assert a.result.bad == 100.0  # the KITTI threshold, 3 px
    assert c.result is None and c.finite and c.pred.shape == (20, 30)
    assert scores.summary().images == 1 and scores.summary().epe == pytest.approx(4.0)
    with pytest.raises(datasets.DatasetError):
        list(evaluate(ConstModel(), ds, iters=1))


def test_evaluate_scores_a_nonfinite_prediction_as_infinite_error():
    model = ConstModel(value=np.nan)
    (x,) = evaluate(model, _Samples([_sample("a", gt=np.ones((20, 30), np.float32))]), iters=1, threshold=2.0)
    assert not x.finite and x.result.epe == np.inf and x.result.bad == 100.0


def test_runner_refuses_listed_sizes():
    r = Runner(ConstModel(), iters=1, refused={(20, 30): "too big"})
    with pytest.raises(ValueError, match="too big"):
        r(np.zeros((20, 30, 3), np.uint8), np.zeros((20, 30, 3), np.uint8))
    assert r.compile_s == {}
