"""Bad-2 of every stage's disparity: where a checkpoint's error is made.

``python docs/stage_errors.py [--checkpoint FILE --input-scale 1.25 --max-disp 160] [--iters 8] [--pairs 12]``

For the Motorcycle pair (every ground-truth pixel) and held-out synthetic "real" pairs
(seed 1301, 192x384, up to 90 px; every valid pixel), the Bad-2 (%) of

* ``init``: the geometry volume's soft-argmin disparity, context-upsampled (what the
  initial-disparity loss trains),
* ``aligned``: the mono head's depth, median/MAD-aligned to it,
* ``start``: the Affine-Invariant Fusion's blend of the two that the iterations start
  from (bilinearly upsampled), with the fusion's mean confidence (weights without the
  fusion start from ``init``'s quarter-resolution disparity; no ``aligned`` row),
* ``iter k``: the iterations' upsampled predictions,

all at the model's input scale and brought back to the input's pixels as ``predict``
does. A diagnosis: nothing here chooses weights or settings.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import numpy as np

import ps_jax
from ps_jax import api, input_scale as scaling
from ps_jax.examples import load_motorcycle
from ps_jax.model import forward


def staged_forward(model, iters):
    """One jitted forward with every stage's output, compiled once per padded size."""
    return jax.jit(lambda p, a, b: forward(p, model.config, a, b, iters, train=True, intermediates=True))


def stage_disparities(model, run, left, right, iters):
    """uint8 `[H,W,3]` pair -> ({stage: float32 `[H,W]` disparity in input px}, mean confidence).

    run: `staged_forward(model, iters)`."""
    h, w = left.shape[:2]
    sh, sw = model.network_size(h, w)
    pair = [x[None] for x in (left, right)]
    if (sh, sw) != (h, w):
        pair = [scaling.resize_images_host(x, sh, sw) for x in pair]
    (lp, crop), (rp, _) = (api.pad_images(x) for x in pair)
    out = run(model.params, lp, rp)
    st = out["stages"]
    ph, pw = lp.shape[1:3]

    def back(full):  # `[1,ph,pw]` network px -> `[H,W]` input px
        d = np.asarray(full)[:, crop[0], crop[1]]
        return (scaling.disparity_to_input_host(d, h, w) if (sh, sw) != (h, w) else d)[0]

    def quarter(d):  # `[1,ph/4,pw/4]` quarter-res px -> bilinear full-res network px
        return 4.0 * scaling.resize_images_host(np.asarray(d)[..., None], ph, pw)[..., 0]

    stages = {"init": back(out["init_disp_up"])}
    if "aligned_depth" in st:  # fusion "aif"; with "none" the iterations start from init_disp itself
        stages["aligned"] = back(quarter(st["aligned_depth"]))
    stages["start"] = back(quarter(st["disp0"]))
    for k in sorted({0, iters // 2 - 1, iters - 1}):
        stages[f"iter {k + 1}"] = back(out["disp_up_iters"][k])
    return stages, float(np.asarray(st["conf"]).mean()) if "conf" in st else None


def bad2_rows(model, pairs, iters):
    """pairs: [(left, right, gt, scored mask)] -> ({stage: Bad-2 % over all scored pixels}, mean confidence)."""
    errs, confs = {}, []
    run = staged_forward(model, iters)
    for left, right, gt, keep in pairs:
        stages, conf = stage_disparities(model, run, left, right, iters)
        confs.append(conf)
        for name, d in stages.items():
            errs.setdefault(name, []).append(np.abs(d - gt)[keep])
    conf = None if confs[0] is None else float(np.mean(confs))
    return {n: float((np.concatenate(e) > 2).mean() * 100) for n, e in errs.items()}, conf


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None, help="weights (default: the package's default weights)")
    ap.add_argument("--input-scale", type=float, default=None, help="default: the weights' own (1.25 for the default)")
    ap.add_argument("--max-disp", type=int, default=None, help="the cost volume's range (default: the weights' own)")
    ap.add_argument("--iters", type=int, default=8)
    ap.add_argument("--pairs", type=int, default=12, help="held-out synthetic pairs")
    a = ap.parse_args(argv)
    model = ps_jax.load_model(a.checkpoint, max_disp=a.max_disp, input_scale=a.input_scale)
    from train.data.synthetic import SyntheticStereo

    left, right, gt = load_motorcycle()
    known = np.isfinite(gt)
    sets = {"Motorcycle": [(left, right, np.where(known, gt, 0), known)]}
    ds = SyntheticStereo(192, 384, max_disp=90.0, length=a.pairs, seed=1301, photos="skimage", photo_prob=0.6,
                         style="real")
    held_out = (ds[i] for i in range(a.pairs))
    sets[f"synthetic x{a.pairs}"] = [(s["left"], s["right"], s["disp"], s["valid"] > 0) for s in held_out]
    for name, pairs in sets.items():
        rows, conf = bad2_rows(model, pairs, a.iters)
        fused = "no fusion" if conf is None else f"mean confidence {conf:.2f}"
        print(f"{name}: {fused}; Bad-2 % " + ", ".join(f"{k} {v:.1f}" for k, v in rows.items()))


if __name__ == "__main__":
    main()
