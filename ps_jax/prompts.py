"""The prompt encoders: the structure cue (mono feature + |norm mono - norm stereo|)
and the motion cue (sampled costs + disparity), both `[B,h,w,F]`."""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import ops
from .layers import Conv


class PromptEncoder(nn.Module):
    """Context branch relu(conv3x3(relu(conv1x1(c)))) and a 1-channel branch
    relu(conv3x3(relu(conv7x7(d)))), fused by relu(conv3x3(cat)) -> `[B,h,w,out]`.

    `context` and `fuse_context` are separate so that a loop-invariant context (the
    mono feature) is encoded, and its half of the fusing convolution applied, once per
    pair instead of once per iteration.
    """

    hidden: int
    out: int
    winograd: bool = False  # see `layers.Conv`

    def setup(self):
        w = self.winograd
        self.convc1 = Conv(self.hidden, 1)
        self.convc2 = Conv(self.hidden, 3, padding=1, winograd=w)
        self.convd1 = Conv(self.hidden, 7, padding=3)
        self.convd2 = Conv(self.hidden, 3, padding=1, winograd=w)
        self.conv = Conv(self.out, 3, padding=1, winograd=w, in_features=2 * self.hidden)

    def context(self, c_in):
        """c_in `[B,h,w,Cc]` -> `[B,h,w,hidden]`."""
        return jax.nn.relu(self.convc2(jax.nn.relu(self.convc1(c_in))))

    def fuse_context(self, c):
        """c: the output of `context` -> `[B,h,w,out]`: its part of the fusing
        convolution, bias included (before the ReLU), for `__call__(..., fused=True)`."""
        return self.conv(c, channels=(0, self.hidden))

    def _disparity_branch(self, d, dtype):
        return jax.nn.relu(self.convd2(jax.nn.relu(self.convd1(d[..., None].astype(dtype)))))

    def __call__(self, c, d, fused: bool = False):
        """c: the output of `context` (or of `fuse_context` with `fused`); d `[B,h,w]`
        -> `[B,h,w,out]`."""
        e = self._disparity_branch(d, c.dtype)
        if fused:
            if c.shape[-1] != self.out:
                raise ValueError(f"fused=True takes `fuse_context`'s output ({self.out} channels), "
                                 f"got {c.shape[-1]} (`context`'s output has {self.hidden})")
            return jax.nn.relu(c + self.conv(e, channels=(self.hidden, 2 * self.hidden), bias=False))
        return jax.nn.relu(self.conv(jnp.concatenate([c, e], -1)))


def structure_context(encoder: PromptEncoder, mono_ctx):
    """The structure cue's loop-invariant part: the mono feature `[B,h,w,F/2]` through the
    context branch and its half of the fusing convolution -> `[B,h,w,F-1]`."""
    return encoder.fuse_context(encoder.context(mono_ctx))


def structure_cue(encoder: PromptEncoder, context, norm_depth, disp):
    """The structure prompt: cat(encoder(context, diff), diff) with diff =
    |norm_depth - normalize(disp)|; context from `structure_context`.
    -> (`[B,h,w,F]`, norm_disp `[B,h,w]`)."""
    norm_disp, _, _ = ops.normalize_disparity(disp)
    diff = jnp.abs(norm_depth - norm_disp)
    enc = encoder(context, diff, fused=True)
    return jnp.concatenate([enc, diff[..., None].astype(enc.dtype)], -1), norm_disp


def motion_cue(encoder: PromptEncoder, corr, disp, dtype):
    """The motion prompt: cat(encoder(corr, disp), disp) -> `[B,h,w,F]`."""
    enc = encoder(encoder.context(corr.astype(dtype)), disp)
    return jnp.concatenate([enc, disp[..., None].astype(enc.dtype)], -1)
