"""Evaluation metrics of the original protocol.

Per image: mask ``(valid >= 0.5) & isfinite(gt) & (gt < max_disp)`` (:func:`eval_mask`), ``epe = |pred - gt|``,
``bad = epe > threshold`` (strict); ``EPE_img = mean(epe[mask])`` and
``Bad_img = 100 * mean(bad[mask])``. Across images: the plain mean of the
per-image values (not pooled over pixels). An image with no valid pixel is
reported and left out of the means.

``d1`` is KITTI's official outlier rate over the same mask: ``100 * mean(epe > 3 and
epe > 0.05 * |gt|)``, reported beside the original's Bad.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["ImageResult", "Summary", "eval_mask", "image_metrics", "MetricAccumulator", "PROTOCOL_MAX_DISP",
           "protocol_max_disp", "saturated_fraction", "SATURATION_WARN", "D1_ABS", "D1_REL", "d1_outliers"]

#: The original evaluation's mask limit (its ``gwc_max_disp``): GT at or above is left out.
PROTOCOL_MAX_DISP = 192
#: KITTI's D1 outlier: error above 3 px and above 5 % of the ground truth.
D1_ABS = 3.0
D1_REL = 0.05
#: Share of pixels within 1 px of the model's range above which a prediction is suspect.
SATURATION_WARN = 0.01


def protocol_max_disp(model_max_disp: float | None) -> float:
    """The mask limit of the original protocol: 192, or the model's range where it is
    larger (the original's '576' checkpoints are evaluated at 576). Never the smaller
    range of a small model: that would silently drop the far pixels from the score."""
    if model_max_disp is None:
        return float(PROTOCOL_MAX_DISP)
    return float(max(PROTOCOL_MAX_DISP, model_max_disp))


def saturated_fraction(pred: np.ndarray, max_disp: float, margin: float = 1.0) -> float:
    """Share of finite pixels of ``pred [H, W]`` at or above ``max_disp - margin``: a model
    cannot predict beyond its cost-volume range, so larger true disparities pile up there."""
    p = np.asarray(pred, dtype=np.float64)
    finite = np.isfinite(p)
    n = int(finite.sum())
    if n == 0:
        return 0.0
    return float((p[finite] >= max_disp - margin).sum()) / n


@dataclass(frozen=True)
class ImageResult:
    """Metrics of one image; ``epe``/``bad``/``d1`` are None when ``valid_pixels == 0``."""

    name: str
    epe: float | None
    bad: float | None
    valid_pixels: int
    d1: float | None = None

    @property
    def excluded(self) -> bool:
        return self.valid_pixels == 0


def d1_outliers(err: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``bool``: KITTI's D1 outliers, ``err > 3`` and ``err > 0.05 * |gt|`` (NaN error counts)."""
    e = np.where(np.isnan(err), np.inf, err)
    return (e > D1_ABS) & (e > D1_REL * np.abs(gt))


def eval_mask(gt, valid, max_disp: float | None = None):
    """The one ground-truth mask (metrics, error pictures, the training loss):
    ``bool [..., H, W]``, ``valid >= 0.5``, ``gt`` finite and, if ``max_disp`` is
    set, ``gt < max_disp``. Operators only, so numpy arrays and (traced) jax
    arrays both work; lists are taken as numpy arrays."""
    if not hasattr(gt, "shape"):
        gt = np.asarray(gt)
    if not hasattr(valid, "shape"):
        valid = np.asarray(valid)
    m = (valid >= 0.5) & (abs(gt) < float("inf"))  # NaN and +-inf ground truth are never scored
    if max_disp is not None:
        m = m & (gt < max_disp)
    return m


def image_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    valid: np.ndarray,
    threshold: float,
    max_disp: float | None = None,
    name: str = "",
) -> ImageResult:
    """EPE and Bad (percent) of one image.

    Parameters
    ----------
    pred, gt, valid : np.ndarray
        ``[H, W]`` each (a leading singleton axis is accepted).

    Notes
    -----
    A non-finite prediction inside the mask counts as infinite error and as
    an outlier, so it is visible in the result instead of being hidden by NaN
    comparisons.
    """
    p = np.squeeze(np.asarray(pred, dtype=np.float64))
    g = np.squeeze(np.asarray(gt, dtype=np.float64))
    v = np.squeeze(np.asarray(valid))
    if not (p.shape == g.shape == v.shape):
        raise ValueError(f"shape mismatch: pred {p.shape}, gt {g.shape}, valid {v.shape}")
    m = eval_mask(g, v, max_disp)
    n = int(m.sum())
    if n == 0:
        return ImageResult(name, None, None, 0)
    e = np.abs(p[m] - g[m])
    e = np.where(np.isnan(e), np.inf, e)
    epe = float(e.mean())
    bad = 100.0 * float((e > threshold).mean())
    d1 = 100.0 * float(d1_outliers(e, g[m]).mean())
    return ImageResult(name, epe, bad, n, d1)


@dataclass(frozen=True)
class Summary:
    """Means over the images that had valid pixels."""

    epe: float | None
    bad: float | None
    images: int
    excluded: list[str]
    threshold: float
    max_disp: float | None
    d1: float | None = None

    def as_dict(self) -> dict:
        return asdict(self)


class MetricAccumulator:
    """Collect per-image metrics and average them over images.

    Parameters
    ----------
    threshold : float
        Bad-pixel threshold in px (strictly greater counts as bad).
    max_disp : float, optional
        GT at or above this value is left out; None keeps all valid pixels.
    """

    def __init__(self, threshold: float, max_disp: float | None = None):
        self.threshold = float(threshold)
        self.max_disp = max_disp
        self.results: list[ImageResult] = []

    def add(self, name: str, pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> ImageResult:
        """Score one image, remember and return its result."""
        return self.record(image_metrics(pred, gt, valid, self.threshold, self.max_disp, name=name))

    def record(self, result: ImageResult) -> ImageResult:
        """Remember a result scored elsewhere (``evaluate``) and return it."""
        self.results.append(result)
        return result

    def rows(self) -> list[dict]:
        """Per-image rows ``{name, epe, bad, valid_pixels, excluded}`` for a CSV."""
        return [dict(asdict(r), excluded=r.excluded) for r in self.results]

    @property
    def excluded(self) -> list[str]:
        return [r.name for r in self.results if r.excluded]

    def summary(self) -> Summary:
        """Plain mean of per-image EPE and Bad over the non-excluded images."""
        used = [r for r in self.results if not r.excluded]
        if not used:
            return Summary(None, None, 0, self.excluded, self.threshold, self.max_disp)
        epe = math.fsum(r.epe for r in used) / len(used)
        bad = math.fsum(r.bad for r in used) / len(used)
        d1 = math.fsum(r.d1 for r in used) / len(used)
        return Summary(epe, bad, len(used), self.excluded, self.threshold, self.max_disp, d1)
