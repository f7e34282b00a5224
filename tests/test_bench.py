"""ps_jax.bench pieces: FLOP accounting, the 3-D op switch, random weights, arguments
(no timing assertions)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import traverse_util
import pytest

from ps_jax import bench
from ps_jax import torch_layout as ck
from ps_jax import convert
from ps_jax.config import get_config
from ps_jax.model import forward


@pytest.fixture(scope="module")
def tiny():
    cfg = get_config("tiny")
    return bench.random_params(cfg), cfg


def test_random_params_fit_the_model(tiny):
    params, cfg = tiny
    flat, ref = traverse_util.flatten_dict(params), traverse_util.flatten_dict(convert.reference_shapes(cfg))
    assert set(flat) == set(ref) and all(flat[k].shape == ref[k].shape for k in ref)
    assert all(np.all(np.isfinite(v)) and np.any(v != 0) for k, v in flat.items() if k[-1] != "bias")


def test_flop_accounting_is_consistent(tiny):
    """Fixed part and one iteration are positive, and the fully unrolled 3-iteration
    program costs fixed + 3 x per-iteration (XLA counts a loop body once)."""
    params, cfg = tiny
    f = bench.flop_accounting(params, cfg, 64, 128)
    assert f["fixed_gflop"] > 0.05 and f["per_iter_gflop"] > 0.01, f
    x = jax.ShapeDtypeStruct((1, 64, 128, 3), jnp.float32)
    ucfg = cfg.replace(unroll=True)
    lowered = jax.jit(lambda p, l, r: forward(p, ucfg, l, r, 3)["disp"]).lower(params, x, x)
    three = bench._flops(lowered.cost_analysis()) / 1e9
    assert three == pytest.approx(f["fixed_gflop"] + 3 * f["per_iter_gflop"], rel=0.01)
    # batch 2 doubles the work (to the loop bookkeeping)
    f2 = bench.flop_accounting(params, cfg, 64, 128, batch=2)
    assert f2["per_iter_gflop"] == pytest.approx(2 * f["per_iter_gflop"], rel=0.01)
    fit = bench._fit([dict(iters=1, seconds=0.3), dict(iters=3, seconds=0.5)], f)
    assert fit["fixed_s"] == pytest.approx(0.2) and fit["per_iter_s"] == pytest.approx(0.1)
    assert fit["per_iter_gflop_per_s"] == pytest.approx(round(f["per_iter_gflop"] / 0.1, 1), rel=1e-3)


def _convs(jaxpr):
    """Operand ranks of every convolution in a jaxpr, nested ones included."""
    from jax.extend.core import jaxprs_in_params
    out = []
    for e in jaxpr.eqns:
        if e.primitive.name == "conv_general_dilated":
            out.append(e.invars[0].aval.ndim)
        for sub in jaxprs_in_params(e.params):
            out += _convs(sub)
    return out


def test_hourglass_op_switch():
    """"native" really runs XLA's 3-D convolutions (rank-5 operands), "folded" none,
    and both compute the same volume."""
    cfg = get_config("tiny")
    g, d, hh, ww = cfg.gwc_group, cfg.num_disp, 8, 16
    rng = np.random.default_rng(0)
    vol = jnp.asarray(rng.standard_normal((1, d, hh, ww, g)), jnp.float32)
    feats = [jnp.asarray(rng.standard_normal((1, hh >> i, ww >> i, c)), jnp.float32)
             for i, c in enumerate(cfg.feat_dim)]
    p = bench.hourglass_params(g, vol, feats)
    folded, native = bench.hourglass_apply("folded"), bench.hourglass_apply("native")
    ranks = {name: _convs(jax.make_jaxpr(fn)(p, vol, feats).jaxpr) for name, fn in
             (("folded", folded), ("native", native))}
    assert 5 not in ranks["folded"] and ranks["native"].count(5) >= 8, ranks
    a, b = np.asarray(jax.jit(folded)(p, vol, feats)), np.asarray(jax.jit(native)(p, vol, feats))
    assert np.abs(a - b).max() <= 1e-4 * max(np.abs(a).max(), 1.0)
    with pytest.raises(ValueError, match="ops3d"):
        bench.hourglass_apply("cudnn")


def test_size_arguments(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--preset", "tiny", "--size", "65", "128"])
    assert "--size must be multiples of 32" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--size", "64x128"])


def test_stage_programs_nest_and_add_up(tiny):
    """Each stage program runs, and the costs nest: the FNet costs at least its ViT and
    heads, the initial stage at least the FNet, the 0-iteration model at least that."""
    params, cfg = tiny
    progs = bench.stage_programs(params, cfg, 64, 128)
    assert list(progs) == ["vit", "mono_head", "stereo_head", "feat_transfer", "fnet", "initial_stage", "iters_0"]
    # the compiled programs' costs, as the benchmark reports them
    g = {k: bench._flops(fn.lower(*a).compile().cost_analysis()) / 1e9 for k, (fn, a) in progs.items()}
    assert all(v > 0 for v in g.values()), g
    parts = g["vit"] + g["mono_head"] + g["stereo_head"] + g["feat_transfer"]
    assert g["fnet"] == pytest.approx(parts, rel=0.02)
    assert g["iters_0"] >= g["initial_stage"] >= g["fnet"]
    disp = progs["iters_0"][0](*progs["iters_0"][1])
    assert disp.shape == (1, 64, 128) and bool(jnp.all(jnp.isfinite(disp)))


def test_bench_compiles_with_the_library_options_unless_asked_for_xlas(monkeypatch):
    from ps_jax import bench, xla_options

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(xla_options, "cpu_has_avx512", lambda: False)
    off = {xla_options.YNN_FUSION: ""}
    assert bench._options(get_config("tiny"), "library") == bench._options(get_config("small"), "library") == off
    monkeypatch.setattr(xla_options, "cpu_has_avx512", lambda: True)
    assert bench._options(get_config("small"), "library") == {} == bench._options(get_config("tiny"), "xla")


def test_bench_runs_dinov2_on_its_own_where_predict_does_and_can_turn_winograd_off(tiny, monkeypatch):
    from ps_jax import winograd, xla_options

    params, cfg = tiny
    rng = np.random.default_rng(0)
    left = jnp.asarray(rng.uniform(0, 255, (1, 64, 128, 3)).astype(np.float32))
    right = jnp.roll(left, -4, axis=2)
    one, _, temp, backbone = bench._compiled_forward(params, cfg, left, right, 3, "library", "library")
    assert backbone is None and temp > 0
    monkeypatch.setattr(xla_options, "backbone_options", lambda cfg, *a, **k: ())
    split, _, _, backbone = bench._compiled_forward(params, cfg, left, right, 3, "library", "library")
    assert backbone == ()
    np.testing.assert_allclose(np.asarray(split(params, left, right)), np.asarray(one(params, left, right)),
                               rtol=0, atol=1e-4)
    shape = ((1, 64, 128, 256), (3, 3, 256, 256), np.float32)
    with bench._convolutions("xla"):
        assert winograd.plan(*shape, avx512=False) is None
    assert winograd.plan(*shape, avx512=False) == (16, 64)  # restored after the block
