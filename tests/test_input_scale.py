"""Inference at another resolution: the resize matrices against OpenCV, a disparity
brought back to the input's pixels, and the predict path that composes them."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

import ps_jax
from ps_jax import api
from ps_jax import input_scale as sc


def test_check_scale_names_the_value():
    assert sc.check_scale(1.25) == 1.25
    for bad in (0, -1, 5, float("nan"), float("inf"), "x", None):
        with pytest.raises(ValueError, match="input_scale must be"):
            sc.check_scale(bad)


@pytest.mark.parametrize("n_out,n_in", [(4, 8), (5, 7), (400, 500), (593, 741)])
def test_area_matrix_is_opencv_inter_area(n_out, n_in):
    m = sc.area_matrix(n_out, n_in)
    np.testing.assert_allclose(m.sum(axis=1), 1.0, atol=1e-6)
    x = np.random.default_rng(0).uniform(-50, 50, (3, n_in)).astype(np.float32)
    want = cv2.resize(x, (n_out, 3), interpolation=cv2.INTER_AREA)
    np.testing.assert_allclose(x @ m.T, want, atol=2e-4)


@pytest.mark.parametrize("n_out,n_in", [(10, 7), (625, 500), (926, 741)])
def test_linear_matrix_is_opencv_inter_linear(n_out, n_in):
    x = np.random.default_rng(1).uniform(-50, 50, (3, n_in)).astype(np.float32)
    want = cv2.resize(x, (n_out, 3), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(x @ sc.linear_matrix(n_out, n_in).T, want, atol=2e-3)


def test_resize_images_is_opencv_inter_cubic_clipped():
    x = np.random.default_rng(2).uniform(0, 255, (1, 37, 53, 3)).astype(np.float32)
    got = np.asarray(sc.resize_images(x, 46, 66))  # 1.25x, non-integer both ways
    want = np.clip(cv2.resize(x[0], (66, 46), interpolation=cv2.INTER_CUBIC), 0, 255)
    assert got.shape == (1, 46, 66, 3)
    np.testing.assert_allclose(got[0], want, atol=2e-3)
    assert got.min() >= 0 and got.max() <= 255
    # shrinking averages instead (no aliasing)
    small = np.asarray(sc.resize_images(x, 30, 42))[0]
    np.testing.assert_allclose(small, cv2.resize(x[0], (42, 30), interpolation=cv2.INTER_AREA), atol=2e-3)


def test_host_and_jax_resizes_agree():
    """predict resizes in numpy, an exported program in jax: the same matrices."""
    rng = np.random.default_rng(4)
    x = rng.uniform(0, 255, (2, 37, 53, 3)).astype(np.float32)
    for size in ((46, 66), (30, 42)):
        np.testing.assert_allclose(sc.resize_images_host(x, *size), np.asarray(sc.resize_images(x, *size)),
                                   atol=2e-3)
    d = rng.uniform(0, 80, (2, 46, 66)).astype(np.float32)
    for size in ((37, 53), (60, 90)):
        np.testing.assert_allclose(sc.disparity_to_input_host(d, *size), np.asarray(sc.disparity_to_input(d, *size)),
                                   atol=1e-4)


def test_disparity_comes_back_in_input_pixels():
    """A slanted plane d = 10 + 0.05 x seen at 1.25x is 1.25 d at 1.25 x; brought back
    it is d again. At a non-integer ratio an area footprint's weighted centre sits up to
    0.1 input px off the pixel's (OpenCV's INTER_AREA alike), so the slope times that."""
    h, w, s = 48, 80, 1.25
    sh, sw = sc.scaled_size(h, w, s)
    assert (sh, sw) == (60, 100)
    xs = (np.arange(sw) + 0.5) / (sw / w) - 0.5  # network pixel centres in input pixels
    d_net = np.broadcast_to(s * (10 + 0.05 * xs), (1, sh, sw)).astype(np.float32)
    back = np.asarray(sc.disparity_to_input(d_net, h, w))[0]
    want = np.broadcast_to(10 + 0.05 * np.arange(w), (h, w))
    assert back.shape == (h, w)
    np.testing.assert_allclose(back, want, atol=0.1 * 0.05 + 1e-5)
    # a constant disparity stays exact everywhere, also when the network saw it smaller
    for f in (0.5, 2.0):
        ch, cw = sc.scaled_size(h, w, f)
        const = np.full((2, ch, cw), 7.0 * cw / w, np.float32)
        np.testing.assert_allclose(np.asarray(sc.disparity_to_input(const, h, w)), 7.0, atol=1e-5)


@pytest.fixture(scope="module")
def scaled_model(tiny_params):
    params, cfg = tiny_params
    return ps_jax.Model(params, cfg, name="tiny-fixture", input_scale=1.25)


def test_predict_composes_the_resizes(tiny_params, scaled_model):
    """predict at 1.25x == resize by hand, predict at 1x, bring the disparity back; the
    compile key and the memory check use the network's size."""
    params, cfg = tiny_params
    plain = ps_jax.Model(params, cfg, name="tiny-fixture")
    rng = np.random.default_rng(3)
    left = rng.uniform(0, 255, (70, 100, 3)).astype(np.float32)
    right = np.roll(left, -4, axis=1)
    assert scaled_model.network_size(70, 100) == (88, 125)
    assert scaled_model.padded_shape(70, 100) == (96, 128)
    got = scaled_model.predict(left, right, iters=2)
    big = [sc.resize_images_host(x[None], 88, 125)[0] for x in (left, right)]
    d_net = plain.predict(*big, iters=2)
    want = sc.disparity_to_input_host(d_net[None], 70, 100)[0]
    assert got.shape == (70, 100)
    np.testing.assert_allclose(got, want, atol=1e-5)
    # the estimate is the network size's: 100x200 pads to 128x224 as given, 128x256 at 1.25x
    assert scaled_model.padded_shape(100, 200) == (128, 256) and plain.padded_shape(100, 200) == (128, 224)
    assert scaled_model.check_memory(100, 200) > plain.check_memory(100, 200)
    # adaptive iterations return the count too; tol is in input pixels
    d, used = scaled_model.predict(left, right, iters=3, tol=1e9)
    assert d.shape == (70, 100) and used == 1


def test_a_pair_the_scale_shrinks_below_64_px_is_refused(tiny_params):
    from ps_jax import export

    params, cfg = tiny_params
    half = ps_jax.Model(params, cfg, input_scale=0.5)
    x = np.zeros((64, 200, 3), np.uint8)
    with pytest.raises(ValueError, match=r"at input_scale 0.5 a 64x200 pair becomes 32x100, below the 64x64"):
        half.predict(x, x, iters=1)
    with pytest.raises(ValueError, match=r"a 64x200 input becomes 32x100"):
        export.export_model(half, 64, 200)


def test_load_model_default_and_explicit_scale(tmp_path):
    m = ps_jax.load_model()
    if not m.trained:
        pytest.skip("the package's default weights are not installed")
    assert m.input_scale == api.DEFAULT_WEIGHTS_INPUT_SCALE == 1.25
    assert m.config.max_disp == api.DEFAULT_WEIGHTS_MAX_DISP == 160
    # a checkpoint by path runs as given unless told otherwise
    path = api._default_weights()
    assert ps_jax.load_model(path).input_scale == 1.0
    assert ps_jax.load_model(path, input_scale=1.5).input_scale == 1.5
    assert ps_jax.load_model(input_scale=1).input_scale == 1.0
    with pytest.raises(ValueError, match=r"input_scale must be in \[0.25, 4\], got 9"):
        ps_jax.load_model(input_scale=9)
