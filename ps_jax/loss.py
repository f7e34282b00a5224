"""The original training loss and metrics (util/loss.py::sequence_loss), with an
optional weight on the pixels near disparity jumps, a scale-and-shift-invariant loss
for the mono head's relative depth, and a self-supervised photometric loss for
test-time adaptation."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import ops
from .metrics import eval_mask


def _masked_mean(x, m):
    # where, not a product: masked-out ground truth may be inf (zero depth) or NaN
    return jnp.sum(jnp.where(m > 0, x, 0.0)) / jnp.maximum(jnp.sum(m), 1.0)


def smooth_l1(x, beta: float = 1.0):
    ax = jnp.abs(x)
    return jnp.where(ax < beta, 0.5 * x * x / beta, ax - 0.5 * beta)


def near_jumps(gt, m, radius: int, step: float = 1.0):
    """gt `[B,H,W]` px, m `[B,H,W]` mask -> float32 `[B,H,W]`, 1 within ``radius`` px
    (a square window) of a jump above ``step`` px between two masked neighbours, else 0."""
    ok = m > 0
    g = jnp.where(ok, gt, 0.0)
    dx = (jnp.abs(jnp.diff(g, axis=2)) > step) & ok[:, :, 1:] & ok[:, :, :-1]
    dy = (jnp.abs(jnp.diff(g, axis=1)) > step) & ok[:, 1:, :] & ok[:, :-1, :]
    right, left = ((0, 0), (0, 0), (1, 0)), ((0, 0), (0, 0), (0, 1))  # dx [B,H,W-1] onto either pixel
    below, above = ((0, 0), (1, 0), (0, 0)), ((0, 0), (0, 1), (0, 0))  # dy [B,H-1,W] likewise
    jump = jnp.pad(dx, right) | jnp.pad(dx, left) | jnp.pad(dy, below) | jnp.pad(dy, above)  # both pixels of a jump
    k = 2 * radius + 1
    dilate = lambda x, window: jax.lax.reduce_window(x, 0.0, jax.lax.max, window, (1, 1, 1), "SAME")
    # a square window's max is a column max of a row max: 2k reads a pixel instead of k^2
    return dilate(dilate(jump.astype(jnp.float32), (1, 1, k)), (1, k, 1))


def _weighted_mean(x, w):
    # w = mask * weight; where, not a product, for the masked-out inf / NaN ground truth
    return jnp.sum(jnp.where(w > 0, x * w, 0.0)) / jnp.maximum(jnp.sum(w), 1.0)


def sequence_loss(init_disp_up, preds, gt, valid, max_disp=192, edge_weight: float = 0.0, edge_radius: int = 8):
    """init_disp_up `[B,H,W]`, preds `[N,B,H,W]`, gt/valid `[B,H,W]` (full-res px).

    loss = SmoothL1(init) + sum_i gamma^(N-1-i) * L1(pred_i), gamma = 0.9^(15/(N-1)),
    both means over the masked pixels of the whole batch. With ``edge_weight`` w > 0
    the means are weighted, 1 + w for the pixels within ``edge_radius`` px of a
    ground-truth jump above 1 px (`near_jumps`), 1 elsewhere (w = 0: the original's
    loss). Returns (loss, metrics), metrics on the last prediction (unweighted): EPE
    and the fraction of pixels under 1/3/5 px.
    """
    n = preds.shape[0]
    m = eval_mask(gt, valid, max_disp).astype(jnp.float32)  # the evaluation's mask, as float32 [B,H,W]
    # a weighted mean is the masked mean under mask m * weight
    mean, wm = _masked_mean, m
    if edge_weight:
        mean, wm = _weighted_mean, m * (1.0 + edge_weight * near_jumps(gt, m, edge_radius))
    gamma = 0.9 ** (15 / (n - 1)) if n > 1 else 1.0
    terms = [mean(smooth_l1(init_disp_up - gt), wm)]
    for i in range(n):
        terms.append((gamma ** (n - 1 - i)) * mean(jnp.abs(preds[i] - gt), wm))
    loss = terms[0]
    for t in terms[1:]:
        loss = loss + t
    epe = jnp.abs(preds[-1] - gt)
    metrics = {"epe": _masked_mean(epe, m)}
    for t in (1, 3, 5):
        metrics[f"{t}px"] = _masked_mean((epe < t).astype(jnp.float32), m)
    return loss, {"terms": jnp.stack(terms), **metrics}


def _masked_normalize(x, m, eps=1e-6):
    """Per image of `[B,h,w]`: (x - median) / mean |x - median| over the pixels where
    m > 0 (the structure cue's median/MAD normalisation restricted to the mask)."""
    flat = jnp.where(m > 0, x, jnp.nan).reshape(x.shape[0], -1)
    med = jnp.nan_to_num(jnp.nanquantile(flat, 0.5, axis=1))  # an image with no valid pixel: 0
    mad = jnp.nan_to_num(jnp.nanmean(jnp.abs(flat - med[:, None]), axis=1), nan=1.0)
    return (x - med[:, None, None]) / jnp.maximum(mad, eps)[:, None, None]


def relative_depth_loss(mono, gt, valid, max_disp=192):
    """Scale-and-shift-invariant L1 of a relative inverse depth against ground-truth
    disparity (the loss family Depth Anything trains its relative depth with).

    mono `[B,h,w]` (the mono head's depth, 1/s of the ground truth's size), gt/valid
    `[B,H,W]` full-res px. The ground truth is read at the centre of each s x s cell;
    both maps are normalised per image by median and mean absolute deviation over the
    evaluation mask, so any a * gt + b with a > 0 scores 0. Returns the mean |difference|
    over the masked pixels of the batch."""
    s = gt.shape[1] // mono.shape[1]
    cell = lambda x: x[:, s // 2::s, s // 2::s][:, :mono.shape[1], :mono.shape[2]]
    m = cell(eval_mask(gt, valid, max_disp).astype(jnp.float32))
    mono = ops.at_least_f32(mono)
    return _masked_mean(jnp.abs(_masked_normalize(mono, m) - _masked_normalize(cell(gt), m)), m)


def photometric_loss(disp, left, right, smooth=0.02):
    """disp `[B,H,W]` px, images `[B,H,W,3]` 0..255 -> (mean |left - right(x - d)| / 255
    over pixels whose match is inside the right image + smooth * mean |grad d| / W,
    the photometric term alone). No ground truth: for test-time adaptation."""
    warped = ops.warp_rows(right, disp)
    inside = (jnp.arange(left.shape[2])[None, None, :] - disp >= 0).astype(left.dtype)[..., None]
    photo = jnp.sum(inside * jnp.abs(left - warped)) / (3 * 255.0 * jnp.maximum(jnp.sum(inside), 1.0))
    grad = jnp.mean(jnp.abs(jnp.diff(disp, axis=2))) + jnp.mean(jnp.abs(jnp.diff(disp, axis=1)))
    return photo + smooth * grad / left.shape[2], photo
