"""Test-time adaptation of the recurrent unit on one pair: gradients through every
refinement iteration (``stop_disp_grad=False``) of a self-supervised photometric loss.

``python docs/test_time_adaptation.py [--steps 5] [--lr 1e-4] [--iters 8]``

The pair is scikit-image's Middlebury Motorcycle at half size. Only the recurrent
unit's parameters (``update_block``) move; the loss is the L1 difference between the
left image and the right image warped by the predicted disparity, plus a small
disparity smoothness term. The ground truth is used for reporting only.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import optax


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None, help="default: the package's default weights")
    ap.add_argument("--steps", type=int, default=5, help="Adam steps on the recurrent unit")
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--iters", type=int, default=8, help="refinement iterations")
    a = ap.parse_args(argv)
    import ps_jax
    from ps_jax.examples import load_motorcycle
    from ps_jax.metrics import image_metrics
    from ps_jax.loss import photometric_loss
    from ps_jax.model import forward

    model = ps_jax.load_model(a.checkpoint)
    left, right, gt = load_motorcycle()
    h, w = 256, 384  # half size, cropped to a multiple of 32
    left, right = (cv2.resize(x, (370, 250), interpolation=cv2.INTER_AREA)[:h - 6, :w - 14] for x in (left, right))
    gt = cv2.resize(np.where(np.isfinite(gt), gt, 0), (370, 250), interpolation=cv2.INTER_NEAREST)[:h - 6, :w - 14] / 2
    pad = ((0, 6), (0, 14), (0, 0))
    l, r = (jnp.asarray(np.pad(x, pad, mode="edge")[None], jnp.float32) for x in (left, right))
    cfg, params = model.config, model.params

    def loss(unit, p):
        p = dict(p, update_block=unit)
        disp = forward(p, cfg, l, r, a.iters, stop_disp_grad=False)["disp"]
        return photometric_loss(disp, l, r)[0], disp

    value_and_grad = jax.jit(jax.value_and_grad(loss, has_aux=True))
    opt = optax.adam(a.lr)
    unit = params["update_block"]
    state = opt.init(unit)
    print("| step | photometric + smoothness loss | Motorcycle (half) EPE px | Bad-2 % |\n|---:|---:|---:|---:|")
    for step in range(a.steps + 1):
        (value, disp), g = value_and_grad(unit, params)
        d = np.asarray(disp)[0, :h - 6, :w - 14]
        m = image_metrics(d, gt, gt > 0, 1.0)
        print(f"| {step} | {float(value):.5f} | {m.epe:.3f} | {m.bad:.1f} |", flush=True)
        if step < a.steps:
            upd, state = opt.update(g, state, unit)
            unit = optax.apply_updates(unit, upd)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
