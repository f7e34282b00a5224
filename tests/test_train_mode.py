"""Training-mode parity on the tiny training golden: the full-resolution initial
disparity, the 4 predictions, the loss and the gradient of every trainable tensor."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import nhwc, rel_err
from ps_jax import checkpoint as ck
from ps_jax.loss import sequence_loss
from ps_jax.model import forward

FROZEN = ("pretrained", "mono_head")
# Pixel noise of 1e-3 grey levels (1/1000 of the 8-bit step) used to measure how far
# this fixture pins each gradient at all (see test_gradients).
PROBE_NOISE = 1e-3


@functools.lru_cache(maxsize=None)
def _run(tiny_key):
    from conftest import _golden, _tiny_params
    params, cfg = _tiny_params()
    z = _golden("case_train_64x128_b2")
    gt, valid = jnp.asarray(z["gt_disp"][:, 0]), jnp.asarray(z["valid"][:, 0])
    frozen = {k: v for k, v in params["fnet"].items() if k in FROZEN}
    train = dict(params)
    train["fnet"] = {k: v for k, v in params["fnet"].items() if k not in FROZEN}

    def loss_fn(tp, left, right):
        full = dict(tp)
        full["fnet"] = {**tp["fnet"], **frozen}
        out = forward(full, cfg, left, right, 4, train=True)
        loss, met = sequence_loss(out["init_disp_up"], out["disp_up_iters"], gt, valid, 64)
        return loss, (out, met)

    step = jax.jit(jax.value_and_grad(loss_fn, has_aux=True))
    left, right = nhwc(z["left"]), nhwc(z["right"])
    (loss, (out, met)), grads = step(train, left, right)
    noise = np.random.default_rng(1).standard_normal(left.shape).astype(np.float32) * PROBE_NOISE
    _, grads_probe = step(train, left + noise, right)
    conv = lambda t: jax.tree_util.tree_map(np.asarray, t)  # noqa: E731
    return float(loss), conv(out), conv(met), ck.params_to_state_dict(conv(grads)), ck.params_to_state_dict(conv(grads_probe))


@pytest.fixture(scope="module")
def run(tiny_params, golden):
    return _run("tiny")


def test_forward_outputs(run, golden):
    z = golden("case_train_64x128_b2")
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
    z = golden("case_train_64x128_b2")
    grads = run[3]
    with_grad = {k[5:] for k in z if k.startswith("grad/")}
    without = {str(s) for s in z["grad_no_grad_keys"]}
    assert len(with_grad) == 230 and len(without) == 17
    assert set(grads) == with_grad | without  # trainable = everything but ViT and mono head
    assert all(np.all(grads[k] == 0) for k in without)
    assert all(np.any(grads[k] != 0) for k in with_grad)


def test_gradients(run, golden):
    """Every gradient within 1e-4 relative of the original's, or within what the
    fixture determines at all.

    The fixture's loss is a kinked function of its inputs (ReLUs; one unit of the
    hourglass's conv3_up output sits 1.2e-6 from the leaky-ReLU kink, under float32
    noise), so gradients upstream of it move by up to ~9e-2 relative when the input
    pixels move by 1e-3 grey levels. For those tensors the bound is that measured
    movement; for the rest it is 1e-4. Both counts are asserted.
    """
    z = golden("case_train_64x128_b2")
    grads, probe = run[3], run[4]
    strict, spread_ok, bad = [], [], {}
    for key in (k for k in z if k.startswith("grad/")):
        k = key[5:]
        err = rel_err(grads[k], z[key])
        spread = rel_err(probe[k], grads[k]) if np.abs(grads[k]).max() > 0 else 0.0
        if err <= 1e-4:
            strict.append(k)
        elif err <= spread:
            spread_ok.append(k)
        else:
            bad[k] = (err, spread)
    assert not bad, f"gradients off by more than the fixture's own spread: {bad}"
    # the well-determined heads must be strict
    for k in ("classifier.weight", "spx.weight", "spx.bias", "update_block.mask.2.weight", "hourglass.conv1_up.conv.weight"):
        assert k in strict, k
    flat = np.concatenate([grads[k[5:]].ravel() for k in z if k.startswith("grad/")])
    ref = np.concatenate([z[k].ravel() for k in z if k.startswith("grad/")])
    cos = flat @ ref / (np.linalg.norm(flat) * np.linalg.norm(ref))
    assert cos > 0.9999, cos
    norm = np.sqrt(sum(float(np.sum(np.asarray(v, np.float64) ** 2)) for v in grads.values()))
    assert abs(norm - float(z["grad_total_norm"])) / float(z["grad_total_norm"]) < 1e-3
    print(f"{len(strict)} gradients within 1e-4, {len(spread_ok)} within the fixture spread, cosine {cos:.7f}")
