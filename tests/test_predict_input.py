"""Model.predict input handling: dtype/byte order, float32 range, 0..1 images,
empty batches, and the memory estimate (tiny fixture weights, 64x128)."""
import warnings

import jax
import numpy as np
import pytest

import ps_jax
from ps_jax import api, memory


@pytest.fixture(scope="module")
def model(tiny_params):
    params, cfg = tiny_params
    return ps_jax.Model(params, cfg)


@pytest.fixture(scope="module")
def pair():
    rng = np.random.default_rng(0)
    left = rng.uniform(0, 255, (64, 128, 3)).astype(np.float32)
    return left, np.roll(left, -3, axis=1)


def test_big_endian_gives_the_native_disparity(model, pair):
    left, right = pair
    native = model.predict(left, right, iters=1)
    swapped = model.predict(left.astype(">f4"), right.astype(">f4"), iters=1)
    assert swapped.dtype == np.float32 and np.isfinite(native).all()
    np.testing.assert_array_equal(swapped, native)
    # float64 and float16 inputs are converted the same way
    np.testing.assert_array_equal(model.predict(left.astype(np.float64), right.astype(">f8"), iters=1), native)


def test_values_beyond_float32_range_are_refused(model, pair):
    left, right = pair
    big = left.astype(np.float64)
    big[0, 0, 0] = 1e39  # finite in float64, inf in float32
    with pytest.raises(ValueError, match="left image has values beyond the float32 range"):
        model.predict(big, right, iters=1)
    nan = right.copy()
    nan[3, 3, 1] = np.nan
    with pytest.raises(ValueError, match="right image contains NaN or inf"):
        model.predict(left, nan, iters=1)


def test_zero_to_one_images_warn_or_are_refused(model, pair):
    left, right = pair
    with pytest.warns(UserWarning) as rec:
        model.predict(left / 255.0, right / 255.0, iters=1)
    msgs = [str(w.message) for w in rec]
    assert len(msgs) == 2 and all("predict expects RGB 0..255" in m for m in msgs)
    assert msgs[0].startswith("left image is float with values in") and msgs[1].startswith("right image")
    with pytest.raises(ValueError, match="predict expects RGB 0..255"):
        model.predict(left / 255.0, right / 255.0, iters=1, strict_range=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # 0..255 floats give no warning
        model.predict(left, right, iters=1)


def test_empty_batch_is_a_clear_error(model):
    empty = np.zeros((0, 64, 128, 3), np.float32)
    with pytest.raises(ValueError, match=r"left batch is empty \(shape \(0, 64, 128, 3\)\)"):
        model.predict(empty, empty, iters=1)


def test_memory_estimate_against_xla(tiny_params):
    """The formula against XLA's own buffer assignment of the inference program."""
    params, cfg = tiny_params
    m = ps_jax.Model(params, cfg)
    shapes = jax.eval_shape(lambda: params)
    x = jax.ShapeDtypeStruct((1, 64, 128, 3), np.float32)
    lowered = api.predict_jit(cfg).lower(shapes, x, x, np.int32(1), np.float32(-1), cfg=cfg)
    mem = lowered.compile().memory_analysis()  # the program predict runs, with its XLA options
    xla = mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes
    est = memory.estimate_bytes(cfg, 1, 64, 128, m.param_bytes())
    assert 0.9 < est / xla < 1.1, (est, xla)
    # quadratic attention: doubling both sides more than quadruples the temporaries
    small, big = (memory.estimate_bytes(cfg, 1, h, w) for h, w in ((512, 768), (1024, 1536)))
    assert big > 4 * small


def test_size_over_the_limit_is_refused_before_running(model):
    x = np.zeros((64, 128, 3), np.uint8)
    need = model.check_memory(64, 128)
    with pytest.raises(memory.MemoryLimitError, match=r"a 128x64 pair \(padded 128x64\) needs about .* MiB by the "
                                                      r"memory estimate, over 1.0 MiB \(the given limit\)"):
        model.predict(x, x, iters=1, max_memory=2 ** 20)
    assert model.check_memory(64, 128, max_memory=need) == need
    # 4000x6000 on the tiny model: far above any machine's memory, refused at the default limit
    with pytest.raises(memory.MemoryLimitError, match=r"a 6000x4000 pair \(padded 6016x4000\) needs about"):
        model.check_memory(4000, 6000)
    est = memory.estimate_bytes(model.config, 1, 4000, 6016)
    limit, where = memory.available_bytes()
    assert est > limit and where


def test_default_weights_cover_ordinary_disparities():
    m = ps_jax.load_model()
    # 160 px of the 1.25x pair the network sees: the 128 input px the weights were trained with
    assert m.config.max_disp == api.DEFAULT_WEIGHTS_MAX_DISP == 160
    assert m.config.max_disp / m.input_scale == 128
    assert ps_jax.load_model(max_disp=64).config.max_disp == 64
