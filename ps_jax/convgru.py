"""The multi-level ConvGRU of RAFT-Stereo / IGEV-Stereo / MonSter as a recurrent unit:
the baseline the PRU replaces (`recurrent_unit="convgru"`).

Three levels (1/4, 1/8, 1/16); hidden states tanh(hnet); the left stereo context
injects the reset / update / candidate biases (cz, cr, cq), computed once per pair;
the same motion cue (and optionally the structure cue) enter the finest level.
"""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from . import ops
from .layers import Conv
from .prompts import motion_cue, structure_context, structure_cue
from .recurrent import RecurrentUnit, UnitInputs

LEVELS = 3


class ConvGRU(nn.Module):
    """h `[B,h,w,F]`, (cz, cr, cq) context biases, inputs x -> new h:
    z = sig(convz([h,x]) + cz), r = sig(convr([h,x]) + cr),
    q = tanh(convq([r h, x]) + cq), h = (1 - z) h + z q."""

    @nn.compact
    def __call__(self, h, czrq, *x):
        f = h.shape[-1]
        cz, cr, cq = czrq
        hx = jnp.concatenate([h, *x], -1)
        z = jax.nn.sigmoid(Conv(f, 3, padding=1, winograd=True, name="convz")(hx) + cz)
        r = jax.nn.sigmoid(Conv(f, 3, padding=1, winograd=True, name="convr")(hx) + cr)
        q = jnp.tanh(Conv(f, 3, padding=1, winograd=True, name="convq")(jnp.concatenate([r * h, *x], -1)) + cq)
        return (1 - z) * h + z * q


class ConvGRUUnit(RecurrentUnit):
    """State: [h_0, h_1, h_2] `[B,h_i,w_i,F]` (1/4, 1/8, 1/16)."""

    structure_prompt: bool = False

    def setup(self):
        f = self.features
        self.setup_shared(self.structure_prompt)
        self.context_zqr = [Conv(3 * f, 3, padding=1) for _ in range(LEVELS)]
        self.gru = [ConvGRU() for _ in range(LEVELS)]

    def context(self, inputs: UnitInputs):
        czrq = [tuple(jnp.split(conv(jax.nn.relu(c)), 3, axis=-1))
                for conv, c in zip(self.context_zqr, inputs.ctx_left[:LEVELS])]
        s = structure_context(self.structure_encoder, inputs.mono_ctx) if self.structure_prompt else None
        return {"czrq": czrq, "structure": s, "norm_depth": inputs.norm_depth}

    def initial_state(self, inputs: UnitInputs):
        return [jnp.tanh(n) for n in inputs.net_init[:LEVELS]]

    def step(self, state, ctx, disp, corr, aux: bool = False):
        h = list(state)
        dt = h[0].dtype
        extra = {}
        x0 = [motion_cue(self.motion_encoder, corr, disp, dt)]
        if self.structure_prompt:
            s, extra["norm_disp"] = structure_cue(self.structure_encoder, ctx["structure"],
                                                  ctx["norm_depth"], disp)
            x0.append(s)
        up = lambda x, ref: ops.resize_bilinear_ac(x, *ref.shape[1:3])
        cz = ctx["czrq"]
        h[2] = self.gru[2](h[2], cz[2], ops.avg_pool_3s2p1(h[1]))
        h[1] = self.gru[1](h[1], cz[1], ops.avg_pool_3s2p1(h[0]), up(h[2], h[1]))
        h[0] = self.gru[0](h[0], cz[0], *x0, up(h[1], h[0]))
        delta = self.disp_head(h[0])
        if aux:
            return h, delta, dict(extra, motion=x0[0], structure=x0[1] if self.structure_prompt else None)
        return h, delta
