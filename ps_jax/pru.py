"""Prompt Recurrent Unit: the DPT refinement blocks run as a recurrent update,
prompted by a structure cue and a motion cue, one gate per level (the original's
MultiPromptUpdateBlock, torch prefix `update_block.*`)."""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import ops
from .layers import BasicConv, Conv, ResidualConvUnit, norm_act
from .prompts import motion_cue, structure_context, structure_cue
from .recurrent import RecurrentUnit, UnitInputs


# level 0's gate reads cat(net0, *these cues present), in this order
GATE_CUES = ("Structure", "Motion")


class PRU(nn.Module):
    """One level: out = x0 (+ RCU1(x1)); RCU2; level 0 adds the prompt residuals;
    out_conv 1x1. `prompt_block`: "separate" (one BasicConv3x3 -> conv1x1 branch per
    cue, as released), "merged" (one branch over the concatenated cues) or
    "zero_init" (separate, the 1x1 starting at zero so the block starts as DAv2's)."""

    prompts: tuple = ()  # names of the cues this level takes: "Structure", "Motion"
    prompt_block: str = "separate"

    @nn.compact
    def __call__(self, x0, x1=None, cues=None, cue_convs=None):
        """x0 `[B,h,w,F]`, x1 the coarser level resized to x0's size, cues {name:
        `[B,h,w,F]`}; cue_convs {name: `[B,h,w,F]`}: a separate prompt's 3x3 convolution
        already applied to its cue (`PRUUnit._level0_convs`)."""
        f = x0.shape[-1]
        rcu1 = ResidualConvUnit(winograd=True, name="resConfUnit1")
        out = x0
        if x1 is not None:
            out = out + rcu1(x1)
        elif self.is_initializing():
            rcu1(x0)  # the coarsest level never gets x1; the tensors stay in checkpoints
        out = ResidualConvUnit(winograd=True, name="resConfUnit2")(out)
        if self.prompts and self.prompt_block == "merged":
            r = BasicConv(f, 3, 1, 1, winograd=True, name="resConfUnitPrompt_0")(
                jnp.concatenate([cues[p] for p in self.prompts], -1))
            out = out + Conv(f, 1, name="resConfUnitPrompt_1")(r)
        else:
            for p in self.prompts:
                block = BasicConv(f, 3, 1, 1, winograd=True, name=f"resConfUnit{p}_0")
                r = norm_act(cue_convs[p]) if cue_convs and p in cue_convs else block(cues[p])
                out = out + Conv(f, 1, zero_init=self.prompt_block == "zero_init",
                                 name=f"resConfUnit{p}_1")(r)
        return Conv(f, 1, name="out_conv")(out)


class PRUUnit(RecurrentUnit):
    """Four levels (1/4 .. 1/32), updated coarse to fine: each gate sees the finer
    neighbour before its update, each candidate the coarser one after its update.
    State: [net_0 .. net_3] `[B,h_i,w_i,F]`."""

    structure_prompt: bool = True
    motion_prompt: bool = True
    prompt_block: str = "separate"

    def setup(self):
        f = self.features
        self.setup_shared(self.structure_prompt)
        self.update = [[BasicConv(f, 3, 1, 1, winograd=True), Conv(f, 1)] for _ in range(4)]
        prompts = (("Structure",) if self.structure_prompt else ()) + (("Motion",) if self.motion_prompt else ())
        self.stereo_pru = [PRU(prompts if i == 0 else (), self.prompt_block) for i in range(4)]

    def context(self, inputs: UnitInputs):
        # The structure cue's context branch and its half of the fusing convolution see
        # only the mono feature: once per pair.
        c = structure_context(self.structure_encoder, inputs.mono_ctx) if self.structure_prompt else None
        return {"structure": c, "norm_depth": inputs.norm_depth}

    def initial_state(self, inputs: UnitInputs):
        return list(inputs.net_init)

    def _gate(self, i, x):
        conv, proj = self.update[i]
        return jax.nn.sigmoid(proj(conv(x)))

    def _level0_convs(self, x0, cues):
        """Level 0's gate over cat(x0, cues) and its separate prompts' 3x3 convolutions,
        with each cue read once: a convolution is a sum over its input channels, so the
        gate's is split by input, and a cue's part shares one wider product with that
        cue's prompt convolution. -> (gate `[B,h,w,F]`, {cue: prompt conv `[B,h,w,F]`})."""
        f = x0.shape[-1]
        conv, proj = self.update[0]
        gate_k = conv.variables["params"]["conv"]["kernel"]
        pru = self.stereo_pru[0].variables["params"]
        pre = ops.conv2d(x0, gate_k[:, :, :f], 1, 1, winograd=True)
        convs, start = {}, f
        for name in (k for k in GATE_CUES if k in cues):
            c = cues[name].shape[-1]
            k = gate_k[:, :, start:start + c]
            start += c
            if name not in self.stereo_pru[0].prompts:
                pre = pre + ops.conv2d(cues[name], k, 1, 1, winograd=True)
                continue
            k = jnp.concatenate([k, pru[f"resConfUnit{name}_0"]["conv"]["kernel"].astype(k.dtype)], -1)
            y = ops.conv2d(cues[name], k, 1, 1, winograd=True)
            pre, convs[name] = pre + y[..., :f], y[..., f:]
        return jax.nn.sigmoid(proj(norm_act(pre))), convs

    def step(self, state, ctx, disp, corr, aux: bool = False):
        old = list(state)
        dt = old[0].dtype
        cues, extra = {}, {}
        if self.structure_prompt:
            cues["Structure"], extra["norm_disp"] = structure_cue(
                self.structure_encoder, ctx["structure"], ctx["norm_depth"], disp)
        cues["Motion"] = motion_cue(self.motion_encoder, corr, disp, dt)
        new = list(old)
        # at init the layers are called as they are named (the fused form reads their kernels)
        fused = not self.is_initializing() and self.prompt_block != "merged"
        for i in (3, 2, 1, 0):
            cue_convs = None
            if i == 0 and fused:
                z, cue_convs = self._level0_convs(old[0], cues)
            elif i == 0:
                z = self._gate(0, jnp.concatenate([old[0]] + [cues[k] for k in GATE_CUES if k in cues], -1))
            else:
                z = self._gate(i, jnp.concatenate([old[i], ops.avg_pool_3s2p1(old[i - 1])], -1))
            x1 = ops.resize_bilinear_ac(new[i + 1], *old[i].shape[1:3]) if i < 3 else None
            cand = self.stereo_pru[i](old[i], x1, cues if i == 0 else None, cue_convs)
            new[i] = (1 - z) * old[i] + z * cand
        delta = self.disp_head(new[0])
        if aux:
            return new, delta, dict(extra, structure=cues.get("Structure"), motion=cues["Motion"])
        return new, delta
