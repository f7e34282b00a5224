"""Colour jitter on uint8 RGB images with the arithmetic of PIL's enhancers.

The original pipeline runs torchvision's ``ColorJitter`` on PIL images, which
delegates to ``ImageEnhance`` (brightness, contrast, colour) and to a PIL HSV
round trip (hue). The functions below reproduce that arithmetic with NumPy:
blends in float32 truncated to uint8, integer ITU-R 601 luma, and PIL's
8-bit HSV conversion.
"""

from __future__ import annotations

import numpy as np

__all__ = ["brightness", "contrast", "saturation", "hue", "color_jitter", "jitter_params"]


def _blend(degenerate, image, factor):
    """PIL Image.blend: trunc(d + f * (img - d)) in float32, clipped to 0..255."""
    f = np.float32(factor)
    d = degenerate.astype(np.float32)
    out = d + f * (image.astype(np.float32) - d)
    return np.clip(out, 0, 255).astype(np.uint8)  # truncation toward zero, like the C cast


def _luma(image):
    """PIL RGB->L: (19595 R + 38470 G + 7471 B + 0x8000) >> 16; uint8 [H, W]."""
    im = image.astype(np.uint32)
    return ((im[..., 0] * 19595 + im[..., 1] * 38470 + im[..., 2] * 7471 + 0x8000) >> 16).astype(np.uint8)


def brightness(image, factor):
    """uint8 [H, W, 3] -> uint8 [H, W, 3], blend with black."""
    return _blend(np.zeros_like(image), image, factor)


def contrast(image, factor):
    """Blend with the rounded mean grey level of the whole image."""
    mean = int(_luma(image).mean(dtype=np.float64) + 0.5)
    return _blend(np.full_like(image, mean), image, factor)


def saturation(image, factor):
    """Blend with the image's own grey version."""
    grey = np.repeat(_luma(image)[..., None], 3, axis=2)
    return _blend(grey, image, factor)


def _tables():
    """Lookup tables for the HSV round trip, built once (~1 MB)."""
    global _T
    if _T is None:
        f32, f64 = np.float32, np.float64
        k = np.arange(256)
        den = np.maximum(k, 1).astype(f32)
        div = k[:, None].astype(f32) / den[None, :]  # [num, den] float32 ratios, as PIL's floats
        us = np.clip((div.astype(f64) * 255.0).astype(np.int32), 0, 255).astype(np.uint8)  # [cr, max]
        hf = k.astype(f64) * 6.0 / 255.0
        sector = (np.floor(hf).astype(np.int32) % 6).astype(np.uint8)
        frac = (hf - np.floor(hf)).astype(f32)
        fs = (k.astype(f64) / 255.0).astype(f32)
        # p depends on (s, v); q and t on (h, s) times v
        p = np.floor(k[None, :].astype(f64) * (1.0 - fs[:, None].astype(f64)) + 0.5).astype(np.uint8)
        qf = 1.0 - (fs[None, :] * frac[:, None]).astype(f64)  # [h, s]
        tf = 1.0 - fs[None, :].astype(f64) * (1.0 - frac[:, None].astype(f64))
        _T = dict(div=div, us=us, sector=sector, p=p, q=qf.ravel(), t=tf.ravel())
    return _T


_T = None
# per sector, which of (v, t, p, q) feeds R, G, B
_PICK = np.array([(0, 1, 2), (3, 0, 2), (2, 0, 1), (2, 3, 0), (1, 2, 0), (0, 2, 3)], np.intp)


def _rgb_to_hsv(image):
    """PIL's 8-bit RGB->HSV; uint8 [H, W, 3] -> (h, s, v) uint8 [H, W] each."""
    T = _tables()
    f32, f64 = np.float32, np.float64
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    maxc = np.maximum(np.maximum(r, g), b)
    cr = (maxc - np.minimum(np.minimum(r, g), b)).astype(np.int32)
    div = T["div"].ravel()
    ratio = lambda c: div[(maxc - c).astype(np.int32) * 256 + cr]  # uint8 differences never wrap
    rc, gc, bc = ratio(r), ratio(g), ratio(b)
    # float32 ratios with double-precision constants, as in PIL's C code
    h_r = bc - gc
    h_g = (2.0 + rc.astype(f64) - bc).astype(f32)
    h_b = (4.0 + gc.astype(f64) - rc).astype(f32)
    h = np.where(r == maxc, h_r, np.where(g == maxc, h_g, h_b))
    h = np.fmod(h.astype(f64) / 6.0 + 1.0, 1.0).astype(f32)
    uh = np.clip((h.astype(f64) * 255.0).astype(np.int32), 0, 255).astype(np.uint8)
    uh[cr == 0] = 0
    us = T["us"].ravel()[cr * 256 + maxc]  # cr == 0 gives 0, as PIL's grey branch
    return uh, us, maxc


def _hsv_to_rgb(h, s, v):
    """PIL's 8-bit HSV->RGB; uint8 [H, W] each -> uint8 [H, W, 3]."""
    T = _tables()
    hs = h.astype(np.intp) * 256 + s
    vf = v.astype(np.float64)
    # values are >= 0, so C's round() (half away from zero) is floor(x + 0.5)
    q = np.floor(vf * T["q"][hs] + 0.5).astype(np.uint8)
    t = np.floor(vf * T["t"][hs] + 0.5).astype(np.uint8)
    p = T["p"][s, v]
    stack = np.stack([v.astype(np.uint8), t, p, q])  # [4, H, W]
    pick = _PICK[T["sector"][h]]  # [H, W, 3]
    out = np.take_along_axis(stack, np.moveaxis(pick, -1, 0), axis=0)  # [3, H, W]
    out = np.moveaxis(out, 0, -1)
    grey = s == 0
    out[grey] = v[grey][:, None]
    return np.ascontiguousarray(out)


def hue(image, factor):
    """Shift PIL's 8-bit hue by trunc(factor * 255) with wrap-around; factor in [-0.5, 0.5]."""
    h, s, v = _rgb_to_hsv(image)
    shift = np.int16(factor * 255).astype(np.uint8)
    h = (h.astype(np.uint16) + shift).astype(np.uint8)  # wraps modulo 256 like uint8 addition
    return _hsv_to_rgb(h, s, v)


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
    out = np.asarray(image, np.uint8)
    for k in order:
        out = ops[k](out)
    return out
