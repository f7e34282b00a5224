"""Inference at another resolution: the pair resized by a factor before the network,
the disparity brought back to the input's pixels after it.

A model whose cost volume works at 1/4 resolution resolves finer texture when it sees
the pair larger; the package's default weights run at 1.25x (`api.DEFAULT_WEIGHTS_INPUT_SCALE`,
chosen on held-out synthetic pairs). Both resizes are fixed matrices applied with
einsum, in jax inside an exported program and in numpy on the host for `Model.predict`
(no compile per raw size); the two agree to float32 rounding.
"""
from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np
from jax import lax

from .ops import bicubic_matrix

MIN_SCALE, MAX_SCALE = 0.25, 4.0


def check_scale(scale) -> float:
    """A float in [MIN_SCALE, MAX_SCALE], or ValueError naming the value."""
    try:
        s = float(scale)
    except (TypeError, ValueError):
        raise ValueError(f"input_scale must be a number, got {scale!r}") from None
    if not MIN_SCALE <= s <= MAX_SCALE:
        raise ValueError(f"input_scale must be in [{MIN_SCALE:g}, {MAX_SCALE:g}], got {scale!r}")
    return s


def scaled_size(height: int, width: int, scale: float) -> tuple[int, int]:
    """The size the network sees for an input of `height x width` (rounded to pixels)."""
    return max(1, int(round(height * scale))), max(1, int(round(width * scale)))


@functools.lru_cache(maxsize=None)
def area_matrix(n_out: int, n_in: int) -> np.ndarray:
    """`[n_out, n_in]` weights of an area average (OpenCV's INTER_AREA when shrinking):
    output pixel i covers input [i, i+1) * n_in / n_out, each input pixel weighted by
    its overlap; rows sum to 1."""
    f = n_in / n_out
    lo = np.arange(n_out)[:, None] * f
    hi = lo + f
    x0 = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, x0 + 1) - np.maximum(lo, x0), 0.0, None)
    return (overlap / overlap.sum(axis=1, keepdims=True)).astype(np.float32)


@functools.lru_cache(maxsize=None)
def linear_matrix(n_out: int, n_in: int) -> np.ndarray:
    """`[n_out, n_in]` weights of a bilinear resize with pixel centres at +0.5 (OpenCV's
    INTER_LINEAR, torch's align_corners=False), taps clamped to the border."""
    src = np.clip((np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5, 0.0, n_in - 1)
    i0 = np.minimum(np.floor(src).astype(np.int64), n_in - 1)
    i1 = np.minimum(i0 + 1, n_in - 1)
    t = src - i0
    m = np.zeros((n_out, n_in), np.float64)
    rows = np.arange(n_out)
    np.add.at(m, (rows, i0), 1.0 - t)
    np.add.at(m, (rows, i1), t)
    return m.astype(np.float32)


def _image_matrix(n_out: int, n_in: int) -> np.ndarray:
    # growing: bicubic keeps edges sharp; shrinking: an area average does not alias
    return bicubic_matrix(n_out, n_in, n_out / n_in) if n_out >= n_in else area_matrix(n_out, n_in)


def _disparity_matrix(n_out: int, n_in: int) -> np.ndarray:
    # no overshoot either way: a disparity map has jumps that cubic taps would ring at
    return linear_matrix(n_out, n_in) if n_out >= n_in else area_matrix(n_out, n_in)


def _apply(mh, mw, x):
    """x `[B, H, W, ...]` -> `[B, mh.shape[0], mw.shape[0], ...]`, float32."""
    y = jnp.einsum("oh,bh...->bo...", jnp.asarray(mh), x, precision=lax.Precision.HIGHEST)
    return jnp.einsum("pw,bow...->bop...", jnp.asarray(mw), y, precision=lax.Precision.HIGHEST)


def resize_images(x, height: int, width: int):
    """float32 `[B, H, W, 3]` RGB 0..255 -> `[B, height, width, 3]`: bicubic where it
    grows (A = -0.75, OpenCV's INTER_CUBIC and torch's), an area average where it
    shrinks; clipped to 0..255 (cubic overshoots at edges)."""
    h, w = x.shape[1:3]
    if (h, w) == (height, width):
        return x
    y = _apply(_image_matrix(height, h), _image_matrix(width, w), x.astype(jnp.float32))
    return jnp.clip(y, 0.0, 255.0)


def disparity_to_input(d, height: int, width: int):
    """float32 `[B, h, w]` disparity of the resized pair -> `[B, height, width]` in the
    input's pixels: area-averaged back to the input grid (bilinear where it grows),
    times width / w."""
    h, w = d.shape[1:3]
    if (h, w) == (height, width):
        return d
    y = _apply(_disparity_matrix(height, h), _disparity_matrix(width, w), d.astype(jnp.float32))
    return y * np.float32(width / w)


# Model.predict's host-side steps: the same matrices in numpy (float64), so a new raw size
# costs no compile (programs this small are below the persistent cache's threshold)
def _apply_host(mh, mw, x):
    y = np.einsum("oh,bh...->bo...", mh.astype(np.float64), x.astype(np.float64), optimize=True)
    return np.einsum("pw,bow...->bop...", mw.astype(np.float64), y, optimize=True)


def resize_images_host(x: np.ndarray, height: int, width: int) -> np.ndarray:
    """numpy `resize_images`: float32 `[B, H, W, 3]` -> float32 `[B, height, width, 3]`."""
    h, w = x.shape[1:3]
    if (h, w) == (height, width):
        return np.asarray(x, np.float32)
    y = _apply_host(_image_matrix(height, h), _image_matrix(width, w), x)
    return np.clip(y, 0.0, 255.0).astype(np.float32)


def disparity_to_input_host(d: np.ndarray, height: int, width: int) -> np.ndarray:
    """numpy `disparity_to_input`: float32 `[B, h, w]` -> float32 `[B, height, width]`."""
    h, w = d.shape[1:3]
    if (h, w) == (height, width):
        return np.asarray(d, np.float32)
    y = _apply_host(_disparity_matrix(height, h), _disparity_matrix(width, w), d) * (width / w)
    return y.astype(np.float32)
