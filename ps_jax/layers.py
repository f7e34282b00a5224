"""Flax Linen layers with PyTorch parameter semantics.

Parameters keep the original's module names (so a checkpoint key maps to a Flax
path by a fixed rule) and PyTorch's default initialisation. Kernels are stored
channels-last: conv `[k..., in, out]`, transposed conv `[k..., in, out]`,
linear `[in, out]`. Computation follows the dtype of the input.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import init as initializers
from . import ops
from .init import torch_uniform


def _tuple(v, n):
    return (v,) * n if isinstance(v, int) else tuple(v)


class Conv(nn.Module):
    """Conv2d / Conv3d (`ndim`), torch padding. x `[B,(D,)H,W,C]`."""

    features: int
    kernel_size: int = 3
    stride: int = 1
    padding: int = 0
    use_bias: bool = True
    ndim: int = 2
    zero_init: bool = False  # kernel and bias start at 0 (a residual branch that starts closed)
    # Winograd's form where `ps_jax.winograd.plan` takes the shape: set in the recurrent
    # unit, run 32 times per pair; elsewhere it saved no time and cost memory
    winograd: bool = False
    # the kernel's input channels when a call may pass only some of them (`channels`)
    in_features: Optional[int] = None

    @nn.compact
    def __call__(self, x, channels: Optional[Tuple[int, int]] = None, bias: bool = True):
        """`channels=(start, stop)`: x holds only those input channels and meets only
        their slice of the kernel (a convolution is a sum over input channels, so a
        concatenated input's convolution is the sum of its parts'); `bias=False` leaves
        the bias out of this part."""
        k = _tuple(self.kernel_size, self.ndim)
        cin = self.in_features or x.shape[-1]
        fan_in = cin * math.prod(k)
        init = initializers.zeros if self.zero_init else torch_uniform(fan_in)
        kernel = initializers.param(self, "kernel", init, k + (cin, self.features))
        if channels is not None:
            kernel = kernel[..., channels[0]:channels[1], :]
        if kernel.shape[-2] != x.shape[-1]:
            raise ValueError(f"{self.name}: input of {x.shape[-1]} channels for a kernel slice of {kernel.shape[-2]}")
        if self.ndim == 3:
            y = ops.conv3d(x, kernel, self.stride, self.padding)
        else:
            y = ops.conv2d(x, kernel, self.stride, self.padding, winograd=self.winograd)
        if self.use_bias:
            b = initializers.param(self, "bias", init, (self.features,))
            if bias:
                y = y + b.astype(y.dtype)
        return y


class ConvTranspose(nn.Module):
    """ConvTranspose2d / ConvTranspose3d (k4 s2 p1 only in 3-D). x `[B,(D,)H,W,C]`."""

    features: int
    kernel_size: int
    stride: int
    padding: int = 0
    output_padding: int = 0
    use_bias: bool = True
    ndim: int = 2

    @nn.compact
    def __call__(self, x):
        k = _tuple(self.kernel_size, self.ndim)
        cin = x.shape[-1]
        fan_in = self.features * math.prod(k)  # torch computes it from weight dim 1
        kernel = initializers.param(self, "kernel", torch_uniform(fan_in), k + (cin, self.features))
        if self.ndim == 3:
            if (self.kernel_size, self.stride, self.padding, self.output_padding) != (4, 2, 1, 0):
                raise NotImplementedError("3-D transposed conv is implemented for k4 s2 p1")
            y = ops.conv_transpose3d_k4s2p1(x, kernel)
        else:
            y = ops.conv_transpose2d(x, kernel, self.stride, self.padding, self.output_padding)
        if self.use_bias:
            y = y + initializers.param(self, "bias", torch_uniform(fan_in), (self.features,)).astype(y.dtype)
        return y


class BasicConv(nn.Module):
    """conv (no bias) -> InstanceNorm -> LeakyReLU(0.01) | ReLU | nothing.

    The convolution is the child `conv`, as in the original's `BasicConv`.
    """

    features: int
    kernel_size: int = 3
    stride: int = 1
    padding: int = 1
    act: Optional[str] = "leaky"
    norm: bool = True
    ndim: int = 2
    deconv: bool = False
    winograd: bool = False  # see `Conv`

    @nn.compact
    def __call__(self, x):
        if self.deconv:
            x = ConvTranspose(self.features, self.kernel_size, self.stride, self.padding,
                              use_bias=False, ndim=self.ndim, name="conv")(x)
        else:
            x = Conv(self.features, self.kernel_size, self.stride, self.padding,
                     use_bias=False, ndim=self.ndim, winograd=self.winograd, name="conv")(x)
        return norm_act(x, self.norm, self.act)


def norm_act(x, norm: bool = True, act: Optional[str] = "leaky"):
    """What `BasicConv` applies after its convolution: InstanceNorm, then the activation."""
    if norm:
        x = ops.instance_norm(x)
    if act == "leaky":
        x = ops.leaky_relu(x)
    elif act == "relu":
        x = jax.nn.relu(x)
    return x


class Linear(nn.Module):
    features: int

    @nn.compact
    def __call__(self, x):
        cin = x.shape[-1]
        kernel = initializers.param(self, "kernel", torch_uniform(cin), (cin, self.features))
        bias = initializers.param(self, "bias", torch_uniform(cin), (self.features,))
        return ops.einsum("...i,io->...o", x, kernel.astype(x.dtype)) + bias.astype(x.dtype)


class LayerNorm(nn.Module):
    eps: float = 1e-6

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        scale = initializers.param(self, "scale", initializers.ones, (c,))
        bias = initializers.param(self, "bias", initializers.zeros, (c,))
        xf = ops.at_least_f32(x)
        mean = jnp.mean(xf, -1, keepdims=True)
        var = jnp.mean(jnp.square(xf - mean), -1, keepdims=True)
        y = (xf - mean) * jax.lax.rsqrt(var + self.eps) * scale + bias
        return y.astype(x.dtype)


class ResidualConvUnit(nn.Module):
    """DPT RCU: relu -> conv3x3 -> relu -> conv3x3 -> + input (no BN)."""

    winograd: bool = False  # see `Conv`

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        y = Conv(c, 3, padding=1, winograd=self.winograd, name="conv1")(jax.nn.relu(x))
        y = Conv(c, 3, padding=1, winograd=self.winograd, name="conv2")(jax.nn.relu(y))
        return y + x
