"""DPT head of Depth Anything V2: mono mode (context + relative depth) and stereo
mode (the four fused levels)."""
from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax

from . import ops
from .layers import Conv, ConvTranspose, ResidualConvUnit


class FeatureFusionBlock(nn.Module):
    """out = x0 (+ RCU1(x1)); RCU2; out_conv 1x1, all at x0's own resolution.

    The original resizes to the block's own size (an identity) and upsamples to the
    next level outside, after out_conv.
    """

    @nn.compact
    def __call__(self, x0, x1=None):
        rcu1 = ResidualConvUnit(name="resConfUnit1")
        out = x0
        if x1 is not None:
            out = out + rcu1(x1)
        elif self.is_initializing():
            rcu1(x0)  # unused by refinenet4, but part of every checkpoint
        out = ResidualConvUnit(name="resConfUnit2")(out)
        return Conv(out.shape[-1], 1, name="out_conv")(out)


class Scratch(nn.Module):
    features: int

    @nn.compact
    def __call__(self, layers, mono: bool):
        f = self.features
        rn = [Conv(f, 3, padding=1, use_bias=False, name=f"layer{i + 1}_rn")(x)
              for i, x in enumerate(layers)]
        paths = [None] * 4
        paths[3] = FeatureFusionBlock(name="refinenet4")(rn[3])
        for i in (2, 1, 0):
            up = ops.resize_bilinear_ac(paths[i + 1], *rn[i].shape[1:3])
            paths[i] = FeatureFusionBlock(name=f"refinenet{i + 1}")(up, rn[i])
        oc1 = Conv(f // 2, 3, padding=1, name="output_conv1")
        oc2a = Conv(32, 3, padding=1, name="output_conv2_0")
        oc2b = Conv(1, 1, name="output_conv2_2")
        if mono or self.is_initializing():
            ctx = oc1(paths[0])
            depth = jax.nn.relu(oc2b(jax.nn.relu(oc2a(ctx))))
            if mono:
                return ctx, depth[..., 0]
        return paths


class DPTHead(nn.Module):
    """tokens: four `[B,h,w,C]` maps at 1/16 of the (ViT) input.

    mono=True -> (ctx `[B,4h,4w,F/2]` (pre-activation output_conv1), depth `[B,4h,4w]`).
    mono=False -> [p1 `[B,4h,4w,F]`, p2 (2h), p3 (h), p4 (h/2)].
    """

    features: int
    out_channels: Sequence[int]

    @nn.compact
    def __call__(self, tokens, mono: bool):
        layers = []
        for i, x in enumerate(tokens):
            x = Conv(self.out_channels[i], 1, name=f"projects_{i}")(x)
            if i == 0:
                x = ConvTranspose(self.out_channels[0], 4, 4, name="resize_layers_0")(x)
            elif i == 1:
                x = ConvTranspose(self.out_channels[1], 2, 2, name="resize_layers_1")(x)
            elif i == 3:
                x = Conv(self.out_channels[3], 3, 2, 1, name="resize_layers_3")(x)
            layers.append(x)
        return Scratch(self.features, name="scratch")(layers, mono)
