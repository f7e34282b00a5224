"""EPE / Bad-2 on the Middlebury Motorcycle pair: a checkpoint beside OpenCV's StereoSGBM.

``python docs/motorcycle_vs_sgbm.py [--checkpoint FILE] [--iters 8 16 32] [--input-scale S] [--regions]``

The pair and its ground truth are the ones scikit-image ships (500x741, +inf where
unknown), as ``ps-jax demo`` uses them. SGBM is the classic semi-global matcher with
the usual settings for 3-channel input (P1 = 8*3*b^2, P2 = 32*3*b^2); its invalid
pixels are scored as disparity 0, left out (its own coverage), and filled from the
nearest valid pixel to the left, with the band at the left edge that SGBM cannot match
either 0 or taken from its right (the filled ones score every pixel, like the
network's dense output). The filled rows are the best over a grid of SGBM's settings
(mode, block size, disparity range) chosen on this very pair: an upper bound on what it
gives here, where the network's weights never saw the pair.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np

from ps_jax.examples import load_motorcycle
from ps_jax.metrics import image_metrics


SGBM_MODES = {"HH": cv2.STEREO_SGBM_MODE_HH, "3WAY": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
              "SGBM": cv2.STEREO_SGBM_MODE_SGBM}
SGBM_GRID = [(mode, block, nd) for mode in SGBM_MODES for block in (3, 5, 7, 9) for nd in (64, 96, 128)]


def sgbm(left, right, num_disp=64, block=5, mode="HH"):
    """uint8 RGB [H, W, 3] pair -> float32 [H, W] disparity, NaN where SGBM gives none."""
    m = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num_disp, blockSize=block, P1=8 * 3 * block ** 2,
                              P2=32 * 3 * block ** 2, disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100,
                              speckleRange=2, mode=SGBM_MODES[mode])
    d = m.compute(cv2.cvtColor(left, cv2.COLOR_RGB2BGR), cv2.cvtColor(right, cv2.COLOR_RGB2BGR)).astype(np.float32) / 16
    return np.where(d < 0, np.nan, d)


def fill_left(d, row_start="zero"):
    """Fill the NaN holes of `[H, W]` from the nearest valid pixel to the left in the row
    (the background side of an occlusion in a left view). A hole with nothing valid to
    its left (the band at the left edge that SGBM cannot match) becomes 0 with
    row_start="zero", or takes the first valid pixel to its right with "right"."""
    d = np.asarray(d, np.float32)
    h, w = d.shape
    ok = np.isfinite(d)
    x = np.arange(w)[None, :]
    before = np.maximum.accumulate(np.where(ok, x, -1), axis=1)  # last valid column <= x
    after = np.minimum.accumulate(np.where(ok, x, w)[:, ::-1], axis=1)[:, ::-1]  # first valid >= x
    if row_start == "right":
        idx = np.where(before >= 0, before, after)
    elif row_start == "zero":
        idx = np.where(before >= 0, before, w)
    else:
        raise ValueError(f"row_start must be 'zero' or 'right', got {row_start!r}")
    rows = np.arange(h)[:, None]
    out = np.where(idx < w, d[rows, np.clip(idx, 0, w - 1)], 0.0)
    return np.where(ok, d, out).astype(np.float32)


def occluded(gt, margin=1.0):
    """`[H, W]` left-view disparity (NaN / inf unknown) -> bool `[H, W]`: pixels with ground
    truth whose match is outside the right image or hidden there by a surface more than
    `margin` px nearer (a z-buffer of the ground truth in the right view)."""
    known = np.isfinite(gt)
    h, w = gt.shape
    ys, xs = np.nonzero(known)
    d = gt[ys, xs]
    xr = np.rint(xs - d).astype(np.int64)
    inside = (xr >= 0) & (xr < w)
    front = np.full((h, w), -np.inf)
    np.maximum.at(front, (ys[inside], xr[inside]), d[inside])  # nearest surface seen at each right pixel
    hidden = np.ones(d.shape, bool)
    hidden[inside] = front[ys[inside], xr[inside]] > d[inside] + margin
    out = np.zeros((h, w), bool)
    out[ys, xs] = hidden
    return out


def near_edges(gt, step=1.0, radius=2):
    """bool `[H, W]`: within `radius` px of a ground-truth disparity jump above `step` px
    between neighbours (unknown pixels count as no jump)."""
    import cv2

    g = np.where(np.isfinite(gt), gt, np.nan)
    jump = np.zeros(gt.shape, bool)
    for axis in (0, 1):
        dd = np.abs(np.diff(g, axis=axis)) > step  # NaN compares False
        pad = [(0, 0), (0, 0)]
        pad[axis] = (0, 1)
        jump |= np.pad(dd, pad)
        pad[axis] = (1, 0)
        jump |= np.pad(dd, pad)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(jump.astype(np.uint8), k) > 0


def region_rows(pred, gt):
    """-> [(region, share of GT pixels %, EPE, Bad-2 %, Bad-2 points of the whole, median |err|)]
    for the occluded pixels, the visible ones near a disparity edge, and the visible rest."""
    known = np.isfinite(gt)
    occ, edge = occluded(gt), near_edges(gt)
    err = np.abs(np.asarray(pred, np.float64) - np.where(known, gt, 0.0))
    n = int(known.sum())
    rows = []
    for name, r in (("occluded", known & occ), ("visible, near an edge", known & ~occ & edge),
                    ("visible, elsewhere", known & ~occ & ~edge)):
        e = err[r]
        rows.append((name, 100 * e.size / n, e.mean(), 100 * (e > 2).mean(), 100 * (e > 2).sum() / n,
                     float(np.median(e))))
    return rows


def score(pred, gt, keep=None):
    """-> (EPE px, Bad-2 %, share of GT pixels scored) over finite GT (and ``keep``)."""
    known = np.isfinite(gt)
    valid = known if keep is None else known & keep
    r = image_metrics(pred, np.where(known, gt, 0.0), valid, threshold=2.0)
    return r.epe, r.bad, r.valid_pixels / int(known.sum())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None, help="default: the package's default weights")
    ap.add_argument("--iters", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--input-scale", type=float, default=None,
                    help="the model's input scale (default: 1.25 for the package weights, 1 for a checkpoint)")
    ap.add_argument("--polish", action=argparse.BooleanOptionalAction, default=None,
                    help="the model's polish (default: on for the package weights, off for a checkpoint)")
    ap.add_argument("--regions", action="store_true",
                    help="also split the error of the first --iters and of SGBM (3WAY, block 5, 64 disparities, "
                         "holes filled from the left) by occluded / near an edge / elsewhere")
    a = ap.parse_args(argv)
    import ps_jax

    left, right, gt = load_motorcycle()
    rows = []
    model = ps_jax.load_model(a.checkpoint, input_scale=a.input_scale, polish=a.polish)
    at = f", input scale {model.input_scale:g}" if model.input_scale != 1 else ""
    at += ", polished" if model.polish is not None else ""
    preds = {}
    for it in a.iters:
        preds[it] = np.asarray(model.predict(left, right, it))
        rows.append((f"ps-jax {model.name}{at}, {it} iterations", *score(preds[it], gt)))
    d = sgbm(left, right)
    rows.append(("StereoSGBM (HH, block 5, 64 disparities), invalid -> 0", *score(np.nan_to_num(d, nan=0.0), gt)))
    rows.append(("StereoSGBM (HH, block 5, 64 disparities), its valid pixels only", *score(d, gt, np.isfinite(d))))
    runs = {k: sgbm(left, right, k[2], k[1], k[0]) for k in SGBM_GRID}  # each setting once, filled both ways
    for start, how in (("zero", "holes filled from the left, the left band 0"),
                       ("right", "holes filled from the left, the left band from its right")):
        grid = {k: score(fill_left(d, start), gt) for k, d in runs.items()}
        for k in dict.fromkeys([min(grid, key=lambda k: grid[k][0]), min(grid, key=lambda k: grid[k][1])]):
            rows.append((f"StereoSGBM tuned on this pair ({k[0]}, block {k[1]}, {k[2]} disparities), {how}",
                         *grid[k]))
    print("| method | EPE (px) | Bad-2 (%) | pixels scored |\n|---|---|---|---|")
    for name, epe, bad, share in rows:
        print(f"| {name} | {epe:.2f} | {bad:.1f} | {100 * share:.0f} % |")
    if a.regions:
        it = a.iters[0]
        print("\n| method | region | share of GT pixels (%) | EPE (px) | Bad-2 (%) | Bad-2 points of the whole "
              "| median error (px) |\n|---|---|---|---|---|---|---|")
        for method, pred in ((f"ps-jax {model.name}{at}, {it} iterations", preds[it]),
                             ("StereoSGBM (3WAY, block 5, 64), filled from the left",
                              fill_left(runs[("3WAY", 5, 64)]))):
            for region, share, epe, bad, points, med in region_rows(pred, gt):
                print(f"| {method} | {region} | {share:.1f} | {epe:.2f} | {bad:.1f} | {points:.1f} | {med:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
