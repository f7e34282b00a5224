"""Example stereo pairs shipped with installed packages: the Middlebury 2014
Motorcycle pair of scikit-image (``ps-jax demo``, the docs scripts)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import fileio
from .datasets import DatasetError

__all__ = ["MOTORCYCLE", "load_motorcycle"]

MOTORCYCLE = ("motorcycle_left.png", "motorcycle_right.png", "motorcycle_disp.npz")


def load_motorcycle() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Middlebury 2014 Motorcycle (4x down) from the scikit-image package files.

    Returns
    -------
    left, right : np.ndarray
        ``uint8 [500, 741, 3]``.
    disp : np.ndarray
        ``float32 [500, 741]``, +inf where unknown.

    Raises
    ------
    ImportError
        scikit-image is not installed.
    DatasetError
        A file is missing or unreadable.
    """
    try:
        from importlib.resources import files

        base = files("skimage") / "data"
    except ModuleNotFoundError:
        raise ImportError("the demo pair ships with scikit-image, which is not installed "
                          "(pip install scikit-image)") from None
    paths = [Path(str(base / f)) for f in MOTORCYCLE]
    for p in paths:
        if not p.is_file():
            raise DatasetError("demo file not found", p)
    left, right = fileio.read_image(paths[0]), fileio.read_image(paths[1])
    try:
        with np.load(paths[2], allow_pickle=False) as z:
            disp = np.asarray(z[z.files[0]], dtype=np.float32)
    except (ValueError, OSError, IndexError) as e:
        raise DatasetError(f"cannot read demo disparity: {e}", paths[2]) from None
    return left, right, disp
