"""3x3 convolutions by Winograd's minimal filtering F(2x2, 3x3), in blocks.

A 3x3 stride-1 convolution computes each 2x2 output tile from a 4x4 input tile; with
Winograd's transforms (Lavin & Gray 2016: input B^T d B, kernel G g G^T, output A^T m A)
the 36 multiply-adds per channel pair become 16, one batched matmul over the 16
transformed positions. The transforms are additions only (kernel: halves), so the
result differs from the direct convolution by float32 rounding (about 1e-5 of the
output's scale, closer to float64 than XLA's own). XLA:CPU runs the transforms as
memory-bound passes, so the image is cut into blocks of 16 x 32..64 output pixels, each
transformed, multiplied and transformed back by one step of a loop, while its data is
still in cache.

Measured on a 2-core Zen 3 (float32, best of 7, README "Speed"): 64x128 pixels,
256 -> 256 channels 35-39 ms against XLA's 55-57 ms; 768 -> 256 136 against 171;
96x192, 256 -> 256 102 against 133; 128 channels at 64x128 12 against 14; but 64
channels and fewer, or 16x32 pixels and fewer, are faster as XLA's convolution: `plan`
takes the blocked form only for the shapes where it was measured ahead. The layers ask
for it with `layers.Conv(winograd=True)`: the recurrent unit's, which run once per
iteration (ViT-L's iterations 0.61x their time); in the once-per-pair fixed part it
saved nothing and cost memory.
"""
from __future__ import annotations

import os
from typing import Optional, Tuple

import jax.numpy as jnp
from jax import lax

from . import xla_options

MIN_CHANNELS = 128  # input and output channels: below, XLA's direct convolution wins
MIN_PIXELS = 32 * 64  # output pixels per image: below, the transforms' overhead wins
BLOCK_H = 16
BLOCK_WS = (64, 32)  # block widths tried, the first preferred on equal padding

SWITCH = "PS_JAX_WINOGRAD"  # "0": every convolution is XLA's (read when a program is traced)

# F(2x2, 3x3): Y = A^T [(G g G^T) * (B^T d B)] A
_G = ((1.0, 0.0, 0.0), (0.5, 0.5, 0.5), (0.5, -0.5, 0.5), (0.0, 0.0, 1.0))


def enabled() -> bool:
    """False when the environment says PS_JAX_WINOGRAD=0."""
    return os.environ.get(SWITCH, "1").strip() != "0"


def plan(shape, kernel_shape, dtype, avx512: Optional[bool] = None) -> Optional[Tuple[int, int]]:
    """The block (rows, columns) for x `shape` `[B,H,W,C]` and a `[3,3,C,O]` kernel on
    this host's CPU (`ops.conv2d` takes it for CPU lowerings only), or None where
    XLA's convolution is the choice: a CPU other than x86 without AVX-512
    (`xla_options.cpu_has_avx512`, or `avx512`; the only kind measured), another dtype
    than float32, narrow channels, small images, or PS_JAX_WINOGRAD=0."""
    if not enabled() or jnp.dtype(dtype) != jnp.float32:
        return None
    if (xla_options.cpu_has_avx512() if avx512 is None else avx512) is not False:
        return None
    _, h, w, c = shape
    if tuple(kernel_shape[:2]) != (3, 3) or min(c, kernel_shape[-1]) < MIN_CHANNELS or h * w < MIN_PIXELS:
        return None
    bw = min(BLOCK_WS, key=lambda b: (-(-w // b) * b, -b))  # least padding, then the wider
    return BLOCK_H, bw


def kernel_transform(kernel):
    """`[3,3,C,O]` -> `[16,C,O]`: G g G^T at each of the 4x4 tile positions."""
    g = jnp.asarray(_G, kernel.dtype)
    return jnp.einsum("ai,ijco,bj->abco", g, kernel, g).reshape((16,) + kernel.shape[2:])


def _bt(d0, d1, d2, d3):
    """B^T along one axis: four taps -> four transformed taps."""
    return d0 - d2, d1 + d2, d2 - d1, d1 - d3


def _at(m0, m1, m2, m3):
    """A^T along one axis: four transformed values -> two outputs."""
    return m0 + m1 + m2, m1 - m2 - m3


def _block(xp, u, bh: int, bw: int):
    """One padded block `[N,bh+2,bw+2,C]`, u `[16,C,O]` -> `[N,bh,bw,O]`."""
    n, c = xp.shape[0], xp.shape[-1]
    th, tw = bh // 2, bw // 2
    rows = _bt(*(xp[:, r:r + bh:2] for r in range(4)))  # each [N, th, bw+2, C]
    v = [t for row in rows for t in _bt(*(row[:, :, s:s + bw:2] for s in range(4)))]
    v = jnp.stack(v, 0).reshape(16, n * th * tw, c)
    m = jnp.einsum("tpc,tco->tpo", v, u).reshape((4, 4, n, th, tw, -1))
    r0, r1 = _at(*m)
    (y00, y01), (y10, y11) = _at(*r0), _at(*r1)
    y = jnp.stack([jnp.stack([y00, y01], -2), jnp.stack([y10, y11], -2)], 2)  # [N,th,2,tw,2,O]
    return y.reshape(n, bh, bw, -1)


def _blocks(x, bh: int, bw: int):
    """x `[B,H,W,C]` -> `[nh*nw, B, bh+2, bw+2, C]`: each block's input with the
    convolution's zero border (and zeros past the image), sliced and padded per block
    so that no padded copy of the whole input is made."""
    _, h, w, _ = x.shape
    out = []
    for i in range(-(-h // bh)):
        for j in range(-(-w // bw)):
            r0, r1, c0, c1 = i * bh - 1, (i + 1) * bh + 1, j * bw - 1, (j + 1) * bw + 1
            part = x[:, max(r0, 0):min(r1, h), max(c0, 0):min(c1, w)]
            out.append(jnp.pad(part, ((0, 0), (max(-r0, 0), max(r1 - h, 0)),
                                      (max(-c0, 0), max(c1 - w, 0)), (0, 0))))
    return jnp.stack(out, 0)


def conv3x3(x, kernel, block: Tuple[int, int]):
    """x `[B,H,W,C]`, kernel `[3,3,C,O]` -> `[B,H,W,O]`: torch's Conv2d(3, stride 1,
    padding 1) without bias, in `block` = (rows, columns) blocks (`plan`)."""
    # XLA would hoist the kernel transform out of the refinement loop and keep every
    # transformed kernel for the whole loop (about 75 MB at ViT-L); tied to the input,
    # it is made where it is used (a few MFLOP)
    kernel, x = lax.optimization_barrier((kernel, x))
    b, h, w, _ = x.shape
    bh, bw = block
    nh, nw = -(-h // bh), -(-w // bw)
    blocks = _blocks(x, bh, bw)
    u = kernel_transform(kernel.astype(x.dtype))
    # the output blocks' buffer, zeros made from this input: a constant one would be
    # shared by every such convolution and copied early, all copies alive together
    zero = jnp.zeros((), x.dtype) * x[0, 0, 0, 0]
    out = jnp.broadcast_to(zero, (nh * nw, b, bh, bw, kernel.shape[-1]))
    # one block's data stays in cache through its transforms and products; every
    # element of `out` is overwritten
    out = lax.fori_loop(0, nh * nw, lambda i, o: lax.dynamic_update_index_in_dim(
        o, _block(blocks[i], u, bh, bw), i, 0), out)
    out = out.reshape(nh, nw, b, bh, bw, -1).transpose(2, 0, 3, 1, 4, 5)
    return out.reshape(b, nh * bh, nw * bw, -1)[:, :h, :w]
