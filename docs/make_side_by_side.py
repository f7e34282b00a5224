"""Make the README's side-by-side picture from the demo pair: left image | disparity |
KITTI log-colour error, written by `ps-jax demo --side-by-side` with the default weights.

    python docs/make_side_by_side.py docs/side_by_side.png
"""
import sys
import tempfile
from pathlib import Path

import cv2

from ps_jax import cli, fileio


def main(out):
    with tempfile.TemporaryDirectory() as tmp:
        rc = cli.main(["demo", "--side-by-side", "--out", tmp])
        if rc:
            sys.exit(rc)
        side = fileio.read_image(Path(tmp) / "motorcycle_side.png")
    h = 240
    small = cv2.resize(side, (int(round(side.shape[1] * h / side.shape[0])), h), interpolation=cv2.INTER_AREA)
    fileio.write_png(out, small)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs/side_by_side.png")
