"""The training augmentor of the original recipe, driven by an explicit RNG.

Order: Driving dilation -> colour jitter -> right-image erase -> scale/stretch
-> crop (with vertical jitter of the right crop for dense data). All random
numbers come from the ``np.random.Generator`` passed in, so a sample is a pure
function of (inputs, generator state).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from train.data.jitter import color_jitter, jitter_params

__all__ = ["Augmentor", "dilate_disparity", "resize_sparse"]

# cv2's 3x3 ellipse is the 4-neighbour cross
_CROSS = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))


def dilate_disparity(disp):
    """Grey dilation with the 3x3 cross; float32 [H, W] -> float32 [H, W]."""
    return cv2.dilate(disp, _CROSS)


def resize_sparse(disp, valid, sx, sy):
    """Re-scatter valid points of a sparse map after scaling by (sx, sy).

    disp, valid: float32 [H, W]. Returns float32 [round(H*sy), round(W*sx)] each.
    A point (x, y) moves to (round(x*sx), round(y*sy)) with value d*sx; points
    landing on row 0 or column 0 (or outside) are dropped.
    """
    h, w = disp.shape
    h1, w1 = int(np.round(h * sy)), int(np.round(w * sx))
    ys, xs = np.nonzero(valid >= 0.5)
    d = disp[ys, xs] * np.float64(sx)
    xx = np.round(xs * np.float64(sx)).astype(np.int32)
    yy = np.round(ys * np.float64(sy)).astype(np.int32)
    keep = (xx > 0) & (xx < w1) & (yy > 0) & (yy < h1)
    out_d = np.zeros((h1, w1), np.float32)
    out_v = np.zeros((h1, w1), np.float32)
    out_d[yy[keep], xx[keep]] = d[keep]
    out_v[yy[keep], xx[keep]] = 1.0
    return out_d, out_v


@dataclass
class Augmentor:
    """Callable ``aug(sample, rng) -> dict`` of left/right float32 [h, w, 3] 0..255,
    disp/valid float32 [h, w] with (h, w) = ``crop``.

    ``sample`` holds ``left``/``right`` uint8 [H, W, 3] (float 0..255 is cast),
    ``disp``/``valid`` float32 [H, W] and the flags ``sparse`` and ``dilate``
    (Scene Flow Driving).
    """

    crop: tuple = (384, 768)
    min_scale: float = -0.2  # log2 of the scale range
    max_scale: float = 0.4
    stretch_prob: float = 0.8
    max_stretch: float = 0.2
    scale_prob: float = 1.0
    color: bool = True
    asymmetric_prob: float = 0.2
    brightness: tuple = (0.6, 1.4)
    contrast: tuple = (0.6, 1.4)
    saturation: tuple = (0.0, 1.4)
    hue: float = 0.5 / 3.14
    erase_prob: float = 0.5
    erase_max: int = 2
    erase_bound: tuple = (50, 100)  # side lengths drawn from [lo, hi)
    y_jitter: bool = True

    def _jitter(self, rng, *images):
        draw = lambda: jitter_params(rng, self.brightness, self.contrast, self.saturation, self.hue)
        if rng.random() < self.asymmetric_prob:
            return [color_jitter(im, draw()) for im in images]
        # shared parameters; contrast uses the mean grey of the stacked pair
        stack = color_jitter(np.concatenate(images, axis=0), draw())
        return np.split(stack, len(images), axis=0)

    def _erase(self, rng, image):
        h, w = image.shape[:2]
        if rng.random() < self.erase_prob:
            mean = image.reshape(-1, 3).mean(axis=0)
            image = image.copy()
            for _ in range(int(rng.integers(1, self.erase_max + 1))):
                x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
                dx = int(rng.integers(*self.erase_bound))
                dy = int(rng.integers(*self.erase_bound))
                image[y0:y0 + dy, x0:x0 + dx] = mean
        return image

    def _scales(self, rng, h, w, sparse):
        ch, cw = self.crop
        floor = max((ch + 1) / h, (cw + 1) / w)
        s = 2.0 ** rng.uniform(self.min_scale, self.max_scale)
        sx = sy = s
        if not sparse and rng.random() < self.stretch_prob:
            sx *= 2.0 ** rng.uniform(-self.max_stretch, self.max_stretch)
            sy *= 2.0 ** rng.uniform(-self.max_stretch, self.max_stretch)
        return max(sx, floor), max(sy, floor), floor

    def __call__(self, sample, rng):
        left, right = sample["left"], sample["right"]
        disp = np.asarray(sample["disp"], np.float32)
        valid = np.asarray(sample["valid"], np.float32)
        sparse = bool(sample.get("sparse", False))
        if sample.get("dilate", False):
            disp = dilate_disparity(disp)
        if self.color:
            left, right = self._jitter(rng, np.asarray(left, np.uint8), np.asarray(right, np.uint8))
        # float from here on: the erase colour and the resize keep fractions
        left, right = np.asarray(left, np.float32), np.asarray(right, np.float32)
        right = self._erase(rng, right)

        h, w = left.shape[:2]
        sx, sy, floor = self._scales(rng, h, w, sparse)
        if rng.random() < self.scale_prob or floor > 1:
            rs = lambda a, mode: cv2.resize(a, None, fx=sx, fy=sy, interpolation=mode)
            left, right = rs(left, cv2.INTER_LINEAR), rs(right, cv2.INTER_LINEAR)
            if sparse:
                disp, valid = resize_sparse(disp, valid, sx, sy)
            else:
                disp = rs(disp, cv2.INTER_LINEAR) * np.float64(sx)
                valid = rs(valid, cv2.INTER_NEAREST)

        ch, cw = self.crop
        h, w = left.shape[:2]
        if not sparse and self.y_jitter:
            yj = min(2, (h - ch) // 2)
            y0 = int(rng.integers(yj, h - ch - yj + 1))
            x0 = int(rng.integers(0, w - cw + 1))
            y1 = y0 + int(rng.integers(-yj, yj + 1))
        else:
            y0 = int(rng.integers(0, h - ch + 1))
            x0 = int(rng.integers(0, w - cw + 1))
            y1 = y0
        cut = lambda a, y: np.ascontiguousarray(a[y:y + ch, x0:x0 + cw])
        return {
            "left": cut(left, y0).astype(np.float32),
            "right": cut(right, y1).astype(np.float32),
            "disp": cut(disp, y0).astype(np.float32),
            "valid": cut(valid, y0).astype(np.float32),
        }
