"""Convex upsampling of the refined disparity and context upsampling of the initial one."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import ops


def convex_upsample(disp, mask, factor: int = 4):
    """disp `[B,h,w]` (1/4-res px), mask `[B,h,w,9*factor^2]` (channel k*f^2 + fy*f + fx)
    -> `[B,h*f,w*f]` full-res px: softmax over the 9 neighbours of the zero-padded
    3x3 unfold of factor*disp."""
    b, h, w = disp.shape
    f = factor
    m = ops.at_least_f32(mask).reshape(b, h, w, 9, f, f)
    m = jax.nn.softmax(m, axis=3)
    nb = ops.unfold3x3(f * ops.at_least_f32(disp))  # [B,h,w,9]
    up = jnp.einsum("bhwkyx,bhwk->bhywx", m, nb, precision=ops.HIGHEST)
    return up.reshape(b, h * f, w * f)


def context_upsample(disp, weights, factor: int = 4):
    """disp `[B,h,w]` (already multiplied by the factor), weights `[B,hf,wf,9]`
    -> `[B,hf,wf]`: zero-padded 3x3 unfold, NEAREST upsampling, weighted sum."""
    nb = ops.unfold3x3(ops.at_least_f32(disp))
    nb = jnp.repeat(jnp.repeat(nb, factor, axis=1), factor, axis=2)
    return jnp.sum(nb * weights, axis=-1)
