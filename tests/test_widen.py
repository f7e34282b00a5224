"""train/widen.py: a narrow model grown into a wider preset computes the same disparity."""
from __future__ import annotations

import functools

import numpy as np
import pytest

from conftest import fast_jit
from ps_jax.config import PRESETS, ViTConfig
from ps_jax.model import forward
from ps_jax.tree import flatten
from train.widen import CORR_STEM, widen

H, W, ITERS = 64, 128, 4
MICRO = ViTConfig(32, 4, 2, layers=(0, 1, 2, 3))  # a 4-block ViT: the widths under test are elsewhere
NARROW = PRESETS["tiny"].replace(vit=MICRO)
WIDE = PRESETS["tiny-wide"].replace(vit=MICRO)


@functools.lru_cache(maxsize=None)
def _params():
    from ps_jax.bench import random_params
    return random_params(NARROW, 3)


@functools.lru_cache(maxsize=None)
def _fwd(cfg):
    return fast_jit(lambda p, a, b: forward(p, cfg, a, b, ITERS)["disp"])


def _pair(shift=9, seed=1):
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 255, (1, H, W + shift, 3)).astype(np.float32)
    base = (base + np.roll(base, 1, 2) + np.roll(base, 1, 1)) / 3
    return base[:, :, shift:], base[:, :, :W]


@pytest.fixture(scope="module")
def narrow_disp():
    left, right = _pair()
    return np.asarray(_fwd(NARROW)(_params(), left, right))


def _flat(p):
    return {"/".join(k): np.asarray(v) for k, v in flatten(p).items()}


def test_the_wide_preset_doubles_the_matching_and_stem_widths():
    assert WIDE.feat_dim == (16, 16, 24, 32) and WIDE.stem_dim == (8, 16, 16, 24, 32)
    assert WIDE.replace(feat_dim=NARROW.feat_dim, stem_dim=NARROW.stem_dim) == NARROW


def test_widened_weights_give_the_narrow_disparity(narrow_disp):
    """eps=0 is an exact embedding: the disparity agrees to float32 rounding; the
    default eps moves it by its eps^2 terms only."""
    left, right = _pair()
    exact = np.asarray(_fwd(WIDE)(widen(_params(), NARROW, WIDE, eps=0.0), left, right))
    assert np.abs(narrow_disp).mean() > 1.0  # a disparity map, not zeros
    assert np.abs(exact - narrow_disp).max() < 1e-3
    near = np.asarray(_fwd(WIDE)(widen(_params(), NARROW, WIDE), left, right))
    diff = np.abs(near - narrow_disp)
    assert 0 < diff.mean() < 0.02 and diff.max() < 0.5


def test_old_channels_are_kept_and_new_inputs_start_closed():
    old, new = _flat(_params()), _flat(widen(_params(), NARROW, WIDE))
    assert set(old) == set(new)
    # a corner embedding: stem_1_0 reads stem_0's 4 -> 8 channels and writes 8 -> 16
    k_old, k_new = old["stem_1_0/conv/kernel"], new["stem_1_0/conv/kernel"]
    assert k_new.shape == (3, 3, 8, 16)
    np.testing.assert_array_equal(k_new[:, :, :4, :8], k_old)
    assert np.all(k_new[:, :, 4:, :] == 0)  # nothing reads stem_0's new channels yet
    assert np.abs(k_new[:, :, :4, 8:]).mean() > 0.01  # the new outputs have a fresh init
    # the descriptor's input is cat(feats[0], stems[1]): each block lands at its new offset
    d_old, d_new = old["desc_0/conv/kernel"], new["desc_0/conv/kernel"]
    assert d_new.shape[2] == 16 + 16
    np.testing.assert_array_equal(d_new[:, :, 0:8, :16], d_old[:, :, 0:8])  # feats[0]
    np.testing.assert_array_equal(d_new[:, :, 16:24, :16], d_old[:, :, 8:16])  # stems[1]
    assert np.all(d_new[:, :, 8:16] == 0) and np.all(d_new[:, :, 24:32] == 0)
    # the descriptor's outputs: group g's two old channels stay in group g (slots 4g, 4g+1)
    o_old, o_new = old["desc_1/kernel"], new["desc_1/kernel"]
    for j in range(8):
        np.testing.assert_array_equal(o_new[..., :16, (j // 2) * 4 + j % 2], o_old[..., :16, j])
    fresh = o_new[..., :16, [2, 3, 6, 7, 10, 11, 14, 15]]
    assert 0 < np.abs(fresh).max() < 0.1 * np.abs(o_old).max()  # small: the correlations barely move
    # the group mean runs over twice the channels; the volume's first conv doubles to match
    np.testing.assert_allclose(new[CORR_STEM], 2 * old[CORR_STEM], rtol=1e-6)


def test_widen_refuses_what_it_cannot_grow():
    with pytest.raises(ValueError, match="only grows feat_dim"):
        widen({}, WIDE, NARROW)  # shrinking
    with pytest.raises(ValueError, match="features"):
        widen({}, NARROW, WIDE.replace(features=64))
    with pytest.raises(ValueError, match="gwc_group"):
        widen({}, NARROW, WIDE.replace(gwc_group=8))


def test_the_wider_preset_grows_the_eighth_and_sixteenth_resolution_widths_exactly():
    """tiny-wider widens the feature-transfer net and the stem at 1/8 and 1/16 as well;
    grown from tiny-wide weights it computes their disparity (the descriptor is not
    widened, so no eps terms)."""
    wider = PRESETS["tiny-wider"].replace(vit=MICRO)
    assert wider.feat_dim == (16, 32, 48, 32) and wider.stem_dim == (8, 16, 32, 48, 32)
    left, right = _pair()
    from ps_jax.bench import random_params

    p = random_params(WIDE, 4)
    base = np.asarray(_fwd(WIDE)(p, left, right))
    grown = widen(p, WIDE, wider)
    assert _flat(grown)["cnet_2_0/conv/kernel"].shape[2] == 48 + 48  # cat(feats[2], stems[3])
    assert np.abs(base).mean() > 1.0
    assert np.abs(np.asarray(_fwd(wider)(grown, left, right)) - base).max() < 1e-3


def test_the_command_writes_what_the_run_trains_from(tmp_path, capsys):
    from ps_jax import convert
    from train import widen as widen_module

    from ps_jax.bench import random_params

    tiny, wide = PRESETS["tiny"], PRESETS["tiny-wide"]  # the command grows into a named preset
    narrow = random_params(tiny, 3)
    src = tmp_path / "narrow.safetensors"
    convert.save_torch(src, narrow, cfg=tiny)
    out = tmp_path / "wide.safetensors"
    assert widen_module.main([str(src), "--preset", "tiny-wide", "--out", str(out), "--seed", "7"]) == 0
    params, cfg, _ = convert.load_params(out)
    assert cfg.replace(max_disp=wide.max_disp) == wide and cfg.max_disp == tiny.max_disp
    want = _flat(widen(narrow, tiny, wide, seed=7))
    got = _flat(params)
    assert set(got) == set(want)
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    # the input is never replaced, and a preset it cannot grow into is one line, exit 2
    assert widen_module.main([str(src), "--preset", "tiny-wide", "--out", str(src)]) == 2
    assert widen_module.main([str(out), "--preset", "tiny", "--out", str(tmp_path / "x.safetensors")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == f"train.widen: --out {src} is the input; a run's start never replaces its checkpoint"
    assert err[1].startswith("train.widen: widen() only grows feat_dim")
    assert not (tmp_path / "x.safetensors").exists()
