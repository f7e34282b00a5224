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


# ---- sequence_loss's weight on the pixels near a disparity jump ----

from ps_jax.loss import near_jumps, sequence_loss  # noqa: E402


def _step_scene(h=40, w=64, x0=30, near=50.0, far=10.0):
    """One vertical jump between columns x0 - 1 and x0: [1, H, W] gt, valid."""
    gt = np.full((1, h, w), far, np.float32)
    gt[:, :, x0:] = near
    return jnp.asarray(gt), jnp.ones((1, h, w), jnp.float32)


def test_near_jumps_marks_the_band_of_the_radius_on_both_sides():
    gt, valid = _step_scene()
    band = np.asarray(near_jumps(gt, valid, 3))[0]
    cols = np.nonzero(band[20])[0]
    assert cols.tolist() == list(range(29 - 3, 30 + 3 + 1))  # both pixels of the jump, 3 px around
    assert (band == band[20][None]).all()  # a vertical jump: every row alike
    # a jump of at most 1 px is no jump, nor is one to a masked-out pixel
    gt1, _ = _step_scene(near=10.9)
    assert float(near_jumps(gt1, valid, 3).sum()) == 0.0
    v = np.ones((1, 40, 64), np.float32)
    v[:, :, 30:] = 0
    assert float(near_jumps(gt, jnp.asarray(v), 3).sum()) == 0.0


def test_edge_weight_zero_is_the_original_loss_bitwise():
    rng = np.random.default_rng(1)
    gt, valid = _step_scene()
    preds = gt[None] + jnp.asarray(rng.normal(0, 2, (4,) + gt.shape).astype(np.float32))
    init = gt + jnp.asarray(rng.normal(0, 3, gt.shape).astype(np.float32))
    a, ma = sequence_loss(init, preds, gt, valid, 64)
    b, mb = sequence_loss(init, preds, gt, valid, 64, edge_weight=0.0, edge_radius=5)
    assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    assert np.asarray(ma["terms"]).tobytes() == np.asarray(mb["terms"]).tobytes()


def test_edge_weight_is_the_weighted_mean_and_leaves_the_metrics_unweighted():
    gt, valid = _step_scene()
    err = np.zeros((1, 40, 64), np.float32)
    err[:, :, 28:32] = 4.0  # wrong by 4 px next to the jump
    err[:, :, :10] = 1.0  # wrong by 1 px far from it
    preds = (gt + jnp.asarray(err))[None]
    w = 2.0
    band = np.asarray(near_jumps(gt, valid, 5))
    weight = 1 + w * band
    want = (weight * err).sum() / weight.sum()  # the last (only) L1 term, gamma^0 = 1
    loss, met = sequence_loss(gt, preds, gt, valid, 64, edge_weight=w, edge_radius=5)
    np.testing.assert_allclose(float(met["terms"][1]), want, rtol=1e-6)
    assert float(met["terms"][0]) == 0.0  # the initial disparity is exact
    np.testing.assert_allclose(float(met["epe"]), err.mean(), rtol=1e-6)  # metrics: plain means
    plain, _ = sequence_loss(gt, preds, gt, valid, 64)
    assert float(loss) > float(plain) * 1.5  # the jump's band holds the larger errors here


def test_masked_and_infinite_ground_truth_stay_out_of_the_weighted_loss():
    gt, valid = _step_scene()
    preds = (gt + 1.0)[None]
    g = np.asarray(gt).copy()
    v = np.asarray(valid).copy()
    g[:, :5, :] = np.inf  # unknown depth, masked
    v[:, :5, :] = 0
    loss, met = sequence_loss(gt + 1.0, preds, jnp.asarray(g), jnp.asarray(v), 64, edge_weight=3.0, edge_radius=4)
    assert np.isfinite(float(loss))
    np.testing.assert_allclose(float(met["terms"][1]), 1.0, rtol=1e-6)  # every scored pixel off by 1


def test_the_weight_turns_the_gradient_towards_the_band():
    """The gradient on a prediction pixel near the jump is 1 + w times a far pixel's."""
    gt, valid = _step_scene()
    rng = np.random.default_rng(3)
    preds = (gt + jnp.asarray(rng.choice([-1.5, 1.5], gt.shape).astype(np.float32)))[None]
    g = jax.grad(lambda p: sequence_loss(gt, p, gt, valid, 64, edge_weight=2.0, edge_radius=4)[0])(preds)
    g = np.abs(np.asarray(g))[0, 0]
    np.testing.assert_allclose(g[20, 30] / g[20, 5], 3.0, rtol=1e-5)
