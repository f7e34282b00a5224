"""DINOv2 ViT encoder (the frozen backbone of Depth Anything V2)."""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import init as initializers
from . import ops
from .config import ViTConfig, attention_chunk
from .layers import Conv, LayerNorm, Linear


def interpolate_pos_embed(pos_embed, grid: int, gh: int, gw: int):
    """Resize the `[1, 1+grid*grid, C]` positional embedding to a gh x gw patch grid.

    DINOv2 interpolates bicubically (A=-0.75) in float32 with scale factors
    (n + 0.1) / grid, sampling at that scale rather than at out/in; the square
    training grid is returned as is. -> `[1, 1+gh*gw, C]`.
    """
    if gh == grid and gw == grid:
        return pos_embed
    cls, patch = pos_embed[:, :1], ops.at_least_f32(pos_embed[:, 1:])
    c = patch.shape[-1]
    patch = patch.reshape(grid, grid, c)
    mh = jnp.asarray(ops.bicubic_matrix(gh, grid, (gh + 0.1) / grid))
    mw = jnp.asarray(ops.bicubic_matrix(gw, grid, (gw + 0.1) / grid))
    patch = jnp.einsum("oh,hwc->owc", mh, patch, precision=ops.HIGHEST)
    patch = jnp.einsum("pw,owc->opc", mw, patch, precision=ops.HIGHEST)
    patch = patch.reshape(1, gh * gw, c).astype(pos_embed.dtype)
    return jnp.concatenate([cls, patch], axis=1)


class Attention(nn.Module):
    num_heads: int

    @nn.compact
    def __call__(self, x):
        b, n, c = x.shape
        h = self.num_heads
        hd = c // h
        g = attention_chunk(b * h)
        # [3, B*heads/g, g, N, hd]: the core runs a few heads at a time (a sequential map),
        # so the [g, N, N] logits and weights stay in cache instead of B*heads*N*N in memory
        qkv = Linear(3 * c, name="qkv")(x).reshape(b, n, 3, h, hd).transpose(2, 0, 3, 1, 4)
        qkv = qkv.reshape(3, b * h // g, g, n, hd)
        q, k, v = qkv[0] * (hd ** -0.5), qkv[1], qkv[2]  # DINOv2 scales q before q @ k^T

        def core(qkv_chunk):
            q, k, v = qkv_chunk
            # bfloat16: the logits stay float32 into the softmax (no rounding in between)
            logits = jnp.einsum("gqd,gkd->gqk", q, k, preferred_element_type=ops.accumulation(q))
            attn = jax.nn.softmax(ops.at_least_f32(logits), axis=-1).astype(x.dtype)
            return ops.einsum("gqk,gkd->gqd", attn, v)

        out = jax.lax.map(core, (q, k, v)).reshape(b, h, n, hd).transpose(0, 2, 1, 3).reshape(b, n, c)
        return Linear(c, name="proj")(out)


class LayerScale(nn.Module):
    @nn.compact
    def __call__(self, x):
        gamma = initializers.param(self, "gamma", initializers.ones, (x.shape[-1],))
        return x * gamma.astype(x.dtype)


class Block(nn.Module):
    cfg: ViTConfig

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        eps = self.cfg.ln_eps
        y = Attention(self.cfg.num_heads, name="attn")(LayerNorm(eps, name="norm1")(x))
        x = x + LayerScale(name="ls1")(y)
        y = LayerNorm(eps, name="norm2")(x)
        y = MlpBlock(int(c * self.cfg.mlp_ratio), name="mlp")(y)
        return x + LayerScale(name="ls2")(y)


class MlpBlock(nn.Module):
    hidden: int

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        y = jax.nn.gelu(Linear(self.hidden, name="fc1")(x), approximate=False)
        return Linear(c, name="fc2")(y)


class DinoVisionTransformer(nn.Module):
    """x `[B,H,W,3]` (H, W multiples of 14, ImageNet-normalised) -> four token maps
    `[B,H/14,W/14,C]` (after the final LayerNorm) and their class tokens `[B,C]`."""

    cfg: ViTConfig

    @nn.compact
    def __call__(self, x):
        cfg = self.cfg
        c, p, g = cfg.embed_dim, cfg.patch_size, cfg.grid
        b, h, w, _ = x.shape
        if h % p or w % p:
            raise ValueError(f"ViT input {h}x{w} is not a multiple of the patch size {p}")
        gh, gw = h // p, w // p
        cls_token = initializers.param(self, "cls_token", initializers.normal(1e-6), (1, 1, c))
        pos_embed = initializers.param(self, "pos_embed", initializers.truncated_normal(0.02), (1, 1 + g * g, c))
        initializers.param(self, "mask_token", initializers.zeros, (1, c))  # unused, kept for checkpoints
        tok = PatchEmbed(c, p, name="patch_embed")(x).reshape(b, gh * gw, c)
        tok = jnp.concatenate([jnp.broadcast_to(cls_token.astype(tok.dtype), (b, 1, c)), tok], 1)
        tok = tok + interpolate_pos_embed(pos_embed, g, gh, gw).astype(tok.dtype)
        norm = LayerNorm(cfg.ln_eps, name="norm")
        maps, cls = [], []
        for i in range(cfg.depth):
            tok = Block(cfg, name=f"blocks_{i}")(tok)
            if i in cfg.layers:
                t = norm(tok)
                cls.append(t[:, 0])
                maps.append(t[:, 1:].reshape(b, gh, gw, c))
        return maps, cls


class PatchEmbed(nn.Module):
    dim: int
    patch: int

    @nn.compact
    def __call__(self, x):
        return Conv(self.dim, self.patch, stride=self.patch, name="proj")(x)
