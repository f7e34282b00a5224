"""Checkpoints of the ablation variants: the variant is read back from the tensor
names or the stored config, a mismatch names the differing field, DAv2 init obeys
pru_init / the unit."""
from __future__ import annotations

import jax
import numpy as np
import pytest

import ps_jax
from ps_jax import torch_layout as ck
from ps_jax import convert as cv
from ps_jax.config import PRESETS
from ps_jax.model import param_shapes


def _zeros_state(name):
    shapes = param_shapes(PRESETS[name])
    return ck.params_to_state_dict(jax.tree_util.tree_map(lambda s: np.zeros(s.shape, np.float32), shapes))


@pytest.mark.parametrize("name", ["tiny", "tiny-convgru", "tiny-pru-noprompt", "tiny-pru-motion",
                                  "tiny-pru-prompts", "tiny-prompt-merged"])
def test_variant_inferred_from_tensor_names(name):
    cfg = cv.infer_config(_zeros_state(name))
    want = PRESETS[name]
    for k in ("recurrent_unit", "structure_prompt", "motion_prompt", "fusion", "prompt_block"):
        assert getattr(cfg, k) == getattr(want, k), k


def test_mismatched_preset_names_the_field():
    state = _zeros_state("tiny-convgru")
    with pytest.raises(ck.CheckpointError, match=r"recurrent_unit: checkpoint 'convgru', requested 'pru'"):
        cv.infer_config(state, preset="tiny")
    with pytest.raises(ck.CheckpointError, match=r"prompt_block: checkpoint 'merged', requested 'separate'"):
        cv.infer_config(_zeros_state("tiny-prompt-merged"), preset="tiny")


def test_export_carries_its_config(tmp_path):
    cfg = PRESETS["tiny-prompt-zero-init"]
    params = jax.tree_util.tree_map(
        lambda s: np.full(s.shape, 0.01, np.float32),
        param_shapes(cfg))
    path = tmp_path / "zero_init.safetensors"
    cv.save_torch(path, params, cfg=cfg)
    assert cv.stored_config(path) == cfg
    m = ps_jax.load_model(path)
    assert m.config.prompt_block == "zero_init" and m.config.variant() == cfg.variant()
    # zero_init leaves no trace in the names: only the stored config can refuse it
    with pytest.raises(ck.CheckpointError, match=r"prompt_block: checkpoint 'zero_init', requested 'separate'"):
        ps_jax.load_model(path, preset="tiny")
    assert cv.stored_config(tmp_path / "x.pth") is None


def test_dav2_init_follows_pru_init_and_unit(tiny_dir):
    dav2 = cv.read_state_dict(tiny_dir / "depth_anything_v2_tiny.pth")
    base = cv.infer_config(dav2)
    copied = "update_block.stereo_pru.1.resConfUnit2.conv1.weight"
    src = dav2["depth_head.scratch.refinenet2.resConfUnit2.conv1.weight"]
    rnd = ck.params_to_state_dict(cv.init_from_dav2(dav2, base.replace(pru_init="random")))
    assert not np.array_equal(rnd[copied], src)
    assert np.array_equal(rnd["fnet.pretrained.pos_embed"], dav2["pretrained.pos_embed"])
    gru_cfg = base.replace(recurrent_unit="convgru", structure_prompt=False, fusion="none")
    gru = ck.params_to_state_dict(cv.init_from_dav2(dav2, gru_cfg))
    assert not any(k.startswith("update_block.stereo_pru") for k in gru)
    assert np.array_equal(gru["fnet.stereo_head.scratch.refinenet2.resConfUnit2.conv1.weight"], src)
    assert np.array_equal(gru["fnet.mono_head.projects.0.weight"], dav2["depth_head.projects.0.weight"])


def test_dav2_init_of_zero_init_prompts(tiny_dir):
    dav2 = cv.read_state_dict(tiny_dir / "depth_anything_v2_tiny.pth")
    cfg = cv.infer_config(dav2).replace(prompt_block="zero_init")
    got = ck.params_to_state_dict(cv.init_from_dav2(dav2, cfg))
    for cue in ("Structure", "Motion"):
        assert not np.any(got[f"update_block.stereo_pru.0.resConfUnit{cue}.1.weight"])
        assert not np.any(got[f"update_block.stereo_pru.0.resConfUnit{cue}.1.bias"])
        assert np.any(got[f"update_block.stereo_pru.0.resConfUnit{cue}.0.conv.weight"])
