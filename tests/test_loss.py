"""ps_jax.loss.relative_depth_loss: scale-and-shift invariance, the mask, gradients."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ps_jax.loss import relative_depth_loss


def _scene(seed=0, b=2, h=64, w=96):
    rng = np.random.default_rng(seed)
    gt = rng.uniform(5, 60, (b, h, w)).astype(np.float32)
    valid = np.ones((b, h, w), np.float32)
    return gt, valid


def _cells(gt):  # the ground truth at the centres of the 4x4 cells, as the loss reads it
    return gt[:, 2::4, 2::4]


@pytest.mark.parametrize("a,b", [(1.0, 0.0), (0.01, -3.0), (250.0, 7.5)])
def test_any_positive_affine_of_the_ground_truth_scores_zero(a, b):
    gt, valid = _scene()
    mono = a * _cells(gt) + b
    assert float(relative_depth_loss(mono, gt, valid)) < 1e-5


def test_wrong_depth_scores_and_sign_matters():
    gt, valid = _scene()
    rng = np.random.default_rng(1)
    noise = float(relative_depth_loss(rng.uniform(0, 1, _cells(gt).shape), gt, valid))
    flipped = float(relative_depth_loss(-_cells(gt), gt, valid))  # depth for disparity: inverted order
    assert noise > 0.5 and flipped > 1.0  # normalised maps have mean |x| = 1: errors of that order
    # invariance holds for the prediction too: a*mono+b scores what mono scores
    mono = rng.uniform(0, 1, _cells(gt).shape).astype(np.float32)
    np.testing.assert_allclose(relative_depth_loss(3 * mono + 2, gt, valid), relative_depth_loss(mono, gt, valid),
                               rtol=1e-5)


def test_masked_pixels_change_nothing_even_when_inf_or_nan():
    gt, valid = _scene()
    mono = np.random.default_rng(2).uniform(0, 1, _cells(gt).shape).astype(np.float32)
    valid[:, :, :40] = 0
    ref = float(relative_depth_loss(mono, gt, valid))
    gt2 = gt.copy()
    gt2[:, :, :20] = np.inf
    gt2[:, :, 20:40] = np.nan
    mono2 = mono.copy()
    mono2[:, :, :10] = 1e6  # the columns 0..39 of the full-res image
    assert float(relative_depth_loss(mono2, gt2, valid)) == pytest.approx(ref, rel=1e-6)
    g = jax.grad(lambda m: relative_depth_loss(m, gt2, valid))(jnp.asarray(mono2))
    assert np.all(np.isfinite(g)) and not np.any(np.asarray(g)[:, :, :10]) and np.any(np.asarray(g)[:, :, 10:])


def test_an_image_without_valid_pixels_gives_zero_not_nan():
    gt, valid = _scene(b=1)
    valid[:] = 0
    mono = np.zeros(_cells(gt).shape, np.float32)  # constant too: no division by a zero deviation
    loss, g = jax.value_and_grad(lambda m: relative_depth_loss(m, gt, valid))(jnp.asarray(mono))
    assert float(loss) == 0.0 and np.all(np.asarray(g) == 0)


def test_gradient_descent_on_the_loss_recovers_the_ordering():
    gt, valid = _scene(b=1, h=32, w=32)
    mono = jnp.asarray(np.random.default_rng(3).uniform(0, 1, _cells(gt).shape).astype(np.float32))
    f = jax.jit(jax.value_and_grad(lambda m: relative_depth_loss(m, gt, valid)))
    start = float(f(mono)[0])
    for _ in range(300):
        loss, g = f(mono)
        mono = mono - 1.0 * g
    assert float(loss) < 0.2 * start  # L1 under plain descent: falls fast, then dithers
    assert np.corrcoef(np.asarray(mono).ravel(), _cells(gt).ravel())[0, 1] > 0.99
