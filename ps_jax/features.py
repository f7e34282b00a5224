"""Stereo feature networks: feature transfer, CNN stem, desc / cnet / hnet / conf,
and the superpixel (spx) branch used for context upsampling in training."""
from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import ops
from .layers import BasicConv, Conv, ConvTranspose


def _in_relu(x):
    return jax.nn.relu(ops.instance_norm(x))


class FeatTransfer(nn.Module):
    """DPT paths [p1..p4] (`[B,*,*,F]` at 1/4..1/32) -> [f4, f8, f16, f32] with
    feat_dim channels."""

    feat_dim: Sequence[int]

    @nn.compact
    def __call__(self, paths):
        d = self.feat_dim
        p1, p2, p3, p4 = paths
        f32 = _in_relu(Conv(d[3], 3, padding=1, use_bias=False, name="conv32x_0")(p4))
        outs = [f32]
        prev = f32
        for p, k, up_name, res_name, conv_name in (
            (p3, 2, "conv_up_32x", "res_16x", "conv16x_0"),
            (p2, 1, "conv_up_16x", "res_8x", "conv8x_0"),
            (p1, 0, "conv_up_8x", "res_4x", "conv4x_0"),
        ):
            up = ConvTranspose(d[k], 3, 2, 1, output_padding=1, name=up_name)(prev)
            x = Conv(d[k], 3, padding=1, use_bias=False, name=conv_name)(jnp.concatenate([p, up], -1))
            prev = _in_relu(x) + Conv(d[k], 1, name=res_name)(p)
            outs.append(prev)
        return outs[::-1]


def stem(x, stem_dim: Sequence[int]):
    """Five stride-2 stages on the full-resolution image: `[B,H,W,3]` ->
    [stem_0 (1/2) .. stem_4 (1/32)]. Called inside the parent's compact scope, so
    the layers are the parent's `stem_{k}_{0,1}` (torch `stem.k.0/1`)."""
    outs = []
    for k, c in enumerate(stem_dim):
        x = BasicConv(c, 3, 2, 1, act="leaky", name=f"stem_{k}_0")(x)
        x = BasicConv(c, 3, 1, 1, act="relu", name=f"stem_{k}_1")(x)
        outs.append(x)
    return outs


def conv_head(x, features: int, prefix: str):
    """BasicConv 3x3 (same width, IN + leaky) -> 1x1 conv with bias: desc, cnet[i],
    hnet[i] and conf (parent's `<prefix>_0`, `<prefix>_1`)."""
    x = BasicConv(x.shape[-1], 3, 1, 1, name=f"{prefix}_0")(x)
    return Conv(features, 1, name=f"{prefix}_1")(x)


def spx_branch(match_left, stem0, s0: int, s1: int):
    """Context-upsampling weights from match_left `[B,h,w,d0]` and the left image's
    stem_0 `[B,2h,2w,s0]` -> softmax weights `[B,4h,4w,9]` (parent's spx_4, spx_2, spx)."""
    x = BasicConv(s1, 3, 1, 1, name="spx_4_0")(match_left)
    x = BasicConv(s1, 3, 1, 1, act="relu", name="spx_4_1")(x)  # the second one is ReLU
    x = Conv2x(s0, name="spx_2")(x, stem0)
    logits = ConvTranspose(9, 4, 2, 1, name="spx")(x)
    return jax.nn.softmax(ops.at_least_f32(logits), axis=-1)


class Conv2x(nn.Module):
    """deconv k4 s2 p1 (+IN+leaky), concatenate the skip, BasicConv 3x3."""

    features: int

    @nn.compact
    def __call__(self, x, rem):
        x = BasicConv(self.features, 4, 2, 1, deconv=True, name="conv1")(x)
        x = jnp.concatenate([x, rem], -1)
        return BasicConv(2 * self.features, 3, 1, 1, name="conv2")(x)
