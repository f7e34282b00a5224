"""Training-mode parity on the tiny training golden: the full-resolution initial
disparity, the 4 predictions, the loss and the gradient of every trainable tensor,
in float32 and with the whole model in float64."""
import functools
import json
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import ROOT, _golden, _tiny_params, nhwc, rel_err, subprocess_env
from ps_jax import torch_layout as ck
from ps_jax.loss import sequence_loss
from ps_jax.model import forward

pytestmark = pytest.mark.slow  # the training program compiles twice (float32, float64)

FROZEN = ("pretrained", "mono_head")
CASE = "case_train_64x128_b2"
# Pixel noise of 1e-3 grey levels (1/1000 of the 8-bit step), one draw per seed, used to
# measure how far this fixture pins each gradient at all (see test_gradients).
PROBE_NOISE = 1e-3
PROBE_SEEDS = (1, 2, 3)
STRICT = 1e-4
# Declared tensors that may be accepted by spread, each with a cap on the error. The
# hourglass (one unit of its conv3_up output sits 1.2e-6 from a leaky-ReLU kink) and
# everything feeding it: measured up to 4.9e-2 (conv3_up itself), spread up to 1.3e-1.
UPSTREAM_OF_KINK = ("hourglass.", "desc.", "stem.", "fnet.feat_transfer.", "fnet.stereo_head.")
UPSTREAM_CAP = 6e-2
# The iterations' path (hidden-state init, context, update block): measured up to 4.6e-3.
ITERATIONS = ("update_block.", "cnet.", "hnet.")
ITERATIONS_CAP = 1e-2
# measured: 79 of 230 within 1e-4 on XLA:CPU; a few may move with another backend's rounding
STRICT_FLOOR = 75
# Float64 (test_gradients_float64): measured worst 2.3e-5 in the hourglass; 219 of 230
# within 1e-4; the other 11 lie on the structure-prompt path (up to 7.6e-3).
F64_HOURGLASS = 5e-5
F64_FLOOR = 215
F64_STRUCTURE = ("update_block.structure_encoder.", "update_block.stereo_pru.0.resConfUnitStructure.")
F64_CAP = 1e-2


def _split(params):
    frozen = {k: v for k, v in params["fnet"].items() if k in FROZEN}
    train = dict(params)
    train["fnet"] = {k: v for k, v in params["fnet"].items() if k not in FROZEN}
    return train, frozen


def _grad_fn(cfg, frozen, gt, valid):
    def loss_fn(tp, left, right):
        full = dict(tp)
        full["fnet"] = {**tp["fnet"], **frozen}
        out = forward(full, cfg, left, right, 4, train=True)
        loss, met = sequence_loss(out["init_disp_up"], out["disp_up_iters"], gt, valid, 64)
        return loss, (out, met)

    return jax.jit(jax.value_and_grad(loss_fn, has_aux=True))


def _np(t):
    return jax.tree_util.tree_map(np.asarray, t)


@functools.lru_cache(maxsize=None)
def _run():
    params, cfg = _tiny_params()
    z = _golden(CASE)
    gt, valid = jnp.asarray(z["gt_disp"][:, 0]), jnp.asarray(z["valid"][:, 0])
    train, frozen = _split(params)
    step = _grad_fn(cfg, frozen, gt, valid)
    left, right = nhwc(z["left"]), nhwc(z["right"])
    (loss, (out, met)), grads = step(train, left, right)
    probes = []
    for seed in PROBE_SEEDS:
        noise = np.random.default_rng(seed).standard_normal(left.shape).astype(np.float32) * PROBE_NOISE
        probes.append(ck.params_to_state_dict(_np(step(train, left + noise, right)[1])))
    return float(loss), _np(out), _np(met), ck.params_to_state_dict(_np(grads)), probes


# The model casts to float32 in its numerically sensitive spots (softmax, norms,
# regression); this process alone turns that type into float64, x64 on, and runs the
# same training forward and gradient on the same weights and pair.
_F64 = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    jnp.float32 = jnp.float64
    import numpy as np
    sys.path.insert(0, "tests")
    import conftest, test_train_mode as T
    from ps_jax import torch_layout as ck
    params, cfg = conftest._tiny_params()
    object.__setattr__(cfg, "dtype", "float64")  # the config only offers float32 / bfloat16
    params = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params)
    z = conftest._golden(T.CASE)
    train, frozen = T._split(params)
    f64 = lambda a: np.asarray(a, np.float64)
    step = T._grad_fn(cfg, frozen, f64(z["gt_disp"][:, 0]), f64(z["valid"][:, 0]))
    (loss, (out, _)), grads = step(train, f64(conftest.nhwc(z["left"])), f64(conftest.nhwc(z["right"])))
    assert out["init_disp_up"].dtype == np.float64, out["init_disp_up"].dtype
    g = ck.params_to_state_dict(jax.tree_util.tree_map(np.asarray, grads))
    assert all(v.dtype == np.float64 for v in g.values())
    errs = {k[5:]: conftest.rel_err(g[k[5:]], z[k]) for k in z if k.startswith("grad/")}
    print(json.dumps({"loss": float(loss), "errs": errs}))
""")


@functools.lru_cache(maxsize=None)
def _run_f64():
    r = subprocess.run([sys.executable, "-c", _F64], cwd=ROOT, env=subprocess_env(), capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def run(tiny_params, golden):
    return _run()


def test_forward_outputs(run, golden):
    z = golden(CASE)
    loss, out, met, _, _ = run
    assert abs(loss - float(z["loss"])) / float(z["loss"]) < 1e-5
    assert rel_err(met["terms"], z["loss_terms"]) < 1e-5
    assert np.abs(out["init_disp_up"] - z["init_disp_up"][:, 0]).max() < 1e-3
    for k in range(4):
        assert np.abs(out["disp_up_iters"][k] - z[f"disp_up_iter{k:02d}"][:, 0]).max() < 1e-3
        assert np.abs(out["disp_iters"][k] - z[f"disp_iter{k:02d}"][:, 0]).max() < 1e-3
    for name in ("EPE", "1px", "3px", "5px"):
        ours = float(met["epe" if name == "EPE" else name])
        assert abs(ours - float(z[f"metric_{name}"])) <= 1e-5 * max(1.0, abs(float(z[f"metric_{name}"])))


def test_gradient_set(run, golden):
    """Exactly the tensors upstream gives a gradient get one; the others get zeros
    (conf only reaches the detached fused disparity; 14 tensors are never used)."""
    z = golden(CASE)
    grads = run[3]
    with_grad = {k[5:] for k in z if k.startswith("grad/")}
    without = {str(s) for s in z["grad_no_grad_keys"]}
    assert len(with_grad) == 230 and len(without) == 17
    assert set(grads) == with_grad | without  # trainable = everything but ViT and mono head
    assert all(np.all(grads[k] == 0) for k in without)
    assert all(np.any(grads[k] != 0) for k in with_grad)


def _cap(k):
    """The largest error a spread may excuse for tensor k (0: must be strict)."""
    if k.startswith(UPSTREAM_OF_KINK):
        return UPSTREAM_CAP
    if k.startswith(ITERATIONS):
        return ITERATIONS_CAP
    return 0.0


def test_gradients(run, golden):
    """Every gradient within 1e-4 relative of the original's, except declared tensors
    whose fixture gradient our own float32 gradient cannot pin: those may instead lie
    within the largest spread that input noise (3 draws) causes in our gradients, and
    never beyond their set's cap.

    The fixture's loss is a kinked function of its inputs (ReLUs; one unit of the
    hourglass's conv3_up output sits 1.2e-6 from the leaky-ReLU kink, under float32
    noise), so the hourglass gradients and those upstream of it move by up to ~1e-1
    relative when the input pixels move by 1e-3 grey levels. Asserted: no undeclared
    tensor off by more than 1e-4, at least STRICT_FLOOR tensors within 1e-4, each
    spread-accepted tensor within min(spread, cap), the cosine of the whole gradient
    and its norm. test_gradients_float64 pins the spread-accepted ones.
    """
    z = golden(CASE)
    grads, probes = run[3], run[4]
    strict, spread_ok, bad = [], [], {}
    for key in (k for k in z if k.startswith("grad/")):
        k = key[5:]
        err = rel_err(grads[k], z[key])
        spread = max(rel_err(p[k], grads[k]) for p in probes)
        if err <= STRICT:
            strict.append(k)
        elif err <= min(spread, _cap(k)):
            spread_ok.append(k)
        else:
            bad[k] = (err, spread, _cap(k))
    print(f"{len(strict)} gradients within {STRICT}, {len(spread_ok)} within the fixture spread")
    assert not bad, f"gradients off by more than allowed (err, spread, cap): {bad}"
    assert len(strict) >= STRICT_FLOOR, (len(strict), STRICT_FLOOR)
    # the well-determined heads must be strict
    for k in ("classifier.weight", "spx.weight", "spx.bias", "update_block.mask.2.weight"):
        assert k in strict, k
    flat = np.concatenate([grads[k[5:]].ravel() for k in z if k.startswith("grad/")])
    ref = np.concatenate([z[k].ravel() for k in z if k.startswith("grad/")])
    cos = flat @ ref / (np.linalg.norm(flat) * np.linalg.norm(ref))
    assert cos > 0.9999, cos
    norm = np.sqrt(sum(float(np.sum(np.asarray(v, np.float64) ** 2)) for v in grads.values()))
    assert abs(norm - float(z["grad_total_norm"])) / float(z["grad_total_norm"]) < 1e-3


def test_gradients_float64(tiny_params, golden):
    """The whole model in float64 on the fixture's float32 weights and pair: the kink
    unit lands on the original's side and the gradients float32 can only bound by
    spread match closely: every hourglass tensor within F64_HOURGLASS, at least
    F64_FLOOR of 230 within 1e-4, the structure-prompt path within F64_CAP."""
    z = golden(CASE)
    res = _run_f64()
    errs = res["errs"]
    assert abs(res["loss"] - float(z["loss"])) / float(z["loss"]) < 1e-5
    assert len(errs) == 230
    print("float64: worst", sorted(errs.items(), key=lambda x: -x[1])[:3],
          "hourglass worst", max(e for k, e in errs.items() if k.startswith("hourglass.")))
    bad = {k: e for k, e in errs.items() if k.startswith("hourglass.") and e > F64_HOURGLASS}
    assert not bad, bad
    assert sum(e <= STRICT for e in errs.values()) >= F64_FLOOR
    bad = {k: e for k, e in errs.items() if e > (F64_CAP if k.startswith(F64_STRUCTURE) else STRICT)}
    assert not bad, bad
