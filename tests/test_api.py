"""The public predict path: host-side padding, one executable per padded shape."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ps_jax
from ps_jax import api
from ps_jax.model import forward

ITERS = 2


@pytest.fixture(scope="module")
def model(tiny_params):
    params, cfg = tiny_params
    return ps_jax.Model(params, cfg, name="tiny-fixture")


def _pair(h, w, seed=0):
    rng = np.random.default_rng(seed)
    left = rng.uniform(0, 255, (h, w, 3))
    return left, np.roll(left, -3, axis=1)


@jax.jit
def _noop(x):
    return x


def test_pad_images_matches_in_graph_edge_padding():
    x = np.random.default_rng(1).uniform(0, 255, (2, 61, 97, 3))
    padded, (rows, cols) = api.pad_images(x)
    assert padded.dtype == np.float32 and padded.shape == (2, 64, 128, 3)
    # the original InputPadder split: the odd pixel goes to the bottom / right
    assert (rows.start, rows.stop, cols.start, cols.stop) == (1, 62, 15, 112)
    ref = jnp.pad(jnp.asarray(x, jnp.float32), ((0, 0), (1, 2), (15, 16), (0, 0)), mode="edge")
    np.testing.assert_array_equal(padded, np.asarray(ref))
    np.testing.assert_array_equal(padded[:, rows, cols], x.astype(np.float32))


def test_one_compile_per_padded_shape(model):
    """Raw sizes 69x121 and 90x100 (both padded to 96x128), uint8, float32 and float64
    inputs all run one executable; the disparity equals the former in-graph padding."""
    jitted = api.predict_jit(model.config)  # the program this config runs (its XLA options)
    before = jitted._cache_size()
    left, right = _pair(69, 121)
    d_f64 = model.predict(left, right, iters=ITERS)
    # 0 where another test in this process already ran this model at 96x128
    first = jitted._cache_size()
    assert first - before in (0, 1)
    d_u8 = model.predict(left.round().astype(np.uint8), right.round().astype(np.uint8), iters=ITERS)
    d_f32 = model.predict(left.astype(np.float32), right.astype(np.float32), iters=ITERS)
    other = model.predict(*_pair(90, 100, seed=2), iters=ITERS)
    # the iteration count and the tolerance are traced: no new compile either
    model.predict(left, right, iters=ITERS + 2)
    model.predict(left, right, iters=ITERS, tol=0.5)
    assert jitted._cache_size() == first  # every call after the first reused its executable
    assert d_f64.shape == d_u8.shape == (69, 121) and other.shape == (90, 100)
    assert d_f64.dtype == np.float32 and np.all(np.isfinite(d_f64))
    np.testing.assert_array_equal(d_f64, d_f32)  # float64 in is cast to float32 before the call

    # the former path: padding and the uint8 -> float32 cast inside the jitted function
    params, cfg = model.params, model.config

    @jax.jit
    def old(p, l, r):
        h, w = l.shape[1:3]
        (t, b), (lo, ro) = api.pad_amounts(h, w)
        pad = ((0, 0), (t, b), (lo, ro), (0, 0))
        l = jnp.pad(l.astype(jnp.float32), pad, mode="edge")
        r = jnp.pad(r.astype(jnp.float32), pad, mode="edge")
        return forward(p, cfg, l, r, ITERS)["disp"][:, t:t + h, lo:lo + w]

    u8l, u8r = left.round().astype(np.uint8)[None], right.round().astype(np.uint8)[None]
    ref = np.asarray(old(params, u8l, u8r))[0]
    diff = np.abs(ref - d_u8)
    assert diff.max() <= 1e-4, f"max |disp - in-graph padding| {diff.max():.2e} px"
