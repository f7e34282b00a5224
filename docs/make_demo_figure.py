"""Compose the README figure from `ps-jax demo` outputs: left image | ground truth |
prediction | bad-2 error map (same colour range for GT and prediction).

    ps-jax demo --out ps_jax_demo && python docs/make_demo_figure.py ps_jax_demo docs/demo.png
"""
import sys
from pathlib import Path

import cv2
import numpy as np

from ps_jax import fileio
from skimage import data


def main(demo_dir, out):
    demo_dir = Path(demo_dir)
    left, _, gt = data.stereo_motorcycle()
    pred = fileio.read_pfm(demo_dir / "motorcycle.pfm")
    finite = np.isfinite(gt)
    lo, hi = float(gt[finite].min()), float(gt[finite].max())
    gt_c = fileio.colorize(np.where(finite, gt, np.nan), vmin=lo, vmax=hi)
    pred_c = fileio.colorize(pred, vmin=lo, vmax=hi)
    err = fileio.read_image(demo_dir / "motorcycle_error.png")
    tiles = [left, gt_c, pred_c, err]
    h = 240
    tiles = [cv2.resize(t, (int(t.shape[1] * h / t.shape[0]), h), interpolation=cv2.INTER_AREA) for t in tiles]
    fileio.write_png(out, np.concatenate(tiles, axis=1))


if __name__ == "__main__":
    main(*sys.argv[1:3])
