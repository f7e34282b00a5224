"""The original training loss and metrics (util/loss.py::sequence_loss), and a
self-supervised photometric loss for test-time adaptation."""
from __future__ import annotations

import jax.numpy as jnp

from . import ops
from .metrics import eval_mask


def _masked_mean(x, m):
    # where, not a product: masked-out ground truth may be inf (zero depth) or NaN
    return jnp.sum(jnp.where(m > 0, x, 0.0)) / jnp.maximum(jnp.sum(m), 1.0)


def smooth_l1(x, beta: float = 1.0):
    ax = jnp.abs(x)
    return jnp.where(ax < beta, 0.5 * x * x / beta, ax - 0.5 * beta)


def sequence_loss(init_disp_up, preds, gt, valid, max_disp=192):
    """init_disp_up `[B,H,W]`, preds `[N,B,H,W]`, gt/valid `[B,H,W]` (full-res px).

    loss = SmoothL1(init) + sum_i gamma^(N-1-i) * L1(pred_i), gamma = 0.9^(15/(N-1)),
    both means over the masked pixels of the whole batch. Returns (loss, metrics),
    metrics on the last prediction: EPE and the fraction of pixels under 1/3/5 px.
    """
    n = preds.shape[0]
    m = eval_mask(gt, valid, max_disp).astype(jnp.float32)  # the evaluation's mask, as float32 [B,H,W]
    gamma = 0.9 ** (15 / (n - 1)) if n > 1 else 1.0
    terms = [_masked_mean(smooth_l1(init_disp_up - gt), m)]
    for i in range(n):
        terms.append((gamma ** (n - 1 - i)) * _masked_mean(jnp.abs(preds[i] - gt), m))
    loss = terms[0]
    for t in terms[1:]:
        loss = loss + t
    epe = jnp.abs(preds[-1] - gt)
    metrics = {"epe": _masked_mean(epe, m)}
    for t in (1, 3, 5):
        metrics[f"{t}px"] = _masked_mean((epe < t).astype(jnp.float32), m)
    return loss, {"terms": jnp.stack(terms), **metrics}


def photometric_loss(disp, left, right, smooth=0.02):
    """disp `[B,H,W]` px, images `[B,H,W,3]` 0..255 -> (mean |left - right(x - d)| / 255
    over pixels whose match is inside the right image + smooth * mean |grad d| / W,
    the photometric term alone). No ground truth: for test-time adaptation."""
    warped = ops.warp_rows(right, disp)
    inside = (jnp.arange(left.shape[2])[None, None, :] - disp >= 0).astype(left.dtype)[..., None]
    photo = jnp.sum(inside * jnp.abs(left - warped)) / (3 * 255.0 * jnp.maximum(jnp.sum(inside), 1.0))
    grad = jnp.mean(jnp.abs(jnp.diff(disp, axis=2))) + jnp.mean(jnp.abs(jnp.diff(disp, axis=1)))
    return photo + smooth * grad / left.shape[2], photo
