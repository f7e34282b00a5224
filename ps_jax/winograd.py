"""3x3 convolutions by Winograd's minimal filtering F(2x2, 3x3), in blocks.

A 3x3 stride-1 convolution computes each 2x2 output tile from a 4x4 input tile; with
Winograd's transforms (Lavin & Gray 2016: input B^T d B, kernel G g G^T, output A^T m A)
the 36 multiply-adds per channel pair become 16, one batched matmul over the 16
transformed positions. The transforms are additions only (kernel: halves), so the
result differs from the direct convolution by float32 rounding (about 1e-5 of the
output's scale, closer to float64 than XLA's own). XLA:CPU runs the transforms as
memory-bound passes, so the image is cut into blocks of 16 x 32..64 output pixels, each
gathered from the input, transformed, multiplied, transformed back and written into the
output's layout by one step of a loop, while its data is still in cache (no padded or
blocked copy of the whole input, no reordering of the output).

Measured on a 2-core Zen 3 (float32, median of alternated runs, README "Speed"): 64x128
pixels, 256 -> 256 channels 43-48 ms against XLA's 78-79 ms; 768 -> 256 120-135 against
186-198; 96x192, 256 -> 256 81-83 against 136-138; 512 -> 512 at 64x128 192-217
against 263-287; but 64 channels and fewer, or 16x32 pixels and fewer, are faster as
XLA's convolution: `plan` takes the blocked form only for the shapes where it was
measured ahead. The layers ask for it with `layers.Conv(winograd=True)`: the recurrent
unit's, which run once per iteration, and the fixed part's 3x3 stride-1 ones (DPT heads,
feature transfer, stem, context heads: ViT-L 256x512 initial stage 9.90 -> 8.63 s, XLA's
temporaries 170 -> 159 MB, since each kernel transform is made when its input exists).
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


def _block_input(x, i, j, bh: int, bw: int):
    """x `[B,H,W,C]` -> block (i, j)'s input `[B,bh+2,bw+2,C]` with the convolution's
    zero border (and zeros past the image): rows and columns gathered by index, so
    that neither a padded copy of the whole input nor a stack of every block is made
    and the gather fuses into the block's input transform."""
    _, h, w, _ = x.shape
    rows = i * bh - 1 + jnp.arange(bh + 2)
    cols = j * bw - 1 + jnp.arange(bw + 2)
    part = jnp.take(jnp.take(x, jnp.clip(rows, 0, h - 1), axis=1), jnp.clip(cols, 0, w - 1), axis=2)
    inside = ((rows >= 0) & (rows < h))[:, None] & ((cols >= 0) & (cols < w))[None, :]
    return jnp.where(inside[None, :, :, None], part, jnp.zeros((), x.dtype))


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
    # a zero computed from this input (0 also for a non-finite one): the transformed
    # kernel and the output buffer depend on it, so XLA makes them when the input
    # exists. XLA:CPU drops the barrier before scheduling, and otherwise computes every
    # kernel transform of the program at its start (4-16 MB each, ViT-L's held together);
    # a constant output buffer would likewise be shared and copied early
    x00 = x[0, 0, 0, 0]
    zero = jnp.where(jnp.isfinite(x00), x00, jnp.zeros((), x.dtype)) * 0
    u = kernel_transform(kernel.astype(x.dtype) + zero)
    out = jnp.broadcast_to(zero, (b, nh * bh, nw * bw, kernel.shape[-1]))

    def step(k, out):
        # one block's data stays in cache through its transforms and products and is
        # written in place into the output's layout; every element of `out` is written
        i, j = k // nw, k % nw
        y = _block(_block_input(x, i, j, bh, bw), u, bh, bw)
        return lax.dynamic_update_slice(out, y, (0, i * bh, j * bw, 0))

    return lax.fori_loop(0, nh * nw, step, out)[:, :h, :w]
