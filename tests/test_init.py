"""Loading without an eager Flax init: shapes by jax.eval_shape, fresh tensors in numpy."""
from __future__ import annotations

import time

import numpy as np
from flax import traverse_util
import pytest

from conftest import count_compiles
from ps_jax import torch_layout as ck
from ps_jax import convert as cv
from ps_jax.config import get_config


def test_torch_default_init_bounds_and_streams():
    shapes = {"a.weight": (8, 4, 3, 3), "a.bias": (8,), "up.weight": (4, 6, 4, 4), "fc.weight": (5, 300),
              "fc.bias": (5,), "blk.norm1.weight": (7,), "blk.norm1.bias": (7,), "pos_embed": (1, 5, 7)}
    keys = [k for k in shapes if k != "pos_embed"]
    init = cv.torch_default_init(shapes, keys, seed=3)
    # torch's fan_in = weight.shape[1] * kernel size, for conv, transposed conv and linear alike
    for key, fan_in in (("a.weight", 36), ("a.bias", 36), ("up.weight", 96), ("fc.weight", 300), ("fc.bias", 300)):
        x, bound = init[key], 1 / np.sqrt(fan_in)
        assert x.shape == shapes[key] and x.dtype == np.float32
        assert np.abs(x).max() <= bound and np.abs(x).max() > 0.5 * bound, key
    assert np.abs(init["fc.weight"]).max() > 0.99 / np.sqrt(300)  # 1500 draws reach the bound
    np.testing.assert_array_equal(init["blk.norm1.weight"], 1)
    np.testing.assert_array_equal(init["blk.norm1.bias"], 0)
    # one stream per (seed, key): a tensor does not depend on the other keys asked for
    np.testing.assert_array_equal(cv.torch_default_init(shapes, ["fc.bias"], seed=3)["fc.bias"], init["fc.bias"])
    assert not np.array_equal(cv.torch_default_init(shapes, ["fc.bias"], seed=4)["fc.bias"], init["fc.bias"])
    with pytest.raises(KeyError, match="pos_embed"):
        cv.torch_default_init(shapes, ["pos_embed"])


def test_dav2_conversion_is_fast_and_fresh(tiny_dir):
    """The DAv2 -> PromptStereo initialisation needs no Flax init: the 143 fresh tensors
    of the tiny preset are torch-default in numpy (seconds, not minutes)."""
    dav2 = cv.read_state_dict(tiny_dir / "depth_anything_v2_tiny.pth")
    cfg = cv.infer_config(dav2)
    t = time.perf_counter()
    state = ck.params_to_state_dict(cv.init_from_dav2(dav2, cfg, seed=0))
    seconds = time.perf_counter() - t
    shapes = cv.torch_shapes(cfg)
    assert set(state) == set(shapes) and all(state[k].shape == shapes[k] for k in state)
    fresh = [k for k in state if k.startswith(("stem.", "hourglass.", "classifier.", "fnet.feat_transfer."))]
    assert len(fresh) > 20
    for k in fresh:
        w = k[:-4] + "weight" if k.endswith("bias") else k
        assert np.abs(state[k]).max() <= 1 / np.sqrt(np.prod(shapes[w][1:])), k
    again = ck.params_to_state_dict(cv.init_from_dav2(dav2, cfg, seed=0))
    assert all(np.array_equal(again[k], state[k]) for k in state)
    assert seconds < 60, f"DAv2 initialisation took {seconds:.1f} s"  # was 154 s (eager Flax init)


def test_torch_shapes_match_reference_tree():
    cfg = get_config("tiny")
    shapes = cv.torch_shapes(cfg)
    ref = traverse_util.flatten_dict(cv.reference_shapes(cfg))
    assert len(shapes) == len(ref) == 486
    assert shapes["classifier.weight"] == (1, 4, 3, 3, 3)


# ---------------------------------------------------------------------------
# init_params: the Flax init traced once, every tensor drawn in numpy


@pytest.fixture(scope="module")
def tiny_init():
    import jax
    from ps_jax.model import init_params

    with count_compiles() as seen:
        params = init_params(get_config("tiny"), jax.random.PRNGKey(5))
    return params, len(seen)


def test_init_params_compiles_nothing_and_matches_the_shapes(tiny_init):
    import jax

    params, compiles = tiny_init
    assert compiles == 0  # a jitted Flax init compiled ~1,000 RNG kernels: 150 s on 2 cores
    ref = traverse_util.flatten_dict(cv.reference_shapes(get_config("tiny")))
    flat = traverse_util.flatten_dict(params)
    assert set(flat) == set(ref) and len(flat) == 486
    for k, x in flat.items():
        assert isinstance(x, jax.Array) and x.shape == ref[k].shape and x.dtype == np.float32, k


def test_init_params_follow_each_layers_declared_distribution(tiny_init):
    """PyTorch's defaults by torch key (U(+-1/sqrt(fan_in)), fan_in = weight.shape[1] *
    kernel size; norms 1 / 0), DINOv2's tokens, LayerScale 1."""
    state = ck.params_to_state_dict(tiny_init[0])
    special = {}
    for key, x in state.items():
        x = np.asarray(x, np.float64)
        name = key.rsplit(".", 1)[-1]
        if key.endswith(("pos_embed", "cls_token", "mask_token")) or name == "gamma":
            special[key] = x
            continue
        weight = key[:-len("bias")] + "weight" if key.endswith("bias") else key
        if ck._LN.search(weight) and x.ndim == 1:
            np.testing.assert_array_equal(x, 1.0 if key == weight else 0.0, err_msg=key)
            continue
        bound = 1 / np.sqrt(np.prod(state[weight].shape[1:]))
        assert np.abs(x).max() <= np.float32(bound), key  # the bound as float32 holds it
        if x.size >= 64:  # 64 uniform draws all in the inner half: p = 2^-64
            assert np.abs(x).max() > 0.5 * bound, key
        if x.size >= 4096:
            assert abs(x.std() - bound / np.sqrt(3)) < 0.05 * bound / np.sqrt(3), key
    pos = special.pop("fnet.pretrained.pos_embed")
    assert abs(pos.std() - 0.02) < 0.002 and np.abs(pos).max() <= 2 * 0.02 / 0.87962566103423978 + 1e-7
    cls = special.pop("fnet.pretrained.cls_token")
    assert 0 < np.abs(cls).max() < 1e-5
    np.testing.assert_array_equal(special.pop("fnet.pretrained.mask_token"), 0)
    assert special and all(np.all(x == 1) for x in special.values())  # every LayerScale gamma


def test_init_params_seeds_and_streams(tiny_init):
    import jax
    from ps_jax.model import init_params

    cfg = get_config("tiny")
    again = init_params(cfg, 5)  # an int seed s draws what PRNGKey(s) draws
    other = init_params(cfg, 6)
    a, b, c = (traverse_util.flatten_dict(t) for t in (tiny_init[0], again, other))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    moved = [k for k in a if not np.array_equal(a[k], c[k])]
    constant = [k for k, x in a.items() if np.all(np.asarray(x) == 0) or np.all(np.asarray(x) == 1)]
    assert set(moved) == set(a) - set(constant) and len(constant) > 50  # norms, gammas, mask_token stay
    # each tensor has its own stream: tensors of one shape never repeat each other
    by_shape = {}
    for k in set(a) - set(constant):
        by_shape.setdefault(a[k].shape, []).append(k)
    same = [sorted(ks) for ks in by_shape.values() if len(ks) > 1]
    assert len(same) > 10
    for ks in same:
        assert not np.array_equal(a[ks[0]], a[ks[1]]), ks[:2]
    with pytest.raises(TypeError, match="outside jax.jit"):
        jax.jit(lambda k: init_params(cfg, k))(jax.random.PRNGKey(0))


def test_zero_init_variant_starts_its_prompt_blocks_at_zero():
    from ps_jax.config import get_config as gc
    from ps_jax.model import init_params

    state = ck.params_to_state_dict(init_params(gc("tiny").replace(prompt_block="zero_init"), 0))
    zero = [k for k in state if k.startswith("update_block.stereo_pru.0.resConfUnit") and ".1." in k]
    assert zero and all(not np.any(state[k]) for k in zero)
    assert np.abs(state["update_block.stereo_pru.0.resConfUnitStructure.0.conv.weight"]).max() > 0


def test_host_init_names_a_parameter_it_cannot_draw():
    import flax.linen as nn
    import jax

    from ps_jax import init as initializers
    from ps_jax.layers import Conv

    class Mixed(nn.Module):
        @nn.compact
        def __call__(self, x):
            x = Conv(4, 3, padding=1, name="ours")(x)
            return x * self.param("theirs", nn.initializers.ones, (4,))

    x = np.zeros((1, 8, 8, 3), np.float32)
    with pytest.raises(TypeError, match="parameter params/theirs was not made by a ps_jax.init initializer"):
        initializers.host_init(lambda k: Mixed().init(k, x), 0)
    # the records still work as plain Flax initializers, with the same distributions
    p = Conv(4, 3, padding=1).init(jax.random.PRNGKey(0), x)["params"]
    drawn = initializers.host_init(lambda k: Conv(4, 3, padding=1).init(k, x), 0)["params"]
    bound = 1 / np.sqrt(27)
    for t in (p, drawn):
        assert t["kernel"].shape == (3, 3, 3, 4) and np.abs(np.asarray(t["kernel"])).max() <= bound
    rng = np.random.default_rng(0)
    for rec, std in ((initializers.truncated_normal(0.02), 0.02), (initializers.normal(0.5), 0.5)):
        host, dev = rec.sample(rng, (200_000,)), np.asarray(rec(jax.random.PRNGKey(1), (200_000,)))
        for v in (host, dev):
            assert abs(v.std() - std) < 0.01 * std
        if rec.kind == "truncated_normal":
            assert np.abs(host).max() <= 2 * std / 0.87962566103423978 + 1e-9


def test_apply_checks_param_shapes_without_tracing_initializers(monkeypatch):
    """Applying a layer reads its existing parameters with a shape comparison: no
    jax.eval_shape of the initializer (Flax's check, one jit trace per parameter on
    every model trace), and a wrong shape is still Flax's error naming the parameter."""
    import flax
    import jax
    import jax.numpy as jnp

    from ps_jax.layers import Conv, Linear
    from ps_jax.model import forward, param_shapes

    x = jnp.ones((1, 8, 8, 4))
    good = {"kernel": jnp.ones((3, 3, 4, 6)), "bias": jnp.zeros(6)}
    calls = []
    real = jax.eval_shape
    monkeypatch.setattr(jax, "eval_shape", lambda *a, **k: calls.append(a) or real(*a, **k))
    y = Conv(6, 3, padding=1).apply({"params": good}, x)
    assert y.shape == (1, 8, 8, 6) and float(y[0, 4, 4, 0]) == 36.0  # 3x3x4 ones
    cfg = get_config("tiny")
    shapes = param_shapes(cfg)  # traced before counting: init itself may probe
    calls.clear()
    img = jax.ShapeDtypeStruct((1, 64, 128, 3), jnp.float32)
    jax.jit(lambda p, a, b: forward(p, cfg, a, b, 2)["disp"]).trace(shapes, img, img)
    assert calls == [], f"{len(calls)} jax.eval_shape calls while tracing the model"
    with pytest.raises(flax.errors.ScopeParamShapeError, match="kernel"):
        Conv(6, 3, padding=1).apply({"params": dict(good, kernel=jnp.ones((3, 3, 4, 5)))}, x)
    with pytest.raises(flax.errors.ScopeParamShapeError, match="bias"):
        Linear(6).apply({"params": {"kernel": jnp.ones((4, 6)), "bias": jnp.zeros(5)}}, x)
