"""Loading without an eager Flax init: shapes by jax.eval_shape, fresh tensors in numpy."""
from __future__ import annotations

import time

import numpy as np
from flax import traverse_util
import pytest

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
