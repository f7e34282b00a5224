"""Original evaluation protocol: per-image EPE/Bad, then the plain mean over images."""

import math

import numpy as np
import pytest

from ps_jax.metrics import MetricAccumulator, eval_mask, image_metrics


def _three_images():
    # image a: all valid; errors 0.5, 0, 3, 0 -> EPE 0.875, Bad>2 = 1/4
    a = (np.array([[1.5, 2.0], [6.0, 4.0]]), np.array([[1.0, 2.0], [3.0, 4.0]]), np.ones((2, 2)))
    # image b: gt 200 >= max_disp 192 and one valid=0 pixel drop out; errors 2, 0 -> EPE 1, Bad 0 (2 is not > 2)
    b = (np.array([[12.0, 0.0], [5.0, 9.0]]), np.array([[10.0, 200.0], [5.0, 5.0]]),
         np.array([[1.0, 1.0], [1.0, 0.0]]))
    # image c: no valid pixel at all
    c = (np.zeros((2, 2)), np.ones((2, 2)), np.zeros((2, 2)))
    return a, b, c


def test_per_image_values():
    a, b, c = _three_images()
    ra = image_metrics(*a, threshold=2.0, max_disp=192, name="a")
    assert (ra.epe, ra.bad, ra.valid_pixels) == (0.875, 25.0, 4)
    rb = image_metrics(*b, threshold=2.0, max_disp=192)
    assert (rb.epe, rb.bad, rb.valid_pixels) == (1.0, 0.0, 2)
    rc = image_metrics(*c, threshold=2.0, max_disp=192)
    assert rc.excluded and rc.epe is None and rc.bad is None and rc.valid_pixels == 0


def test_mean_over_images_not_pooled_and_empty_image_excluded():
    acc = MetricAccumulator(threshold=2.0, max_disp=192)
    for name, img in zip("abc", _three_images()):
        acc.add(name, *img)
    s = acc.summary()
    assert s.images == 2 and s.excluded == ["c"]
    assert s.epe == pytest.approx((0.875 + 1.0) / 2)  # 0.9375
    assert s.bad == pytest.approx((25.0 + 0.0) / 2)  # 12.5
    pooled_epe = (0.5 + 0 + 3 + 0 + 2 + 0) / 6
    assert not math.isclose(s.epe, pooled_epe)
    rows = acc.rows()
    assert [r["name"] for r in rows] == ["a", "b", "c"]
    assert [r["excluded"] for r in rows] == [False, False, True]
    assert rows[2]["epe"] is None and rows[0]["valid_pixels"] == 4
    assert s.as_dict()["threshold"] == 2.0


def test_max_disp_none_keeps_large_gt():
    _, b, _ = _three_images()
    r = image_metrics(*b, threshold=2.0, max_disp=None)
    # errors 2, 200, 0 over three pixels
    assert r.valid_pixels == 3
    assert r.epe == pytest.approx(202 / 3)
    assert r.bad == pytest.approx(100 / 3)


def test_valid_threshold_is_half_and_gt_limit_is_strict():
    gt = np.array([[1.0, 1.0, 192.0, 191.9]])
    valid = np.array([[0.5, 0.49, 1.0, 1.0]])
    m = eval_mask(gt, valid, max_disp=192)
    np.testing.assert_array_equal(m, [[True, False, False, True]])


def test_threshold_strict_and_nonfinite_prediction():
    gt = np.zeros((1, 4))
    pred = np.array([[1.0, 1.0000001, np.nan, 0.0]])
    r = image_metrics(pred, gt, np.ones((1, 4)), threshold=1.0)
    assert math.isinf(r.epe)  # a NaN prediction is not silently dropped
    assert r.bad == 50.0  # 1.0000001 and NaN are outliers, exactly 1.0 is not
    r2 = image_metrics(pred[:, [0, 1, 3]], gt[:, :3], np.ones((1, 3)), threshold=1.0)
    assert r2.epe == pytest.approx((1 + 1.0000001) / 3)


def test_accepts_leading_singleton_and_rejects_shape_mismatch():
    gt = np.full((1, 3, 4), 5.0)
    r = image_metrics(np.full((3, 4), 6.0), gt, np.ones((1, 3, 4)), threshold=0.5)
    assert (r.epe, r.bad) == (1.0, 100.0)
    with pytest.raises(ValueError, match="shape mismatch"):
        image_metrics(np.zeros((3, 5)), gt, np.ones((3, 4)), threshold=1.0)


def test_empty_accumulator():
    s = MetricAccumulator(3.0).summary()
    assert s.epe is None and s.bad is None and s.images == 0 and s.excluded == []


def test_protocol_max_disp_is_192_or_the_larger_model_range():
    from ps_jax.metrics import PROTOCOL_MAX_DISP, protocol_max_disp
    assert PROTOCOL_MAX_DISP == 192
    assert protocol_max_disp(64) == 192 and protocol_max_disp(None) == 192 and protocol_max_disp(576) == 576


def test_saturated_fraction():
    from ps_jax.metrics import saturated_fraction
    d = np.full((10, 10), 10.0)
    d[0, :3] = 63.2  # within 1 px of 64
    d[1, 0] = 62.9  # not
    d[2, 0] = np.nan  # left out of the count
    assert saturated_fraction(d, 64) == pytest.approx(3 / 99)
    assert saturated_fraction(np.full((2, 2), np.nan), 64) == 0.0
