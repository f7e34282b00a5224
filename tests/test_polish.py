"""ps_jax.polish: the full-resolution photometric polish of a predicted disparity, and its
place in load_model / predict / export / the CLI."""

import argparse

import cv2
import jax.numpy as jnp
import numpy as np
import pytest

import ps_jax
from ps_jax import api, export
from ps_jax.polish import PolishConfig, polish


def texture(h, w, seed=0, sigma=1.2):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), sigma)


def rgb(grey):
    return np.repeat(grey[None, ..., None], 3, -1)


def constant_pair(d, h=48, w=128, seed=0):
    """A textured pair whose true disparity is ``d`` everywhere (sub-pixel, by interpolation)."""
    tex = texture(h, w + 40, seed)
    xs = np.arange(w, dtype=np.float64)
    right = np.stack([np.interp(xs + 20 + d, np.arange(w + 40), row) for row in tex])
    return rgb(tex[:, 20:20 + w]), rgb(right.astype(np.float32))


def run(left, right, disp, cfg=PolishConfig()):
    d, ok = polish(jnp.asarray(left), jnp.asarray(right), jnp.asarray(disp, jnp.float32), cfg)
    return np.asarray(d), np.asarray(ok)


@pytest.mark.parametrize("start", [6.2, 6.9, 7.6, 9.0])
def test_sub_pixel_search_recovers_a_constant_disparity(start):
    left, right = constant_pair(7.3)
    d, ok = run(left, right, np.full((1, 48, 128), start))
    inner = d[0, 4:-4, 24:-4]  # away from the image border and the band x - d < 0
    assert ok[0, 4:-4, 24:-4].mean() > 0.95
    # from up to 1.7 px off to a few hundredths of a pixel
    assert np.median(np.abs(inner - 7.3)) < 0.06
    assert np.abs(inner - 7.3).mean() < 0.1


def test_flat_images_and_pixels_outside_the_right_view_are_left_alone():
    flat = np.full((1, 32, 96, 3), 128.0, np.float32)
    disp = np.random.default_rng(1).uniform(0, 20, (1, 32, 96)).astype(np.float32)
    d, ok = run(flat, flat, disp)
    np.testing.assert_array_equal(d, disp)  # no texture: the gate keeps every pixel
    assert not ok.any()
    left, right = constant_pair(7.3)
    d, ok = run(left, right, np.full((1, 48, 128), 7.0, np.float32))
    # x - d - reach < 0: the search would read outside the right view
    assert not ok[0, :, :11].any() and np.all(d[0, :, :11] == 7.0)


def step_pair(h=64, w=160, x0=80, back=4, front=12, seed=3):
    """Background ``back`` px left of column x0, foreground ``front`` px from it on; the
    right view drawn so that the foreground hides what it covers."""
    tex = texture(h, w + 32, seed)[:, 16:16 + w]
    gt = np.where(np.arange(w) >= x0, float(front), float(back))[None].repeat(h, 0)
    right = np.empty_like(tex)
    u = np.arange(w)
    src = np.where(u >= x0 - front, u + front, u + back).clip(0, w - 1)  # the foreground wins the overlap
    right[:] = tex[:, src]
    return rgb(tex), rgb(right), gt


def test_propagation_moves_a_blurred_jump_back_to_its_edge():
    left, right, gt = step_pair()
    x0, back, front = 80, 4.0, 12.0
    # the jump smeared over 10 px, as a 1/4-resolution disparity upsampled gives it
    xs = np.arange(160, dtype=np.float32)
    ramp = back + (front - back) * np.clip((xs - (x0 - 5)) / 10, 0, 1)
    blurred = np.broadcast_to(ramp, gt.shape)[None].astype(np.float32)
    d, _ = run(left, right, blurred, PolishConfig(passes=0))
    band = slice(x0, x0 + 6)  # visible foreground next to the edge (the background left of it is occluded)
    rows = slice(4, -4)
    before = np.abs(blurred[0, rows, band] - gt[rows, band])
    after = np.abs(d[0, rows, band] - gt[rows, band])
    assert before.mean() > 1.5 and after.mean() < 0.5 * before.mean()  # one propagation: 2.0 -> 0.66 px
    assert (after > 2).mean() < 0.5 * (before > 2).mean()
    # far from the jump the disparity was right and stays so
    far = np.r_[30:60, 100:140]
    np.testing.assert_allclose(d[0, rows][:, far], blurred[0, rows][:, far], atol=1e-6)


def test_max_jump_bounds_what_propagation_may_change():
    left, right, gt = step_pair()
    xs = np.arange(160, dtype=np.float32)
    blurred = np.broadcast_to(4 + 8 * np.clip((xs - 75) / 10, 0, 1), gt.shape)[None].astype(np.float32)
    d, _ = run(left, right, blurred, PolishConfig(passes=0, max_jump=2.0))
    assert np.abs(d - blurred).max() <= 2.0 + 1e-6


def test_bad_shapes_and_settings_are_named():
    x = np.zeros((1, 32, 64, 3), np.float32)
    with pytest.raises(ValueError, match=r"left and right must both be \[B, H, W, 3\], got \(1, 32, 64, 3\) and "
                                         r"\(1, 32, 60, 3\)"):
        polish(x, x[:, :, :60], np.zeros((1, 32, 64), np.float32))
    with pytest.raises(ValueError, match=r"disparity must be \[B, H, W\] = \(1, 32, 64\), got \(32, 64\)"):
        polish(x, x, np.zeros((32, 64), np.float32))
    with pytest.raises(ValueError, match="PolishConfig: radius >= 1"):
        PolishConfig(radius=0)
    with pytest.raises(ValueError, match="polish must be True, False, None or a ps_jax.polish.PolishConfig"):
        ps_jax.load_model(polish="yes")


def test_load_model_polishes_the_default_weights_at_16_iterations_and_a_checkpoint_as_given():
    m = ps_jax.load_model()
    if not m.trained:
        pytest.skip("the package's default weights are not installed")
    assert m.polish == PolishConfig() and m.iters == api.DEFAULT_WEIGHTS_ITERS == 16
    path = api._default_weights()
    plain = ps_jax.load_model(path)
    assert plain.polish is None and plain.iters == api.DEFAULT_ITERS == 32
    assert ps_jax.load_model(polish=False).polish is None
    assert ps_jax.load_model(path, polish=True).polish == PolishConfig()
    custom = PolishConfig(reach=1.0, passes=2)
    assert ps_jax.load_model(path, polish=custom).polish is custom


def test_predict_is_the_network_then_the_polish_and_export_carries_it(tmp_path):
    m = ps_jax.load_model(polish=True, input_scale=1.0)
    left, right = constant_pair(6.0, h=64, w=96, seed=5)
    left, right = left[0].astype(np.uint8), right[0].astype(np.uint8)
    raw = ps_jax.load_model(polish=False, input_scale=1.0).predict(left, right, iters=2)
    want, _ = run(left[None].astype(np.float32), right[None].astype(np.float32), raw[None], m.polish)
    got = m.predict(left, right, iters=2)
    np.testing.assert_allclose(got, want[0], atol=1e-5)
    assert np.abs(got - raw).max() > 0.01  # the polish did change something here
    weights = {k: jnp.asarray(v) for k, v in export.flat_weights(m.params).items()}
    l32, r32 = jnp.asarray(left[None], jnp.float32), jnp.asarray(right[None], jnp.float32)
    out = np.asarray(export.export_model(m, 64, 96, iters=2).call(weights, l32, r32))
    m.polish = None
    bare = np.asarray(export.export_model(m, 64, 96, iters=2).call(weights, l32, r32))
    # the exported program is its own network then the same polish (the two programs'
    # network outputs differ in float rounding, which a polish's argmax may turn into a step)
    np.testing.assert_allclose(out, run(l32, r32, bare, PolishConfig())[0], atol=1e-4)
    assert np.abs(out - bare).max() > 0.01


def test_cli_polish_flag_reaches_load_model(monkeypatch):
    from ps_jax.cli import loading, options

    p = argparse.ArgumentParser()
    options.model_args(p)
    seen = {}

    class M:
        iters = 16

    def fake(**kw):
        seen.update(kw)
        return M()

    monkeypatch.setattr(ps_jax, "load_model", fake)
    args = p.parse_args(["--no-polish"])
    loading.load_model(args)
    assert seen["polish"] is False and args.iters == 16  # --iters not given: the model's own
    seen.clear()
    args = p.parse_args(["--iters", "5"])
    loading.load_model(args)
    assert "polish" not in seen and args.iters == 5


def test_evaluation_and_export_default_to_the_models_own_iterations():
    from ps_jax.evaluation import Runner

    class M:
        iters = 16

    assert Runner(M(), None).iters == 16 and Runner(M(), 3).iters == 3
    assert Runner(object(), None).iters == 32  # a model without a count: the original's
