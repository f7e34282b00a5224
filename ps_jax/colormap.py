"""Pictures of predictions: colour ranges, a colour bar, KITTI's log-colour error map,
side-by-side panels, and resizing for runs at a lower resolution.

All pictures are ``uint8 [H, W, 3]`` RGB.
"""

from __future__ import annotations

import cv2
import numpy as np

from . import fileio
from .input_scale import scaled_size
from .metrics import eval_mask

__all__ = ["color_range", "with_colorbar", "KITTI_LOG_COLORS", "kitti_error_map", "side_by_side",
           "scaled_shape", "resize_image", "upsample_disparity"]

#: KITTI devkit's log colour table: ``(lo, hi, r, g, b)`` over the normalised error
#: ``min(err / 3 px, err / (5 % of gt))``; 1.0 is the D1 outlier boundary.
KITTI_LOG_COLORS = (
    (0.0, 0.0625, 49, 54, 149),
    (0.0625, 0.125, 69, 117, 180),
    (0.125, 0.25, 116, 173, 209),
    (0.25, 0.5, 171, 217, 233),
    (0.5, 1.0, 224, 243, 248),
    (1.0, 2.0, 254, 224, 144),
    (2.0, 4.0, 253, 174, 97),
    (4.0, 8.0, 244, 109, 67),
    (8.0, 16.0, 215, 48, 39),
    (16.0, np.inf, 165, 0, 38),
)


def color_range(disp: np.ndarray, vmin: float | None = None, vmax: float | None = None,
                gt: tuple[np.ndarray, np.ndarray] | None = None,
                percentiles: tuple[float, float] = (1.0, 99.0)) -> tuple[float, float]:
    """The colour range of a disparity picture.

    Given bounds are kept; a missing bound is the ground truth's min / max over its
    valid finite pixels when ``gt = (disp, valid)`` is given, else the ``percentiles``
    of the finite prediction (so a few outliers do not set the range).
    """
    if vmin is not None and vmax is not None:
        return float(vmin), float(vmax)
    if gt is not None:
        g = np.asarray(gt[0], dtype=np.float64)
        vals = g[eval_mask(g, np.asarray(gt[1]))]
        lo_hi = (vals.min(), vals.max()) if vals.size else None
    else:
        d = np.asarray(disp, dtype=np.float64)
        vals = d[np.isfinite(d)]
        lo_hi = tuple(np.percentile(vals, percentiles)) if vals.size else None
    if lo_hi is None:
        lo_hi = (0.0, 1.0)
    lo = float(vmin) if vmin is not None else float(lo_hi[0])
    hi = float(vmax) if vmax is not None else float(lo_hi[1])
    return lo, hi


def with_colorbar(picture: np.ndarray, vmin: float, vmax: float, cmap: str = "jet", width: int = 64) -> np.ndarray:
    """``picture [H, W, 3]`` with a vertical colour bar (``vmax`` at the top) and its end labels on the right."""
    h = picture.shape[0]
    ramp = np.linspace(vmax, vmin, h)[:, None] * np.ones((1, 16))
    bar = fileio.colorize(ramp, cmap=cmap, vmin=vmin, vmax=vmax)
    panel = np.full((h, width, 3), 255, np.uint8)
    panel[:, 4:20] = bar
    scale = max(0.3, min(0.5, h / 400))
    for text, y in ((f"{vmax:.4g}", int(12 * scale / 0.4)), (f"{vmin:.4g}", h - 4)):
        cv2.putText(panel, text, (22, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([picture, panel], axis=1)


def kitti_error_map(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray, abs_px: float = 3.0,
                    rel: float = 0.05) -> np.ndarray:
    """KITTI's log-colour error picture: each valid pixel gets the colour of
    ``min(|pred - gt| / abs_px, |pred - gt| / (rel * |gt|))`` in :data:`KITTI_LOG_COLORS`
    (blue: small, red: D1 outlier); no ground truth is black; a non-finite prediction
    counts as the largest error."""
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    v = eval_mask(g, np.asarray(valid))
    if not (p.shape == g.shape == v.shape) or p.ndim != 2:
        raise ValueError(f"kitti_error_map needs equal [H,W] shapes, got {p.shape}, {g.shape}, {v.shape}")
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.abs(p - g)
        err = np.where(np.isnan(err), np.inf, err)
        n = np.minimum(err / abs_px, err / (rel * np.abs(g)))
    n = np.where(np.isnan(n), np.inf, n)
    img = np.zeros(p.shape + (3,), np.uint8)
    for lo, hi, r, gg, b in KITTI_LOG_COLORS:
        img[v & (n >= lo) & (n < hi)] = (r, gg, b)
    img[v & np.isinf(n)] = KITTI_LOG_COLORS[-1][2:]
    return img


def side_by_side(*panels: np.ndarray, gap: int = 4) -> np.ndarray:
    """Panels ``[H, W_i, 3]`` of one height joined left to right with white gaps."""
    h = panels[0].shape[0]
    if any(x.shape[0] != h or x.ndim != 3 for x in panels):
        raise ValueError(f"side_by_side needs [H, W, 3] panels of one height, got {[x.shape for x in panels]}")
    white = np.full((h, gap, 3), 255, np.uint8)
    parts = []
    for i, x in enumerate(panels):
        if i:
            parts.append(white)
        parts.append(np.asarray(x, np.uint8))
    return np.concatenate(parts, axis=1)


def scaled_shape(h: int, w: int, scale: float) -> tuple[int, int]:
    """``(round(h * scale), round(w * scale))``, at least 1 each (the input scale's rounding)."""
    return scaled_size(h, w, scale)


def resize_image(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Resize ``uint8 [H, W, 3]`` to ``shape = (h, w)``: area averaging down, bilinear up."""
    h, w = shape
    down = h * w < image.shape[0] * image.shape[1]
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA if down else cv2.INTER_LINEAR)


def upsample_disparity(disp: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Bilinear resize of ``disp [h, w]`` to ``shape = (H, W)``, values times ``W / w``
    (a disparity is a horizontal distance in pixels)."""
    h, w = shape
    d = np.asarray(disp, dtype=np.float32)
    up = cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR)
    return (up * np.float32(w / d.shape[1])).astype(np.float32)
