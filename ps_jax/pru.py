"""Prompt Recurrent Unit: the DPT refinement blocks run as a recurrent update,
prompted by a structure cue and a motion cue, one gate per level."""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import ops
from .layers import BasicConv, Conv, ResidualConvUnit


class PromptEncoder(nn.Module):
    """Structure / motion encoder: (c_in `[B,h,w,Cc]`, d_in `[B,h,w]`) -> `[B,h,w,F-1]`."""

    hidden: int
    out: int
    precomputed: bool = False  # c_in is relu(convc2(relu(convc1(.)))) already

    @nn.compact
    def __call__(self, c_in, d_in=None, context_only=False):
        relu = jax.nn.relu
        convc1 = Conv(self.hidden, 1, name="convc1")
        convc2 = Conv(self.hidden, 3, padding=1, name="convc2")
        # With `precomputed`, c_in already is the (loop-invariant) context branch.
        c = c_in if self.precomputed else relu(convc2(relu(convc1(c_in))))
        if context_only:
            return c
        d = d_in[..., None].astype(c.dtype)
        e = relu(Conv(self.hidden, 3, padding=1, name="convd2")(relu(Conv(self.hidden, 7, padding=3, name="convd1")(d))))
        return relu(Conv(self.out, 3, padding=1, name="conv")(jnp.concatenate([c, e], -1)))


class PRU(nn.Module):
    """One level: out = x0 (+ RCU1(x1)); RCU2; level 0 adds the prompted residuals of
    the structure and motion cues; out_conv 1x1."""

    prompted: bool = False

    @nn.compact
    def __call__(self, x0, x1=None, structure=None, motion=None):
        f = x0.shape[-1]
        rcu1 = ResidualConvUnit(name="resConfUnit1")
        out = x0
        if x1 is not None:
            out = out + rcu1(x1)
        elif self.is_initializing():
            rcu1(x0)  # the coarsest level never gets x1; the tensors stay in checkpoints
        out = ResidualConvUnit(name="resConfUnit2")(out)
        if self.prompted:
            for cue, name in ((structure, "resConfUnitStructure"), (motion, "resConfUnitMotion")):
                r = BasicConv(f, 3, 1, 1, name=f"{name}_0")(cue)
                out = out + Conv(f, 1, name=f"{name}_1")(r)
        return Conv(f, 1, name="out_conv")(out)


class UpdateBlock(nn.Module):
    """The original's MultiPromptUpdateBlock.

    mode="step": (net [4 x `[B,h_i,w_i,F]`], ctx_mono `[B,h,w,F/2]`, norm_depth,
    disp, corr) -> (new net, delta `[B,h,w]`). mode="context": ctx_mono -> the
    structure encoder's context branch, which "step_ctx" then takes in place of
    ctx_mono. mode="mask": net -> the 0.25-scaled convex-upsampling mask
    `[B,h,w,144]` from net[0].
    """

    features: int
    mask_channels: int = 144

    @nn.compact
    def __call__(self, net, ctx_mono=None, norm_depth=None, disp=None, corr=None, mode="step"):
        f = self.features
        if mode == "context":
            # The structure cue's context branch sees only ctx_mono: compute it once.
            return PromptEncoder(f // 2, f - 1, name="structure_encoder")(ctx_mono, context_only=True)
        if mode in ("mask", "init"):
            m = Conv(f, 3, padding=1, name="mask_0")(net[0])
            mask = 0.25 * Conv(self.mask_channels, 1, name="mask_2")(jax.nn.relu(m))
            if mode == "mask":
                return mask
        norm_disp, _, _ = ops.normalize_disparity(disp)
        diff = jnp.abs(norm_depth - norm_disp)
        enc = PromptEncoder(f // 2, f - 1, precomputed=mode == "step_ctx", name="structure_encoder")(ctx_mono, diff)
        structure = jnp.concatenate([enc, diff[..., None].astype(enc.dtype)], -1)
        enc = PromptEncoder(f // 2, f - 1, name="motion_encoder")(corr.astype(enc.dtype), disp)
        motion = jnp.concatenate([enc, disp[..., None].astype(enc.dtype)], -1)

        def gate(i, x):
            z = BasicConv(f, 3, 1, 1, name=f"update_{i}_0")(x)
            return jax.nn.sigmoid(Conv(f, 1, name=f"update_{i}_1")(z))

        old = list(net)
        new = list(net)
        for i in (3, 2, 1, 0):
            if i == 0:
                z = gate(0, jnp.concatenate([old[0], structure, motion], -1))
            else:
                z = gate(i, jnp.concatenate([old[i], ops.avg_pool_3s2p1(old[i - 1])], -1))
            x1 = None
            if i < 3:  # the candidate sees the coarser level AFTER its update
                x1 = ops.resize_bilinear_ac(new[i + 1], *old[i].shape[1:3])
            pru = PRU(prompted=(i == 0), name=f"stereo_pru_{i}")
            cand = pru(old[i], x1, structure, motion) if i == 0 else pru(old[i], x1)
            new[i] = (1 - z) * old[i] + z * cand
        delta = DispHead(name="disp_head")(new[0])
        return new, delta


class DispHead(nn.Module):
    """net0 `[B,h,w,F]` -> disparity update `[B,h,w]` (float32)."""

    @nn.compact
    def __call__(self, x):
        h = jax.nn.relu(Conv(x.shape[-1], 3, padding=1, name="conv1")(x))
        return Conv(1, 3, padding=1, name="conv2")(h)[..., 0].astype(jnp.float32)
