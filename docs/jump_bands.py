"""Bad-2 by distance from the nearest disparity jump: where near a jump the error is made.

``python docs/jump_bands.py [CKPT ...] [--set mix-320] [--iters 16] [--synthetic-only] [--sgbm]``

For each checkpoint (none: the package's default weights, at their input scale and
range) the visible pixels of the Motorcycle pair and of a held-out synthetic set
(``train.heldout.SETS``) are split by their distance from the nearest ground-truth jump
above 1 px between neighbours (``motorcycle_vs_sgbm.near_edges``; occluded pixels, as
``motorcycle_vs_sgbm.occluded`` marks them, left out), and each band's Bad-2 is printed
with its share of the Bad-2 points of the whole. ``--sgbm`` adds StereoSGBM (3WAY, block
5, 64 disparities, holes filled from the left) on the real pair; ``--synthetic-only``
leaves the real pair out (for candidates not yet chosen on the held-out pairs). A
diagnosis: nothing here chooses weights or settings.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.path.insert(0, str(Path(__file__).resolve().parent))

import cv2
import numpy as np

from motorcycle_vs_sgbm import fill_left, near_edges, occluded, sgbm

BANDS = ((0, 2), (2, 5), (5, 10), (10, 20), (20, 40), (40, None))  # px from the nearest jump


def band_of(gt):
    """`[H, W]` disparity (NaN / inf unknown) -> float32 `[H, W]` distance (px) of each pixel
    from the nearest pixel beside a jump above 1 px (0 on such pixels)."""
    beside = near_edges(gt, radius=0)
    if not beside.any():
        return np.full(gt.shape, np.inf, np.float32)
    return cv2.distanceTransform((~beside).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def band_counts(pred, gt, keep=None):
    """-> int64 `[len(BANDS), 2]`: (visible scored pixels, those off by more than 2 px) per band.
    gt: NaN / inf where unknown; keep: an optional bool mask of the pixels to score."""
    known = np.isfinite(gt) & (True if keep is None else keep)
    vis = known & ~occluded(np.where(known, gt, np.nan))
    dist = band_of(np.where(known, gt, np.nan))
    bad = np.abs(np.asarray(pred, np.float64) - np.where(known, gt, 0.0)) > 2
    out = np.zeros((len(BANDS), 2), np.int64)
    for i, (lo, hi) in enumerate(BANDS):
        r = vis & (dist >= lo) & (True if hi is None else dist < hi)
        out[i] = r.sum(), (r & bad).sum()
    return out


def row(name, counts, scored):
    """Markdown cells: Bad-2 % per band (its points of the whole's Bad-2 in brackets)."""
    cells = [f"{100 * b / max(n, 1):.1f} ({100 * b / scored:.1f})" for n, b in counts]
    return f"| {name} | " + " | ".join(cells) + " |"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="*", default=[None])
    ap.add_argument("--set", default="mix-320", help="a held-out set of train.heldout.SETS")
    ap.add_argument("--iters", type=int, default=16)
    ap.add_argument("--synthetic-only", action="store_true", help="score the held-out set only")
    ap.add_argument("--sgbm", action="store_true")
    a = ap.parse_args(argv)

    import ps_jax
    from ps_jax.api import DEFAULT_WEIGHTS_INPUT_SCALE, DEFAULT_WEIGHTS_MAX_DISP
    from ps_jax.examples import load_motorcycle
    from train.heldout import SETS, pairs

    left, right, gt = load_motorcycle()
    spec = SETS[a.set]
    head = "| checkpoint, set | " + " | ".join(f"{lo}-{hi} px" if hi else f"{lo}+ px" for lo, hi in BANDS) + " |"
    print(head + "\n" + "|---" * (len(BANDS) + 1) + "|")
    for ck in a.checkpoints:
        kw = {} if ck is None else dict(input_scale=DEFAULT_WEIGHTS_INPUT_SCALE, max_disp=DEFAULT_WEIGHTS_MAX_DISP)
        model = ps_jax.load_model(ck, **kw)
        name = "default" if ck is None else Path(ck).name
        if not a.synthetic_only:
            counts = band_counts(model.predict(left, right, iters=a.iters), gt)
            print(row(f"{name}, Motorcycle", counts, int(np.isfinite(gt).sum())), flush=True)
        total, scored = np.zeros((len(BANDS), 2), np.int64), 0
        for l, r, g, v in pairs(spec):
            keep = v > 0
            total += band_counts(model.predict(l, r, iters=a.iters), np.where(keep, g, np.nan))
            scored += int(keep.sum())
        print(row(f"{name}, {a.set} ({spec.n})", total, scored), flush=True)
    if a.sgbm and not a.synthetic_only:
        d = fill_left(sgbm(left, right, 64, 5, "3WAY"))
        print(row("StereoSGBM (3WAY, block 5, 64), filled from the left, Motorcycle", band_counts(d, gt),
                  int(np.isfinite(gt).sum())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
