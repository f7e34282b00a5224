"""Colour jitter on uint8 RGB images, by Pillow itself.

The original pipeline runs torchvision's ``ColorJitter`` on PIL images, which
delegates to ``ImageEnhance`` (brightness, contrast, colour) and to a PIL HSV round
trip with a wrapped 8-bit hue shift (hue). These functions make the same Pillow calls
on NumPy arrays, so the arithmetic (float blends truncated to uint8, integer luma,
PIL's 8-bit HSV) is Pillow's own.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageEnhance

__all__ = ["brightness", "contrast", "saturation", "hue", "color_jitter", "jitter_params"]


def _enhance(enhancer, image, factor):
    """uint8 [H, W, 3] -> uint8 [H, W, 3] through a PIL ``ImageEnhance`` class."""
    return np.asarray(enhancer(Image.fromarray(image, "RGB")).enhance(float(factor)))


def brightness(image, factor):
    """Blend with black."""
    return _enhance(ImageEnhance.Brightness, image, factor)


def contrast(image, factor):
    """Blend with the rounded mean grey level of the whole image."""
    return _enhance(ImageEnhance.Contrast, image, factor)


def saturation(image, factor):
    """Blend with the image's own grey version."""
    return _enhance(ImageEnhance.Color, image, factor)


def hue(image, factor):
    """Shift PIL's 8-bit hue by trunc(factor * 255) with wrap-around (torchvision's
    ``adjust_hue`` on PIL images); factor in [-0.5, 0.5]."""
    h, s, v = Image.fromarray(image, "RGB").convert("HSV").split()
    shift = np.int16(factor * 255).astype(np.uint8)
    h = Image.fromarray(np.asarray(h, np.uint8) + shift, "L")  # uint8 addition wraps modulo 256
    return np.asarray(Image.merge("HSV", (h, s, v)).convert("RGB"))


def jitter_params(rng, brightness=(0.6, 1.4), contrast=(0.6, 1.4), saturation=(0.0, 1.4), hue=0.5 / 3.14):
    """Draw (order, b, c, s, h): a random permutation of the 4 ops and their factors."""
    order = rng.permutation(4)
    b = rng.uniform(*brightness)
    c = rng.uniform(*contrast)
    s = rng.uniform(*saturation)
    h = rng.uniform(-hue, hue)
    return order, b, c, s, h


def color_jitter(image, params):
    """Apply brightness/contrast/saturation/hue in ``params``' order; uint8 [H, W, 3]."""
    order, b, c, s, h = params
    ops = (lambda im: brightness(im, b), lambda im: contrast(im, c),
           lambda im: saturation(im, s), lambda im: hue(im, h))
    out = np.ascontiguousarray(image, np.uint8)
    for k in order:
        out = ops[k](out)
    return np.array(out)  # writable, like the input
