"""The recurrent-unit interface: every ablation variant initialises, runs and trains;
adaptive iterations (while_loop) agree with the scan and stop early."""
from __future__ import annotations

import functools

import jax
import numpy as np
import pytest
from flax import traverse_util

from ps_jax.config import PRESETS, ViTConfig
from conftest import fast_jit
from ps_jax.model import forward, param_shapes

VARIANTS = ["tiny", "tiny-convgru", "tiny-pru-noprompt", "tiny-pru-motion", "tiny-pru-prompts",
            "tiny-pru-random-init", "tiny-prompt-merged", "tiny-prompt-zero-init"]
INIT_ONLY = {"pru_init": "dav2", "prompt_block": "separate"}  # fields that change init, not forward
H, W = 64, 96
ITERS = 5  # one compiled scan per structural variant, shared by the tests


def _micro(name):
    """The variant at tiny width with a 4-block ViT: the refinement is what differs."""
    return PRESETS[name].replace(vit=ViTConfig(32, 4, 2, layers=(0, 1, 2, 3)))


def _structural(cfg):
    """The config whose forward equals cfg's (zero_init / random PRU init only change init)."""
    return cfg.replace(**INIT_ONLY) if cfg.prompt_block in ("separate", "zero_init") else cfg.replace(pru_init="dav2")


def _pair(b=1, shift=6, seed=0):
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 255, (b, H, W + shift, 3)).astype(np.float32)
    base = (base + np.roll(base, 1, 2) + np.roll(base, 1, 1)) / 3  # some spatial correlation
    return base[:, :, shift:], base[:, :, :W], np.full((b, H, W), float(shift), np.float32)


def _flat(p):
    return {"/".join(k): v for k, v in traverse_util.flatten_dict(p).items()}


@functools.lru_cache(maxsize=None)
def _params(name, seed=0):
    """Random weights of the right shapes without a compiled init (these tests are
    about the forward): the benchmark's numpy PyTorch-default init."""
    from ps_jax.bench import random_params
    return random_params(_micro(name), seed)


@functools.lru_cache(maxsize=None)
def _fwd(cfg, iters, adaptive=False):
    """One compiled forward per (structural config, iters, mode); tol is traced."""
    if adaptive:
        return fast_jit(lambda p, a, b, tol: forward(p, cfg, a, b, iters, tol=tol))
    return fast_jit(lambda p, a, b: forward(p, cfg, a, b, iters))


@pytest.fixture(scope="module")
def shapes():
    return {n: _flat(param_shapes(PRESETS[n]))
            for n in VARIANTS}


def test_variant_param_trees(shapes):
    base = set(shapes["tiny"])
    ub = lambda n: {k for k in shapes[n] if k.startswith("update_block/")}
    gru = shapes["tiny-convgru"]
    assert not any(k.startswith("update_block/stereo_pru") for k in gru)
    assert {f"update_block/gru_{i}/conv{g}/kernel" for i in range(3) for g in "zrq"} <= set(gru)
    assert not any(k.startswith(("conf_", "cnet_3", "hnet_3")) for k in gru)  # no fusion, 3 levels
    assert gru["update_block/gru_0/convz/kernel"].shape == (3, 3, 32 + 32 + 32, 32)  # [h, motion, up(h1)]
    assert gru["update_block/gru_2/convz/kernel"].shape == (3, 3, 32 + 32, 32)  # [h, pool(h1)]
    assert gru["update_block/context_zqr_0/kernel"].shape == (3, 3, 32, 96)
    noprompt = ub("tiny-pru-noprompt")
    assert not any("resConfUnitStructure" in k or "resConfUnitMotion" in k or "structure_encoder" in k
                   for k in noprompt)
    assert shapes["tiny-pru-noprompt"]["update_block/update_0_0/conv/kernel"].shape == (3, 3, 64, 32)
    assert shapes["tiny"]["update_block/update_0_0/conv/kernel"].shape == (3, 3, 96, 32)
    motion = ub("tiny-pru-motion")
    assert any("resConfUnitMotion" in k for k in motion) and not any("Structure" in k for k in motion)
    merged = shapes["tiny-prompt-merged"]
    assert merged["update_block/stereo_pru_0/resConfUnitPrompt_0/conv/kernel"].shape == (3, 3, 64, 32)
    # Initialisation-only variants keep the released key layout.
    for n in ("tiny-pru-random-init", "tiny-prompt-zero-init"):
        assert set(shapes[n]) == base
    assert not any(k.startswith("conf_") for k in shapes["tiny-pru-prompts"])


def test_zero_init_prompt_block_starts_closed():
    from ps_jax.model import init_unit_params
    pru0 = init_unit_params(_micro("tiny-prompt-zero-init"), jax.random.PRNGKey(0), H, W)["stereo_pru_0"]
    for cue in ("Structure", "Motion"):
        for leaf in jax.tree_util.tree_leaves(pru0[f"resConfUnit{cue}_1"]):
            assert np.all(np.asarray(leaf) == 0)
        assert np.abs(np.asarray(pru0[f"resConfUnit{cue}_0"]["conv"]["kernel"])).max() > 0


def test_every_variant_runs_and_differs():
    left, right, _ = _pair(b=2)
    out = {}
    for n in VARIANTS:
        cfg = _structural(_micro(n))
        out[n] = np.asarray(_fwd(cfg, ITERS)(_params(n), left, right)["disp"])
        assert out[n].shape == (2, H, W) and np.isfinite(out[n]).all(), n
    for n in VARIANTS[1:]:  # every structural variant computes another function of the pair
        if n not in ("tiny-pru-random-init", "tiny-prompt-zero-init"):  # same forward, other init
            assert np.abs(out[n] - out["tiny"]).max() > 1e-4, n


@pytest.mark.parametrize("name", ["tiny", "tiny-convgru"])
def test_while_loop_equals_scan_bitwise(name):
    """tol=None is the scan; the while_loop that never stops (tol=0) gives the same bits."""
    cfg, p = _micro(name), _params(name)
    left, right, _ = _pair(b=2)
    scan = _fwd(cfg, ITERS)(p, left, right)
    loop = _fwd(cfg, ITERS, True)(p, left, right, 0.0)
    assert np.asarray(loop["iters_used"]).tolist() == [ITERS, ITERS]
    a, b = np.asarray(scan["disp"]), np.asarray(loop["disp"])
    if name == "tiny":  # the released unit: the same bits
        assert np.array_equal(a, b)
        assert np.array_equal(np.asarray(scan["disp_iters"][-1]), np.asarray(loop["disp_last"]))
    else:  # XLA fuses the GRU's loop body differently: float32 rounding apart (measured 3.5e-7)
        assert np.abs(a - b).max() <= 2e-6 * np.abs(a).max()


def test_tol_stops_each_image_early():
    """With a tolerance between the two images' update sizes, one stops first and
    keeps exactly the disparity the scan had after that many iterations."""
    cfg, p = _micro("tiny"), _params("tiny")
    left, right, _ = _pair(b=2)
    left, right = left.copy(), right.copy()
    left[1] = left[1, :, ::-1]  # a second, different pair
    right[1] = right[1, :, ::-1]
    scan = _fwd(cfg, ITERS)(p, left, right)
    step = np.abs(4 * np.asarray(scan["delta_iters"])).mean(axis=(2, 3))  # [iters, B]
    first = lambda i, tol: next((k + 1 for k in range(ITERS) if step[k, i] < tol), ITERS)
    vals = np.unique(step.astype(np.float64))
    mids = (vals[1:] + vals[:-1]) / 2  # far from every update size: no rounding ties
    tol = float(next(t for t in mids if first(0, t) != first(1, t)))  # splits the two images
    out = _fwd(cfg, ITERS, True)(p, left, right, tol)
    used = np.asarray(out["iters_used"]).tolist()
    assert used == [first(0, tol), first(1, tol)] and used[0] != used[1]
    for i, k in enumerate(used):
        np.testing.assert_array_equal(np.asarray(out["disp_last"])[i], np.asarray(scan["disp_iters"])[k - 1, i])
    once = _fwd(cfg, ITERS, True)(p, left, right, 1e9)
    assert np.asarray(once["iters_used"]).tolist() == [1, 1]


def test_predict_tol_returns_iterations():
    import ps_jax
    m = ps_jax.Model(_params("tiny"), _micro("tiny"))
    left, right, _ = _pair(b=1)
    disp, used = m.predict(left[0], right[0], iters=6, tol=1e9)
    assert disp.shape == (H, W) and used == 1 and np.isfinite(disp).all()
    with pytest.raises(ValueError, match="tol"):
        m.predict(left[0], right[0], iters=2, tol=-1.0)


@functools.lru_cache(maxsize=None)
def _train_step(cfg, frozen):
    """The step with the `frozen` top-level params held constant."""
    from train.step import StepConfig, make_step
    sc = StepConfig(lr=1e-3, constant_lr=True, iters=2, max_disp=64, unroll=True, freeze=frozen)
    return sc, fast_jit(make_step(cfg, sc))


@pytest.mark.parametrize("name", VARIANTS)
def test_variant_trains(name):
    """Seven optimizer steps of the recurrent unit alone on one fixed batch: the loss is
    finite and goes down. The encoder, every variant's same, stays frozen (it trains in
    test_train_step.py), so the compiled step holds no gradient of it: a third of the
    compile time."""
    from train.step import init_state
    cfg = _micro(name)
    params = _params(name, 1)
    sc, step = _train_step(_structural(cfg), tuple(sorted(k for k in params if k != "update_block")))
    left, right, disp = _pair(b=2)
    batch = {"left": left, "right": right, "disp": disp, "valid": np.ones_like(disp)}
    state, const = init_state(params, cfg, sc)
    trained = set(traverse_util.flatten_dict(state.params))
    unit = {k for k in traverse_util.flatten_dict(params) if k[0] == "update_block"}
    assert trained <= unit and len(trained) > 0.8 * len(unit), (len(trained), len(unit))
    losses = []
    for _ in range(7):
        state, m = step(state, const, batch)
        losses.append(float(m["loss"]))
    assert np.all(np.isfinite(losses)), losses
    assert losses[-1] < 0.8 * losses[0], losses


@pytest.mark.parametrize("name", ["tiny", "tiny-pru-motion"])
def test_level0_gate_and_prompt_convolutions_read_each_cue_once(name):
    """The PRU's level 0 computes its gate's convolution over cat(x0, cues) as one product
    per input, a cue's shared with its prompt block's: the same gate and prompt
    convolutions as the layers applied as named (float32 rounding)."""
    from ps_jax.layers import norm_act
    from ps_jax.pru import PRUUnit

    cfg = _micro(name)
    unit = PRUUnit(cfg.features, cfg.mask_channels, structure_prompt=cfg.structure_prompt,
                   motion_prompt=cfg.motion_prompt)
    V = {"params": _params(name)["update_block"]}
    rng = np.random.default_rng(3)
    f, shape = cfg.features, (2, 16, 24, cfg.features)
    x0 = rng.standard_normal(shape).astype(np.float32)
    cues = {"Motion": rng.standard_normal(shape).astype(np.float32)}
    if cfg.structure_prompt:
        cues["Structure"] = rng.standard_normal(shape).astype(np.float32)
    z, convs = unit.apply(V, x0, cues, method="_level0_convs")
    ref = unit.apply(V, 0, np.concatenate([x0] + [cues[k] for k in ("Structure", "Motion") if k in cues], -1),
                     method="_gate")
    np.testing.assert_allclose(z, ref, rtol=0, atol=2e-6)
    prompts = unit.apply(V, method=lambda m: m.stereo_pru[0].prompts)
    assert sorted(convs) == sorted(prompts) and len(prompts) == (2 if cfg.structure_prompt else 1)
    for p in prompts:
        blk = V["params"]["stereo_pru_0"][f"resConfUnit{p}_0"]["conv"]["kernel"]
        direct = jax.lax.conv_general_dilated(cues[p], np.asarray(blk), (1, 1), ((1, 1), (1, 1)),
                                              dimension_numbers=("NHWC", "HWIO", "NHWC"))
        np.testing.assert_allclose(norm_act(convs[p]), norm_act(direct), rtol=0, atol=2e-5)
        assert float(np.abs(direct).max()) > 0.1  # a real convolution, not zeros


def test_structure_context_takes_its_half_of_the_fusing_convolution_once():
    """The prompt encoder's fusing 3x3 convolution over cat(context, disparity branch),
    with the context's part applied once (`fuse_context`) and the rest per call, gives
    the concatenated form's output (float32 rounding)."""
    from ps_jax.prompts import PromptEncoder

    enc = PromptEncoder(16, 31)
    rng = np.random.default_rng(5)
    c_in = rng.standard_normal((2, 12, 20, 32)).astype(np.float32)
    d = rng.uniform(0, 3, (2, 12, 20)).astype(np.float32)
    V = enc.init(jax.random.PRNGKey(1), np.zeros((2, 12, 20, 16), np.float32), d)
    V = {"params": dict(V["params"], **enc.init(jax.random.PRNGKey(2), c_in, method="context")["params"])}
    c = enc.apply(V, c_in, method="context")
    whole = enc.apply(V, c, d)
    split = enc.apply(V, enc.apply(V, c, method="fuse_context"), d, fused=True)
    np.testing.assert_allclose(split, whole, rtol=0, atol=2e-6)
    assert float(np.abs(whole).max()) > 0.1 and float((whole > 0).mean()) > 0.2
    assert V["params"]["conv"]["kernel"].shape == (3, 3, 32, 31)  # one kernel, as the checkpoints hold it
    with pytest.raises(ValueError, match="fuse_context"):
        enc.apply(V, c, d, fused=True)  # the context branch's output, not its fused part
