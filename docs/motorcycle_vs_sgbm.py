"""EPE / Bad-2 on the Middlebury Motorcycle pair: a checkpoint beside OpenCV's StereoSGBM.

``python docs/motorcycle_vs_sgbm.py [--checkpoint FILE] [--iters 8 16 32]``

The pair and its ground truth are the ones scikit-image ships (500x741, +inf where
unknown), as ``ps-jax demo`` uses them. SGBM is the classic semi-global matcher with
the usual settings for 3-channel input (P1 = 8*3*b^2, P2 = 32*3*b^2, full 8-path
mode); its invalid pixels are scored twice: as disparity 0 (every pixel counts,
like the network's dense output) and left out (its own coverage).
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


def sgbm(left, right, num_disp=64, block=5):
    """uint8 RGB [H, W, 3] pair -> float32 [H, W] disparity, NaN where SGBM gives none."""
    m = cv2.StereoSGBM_create(minDisparity=0, numDisparities=num_disp, blockSize=block, P1=8 * 3 * block ** 2,
                              P2=32 * 3 * block ** 2, disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100,
                              speckleRange=2, mode=cv2.STEREO_SGBM_MODE_HH)
    d = m.compute(cv2.cvtColor(left, cv2.COLOR_RGB2BGR), cv2.cvtColor(right, cv2.COLOR_RGB2BGR)).astype(np.float32) / 16
    return np.where(d < 0, np.nan, d)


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
    a = ap.parse_args(argv)
    import ps_jax

    left, right, gt = load_motorcycle()
    rows = []
    model = ps_jax.load_model(a.checkpoint)
    for it in a.iters:
        rows.append((f"ps-jax {model.name}, {it} iterations", *score(np.asarray(model.predict(left, right, it)), gt)))
    d = sgbm(left, right)
    rows.append(("StereoSGBM, invalid -> 0", *score(np.nan_to_num(d, nan=0.0), gt)))
    rows.append(("StereoSGBM, its valid pixels only", *score(d, gt, np.isfinite(d))))
    print("| method | EPE (px) | Bad-2 (%) | pixels scored |\n|---|---|---|---|")
    for name, epe, bad, share in rows:
        print(f"| {name} | {epe:.2f} | {bad:.1f} | {100 * share:.0f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
