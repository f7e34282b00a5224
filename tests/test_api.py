"""The public predict path: host-side padding, one executable per padded shape."""
from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import TINY, require_ref

import ps_jax
from ps_jax import api, convert, trace_cache
from ps_jax.model import forward
from ps_jax.torch_layout import CheckpointError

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


def test_checked_weights_are_converted_after_the_first_program(tmp_path, monkeypatch):
    """load_model checks a .safetensors and converts its tensors on first use, after
    predict has its program (compiled from the shapes alone, so a compilation's peak
    memory does not come on top of the weights'): the deferred shapes are the loaded
    tree's, so one program serves both, and the disparity is the eager load's."""
    ckpt = require_ref(TINY / "promptstereo_tiny.safetensors")
    monkeypatch.setattr(trace_cache, "folder", lambda: tmp_path)  # the ahead-of-time path, as with the cache on
    events = []
    program, load = trace_cache.predict_program, convert.DeferredParams.load
    monkeypatch.setattr(trace_cache, "predict_program", lambda *a: (events.append("program"), program(*a))[1])
    monkeypatch.setattr(convert.DeferredParams, "load", lambda self: (events.append("load"), load(self))[1])
    lazy = ps_jax.load_model(ckpt, compilation_cache=False)
    assert events == []
    shapes = lazy.param_shapes()
    # every tensor float32: the data section's bytes, known from the header alone
    assert lazy.param_bytes() == ckpt.stat().st_size - 8 - int.from_bytes(ckpt.read_bytes()[:8], "little")
    left, right = _pair(64, 128)
    d = lazy.predict(left, right, iters=ITERS)
    assert events == ["program", "load"]
    lazy.predict(left, right, iters=ITERS)
    assert events == ["program", "load", "program"]  # converted once
    loaded = jax.tree_util.tree_map(lambda x: (x.shape, x.dtype), lazy.params)
    assert jax.tree_util.tree_map(lambda x: (x.shape, x.dtype), shapes) == loaded
    eager = ps_jax.Model(convert.load_params(ckpt)[0], lazy.config)
    before = trace_cache._exported_program.cache_info().misses
    np.testing.assert_array_equal(eager.predict(left, right, iters=ITERS), d)
    assert trace_cache._exported_program.cache_info().misses == before  # the same program ran


def test_a_checkpoint_changed_after_loading_is_refused(tmp_path):
    """Weights checked by load_model and changed on disk before their first use are
    refused, naming the file, instead of running unchecked bytes."""
    ckpt = tmp_path / "w.safetensors"
    ckpt.write_bytes(require_ref(TINY / "promptstereo_tiny.safetensors").read_bytes())
    model = ps_jax.load_model(ckpt, compilation_cache=False)
    raw = bytearray(ckpt.read_bytes())
    raw[-4:] = np.float32(np.nan).tobytes()  # the last tensor's last value
    stamp = ckpt.stat().st_mtime_ns
    ckpt.write_bytes(bytes(raw))
    os.utime(ckpt, ns=(stamp + 10**9, stamp + 10**9))
    with pytest.raises(CheckpointError, match=r"w\.safetensors changed after it was loaded and checked"):
        model.params
