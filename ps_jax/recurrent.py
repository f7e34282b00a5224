"""The recurrent-unit interface and the refinement loop.

A recurrent unit is a Linen module (its layers made in `setup()`) with four methods,
each applied with `unit.apply(variables, ..., method=name)`:

- `context(inputs) -> ctx`: whatever is loop-invariant, encoded once per pair;
- `initial_state(inputs) -> state`: the hidden state entering iteration 0;
- `step(state, ctx, disp, corr, aux=False) -> (state, delta[, aux])`: one iteration,
  delta `[B,h,w]` in 1/4-res px (`aux` adds the cues of that iteration by name);
- `mask(state) -> [B,h,w,144]`: the convex-upsampling mask (0.25-scaled logits).

`__call__(inputs, disp, corr)` touches every layer once, for `init`. `forward` knows
only this protocol: `build_recurrent_unit(cfg)` picks the implementation.
"""
from __future__ import annotations

from typing import Any, Optional

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

from .cost_volume import CostVolume
from .layers import Conv
from .prompts import PromptEncoder
from .upsample import convex_upsample


@flax.struct.dataclass
class UnitInputs:
    """What the encoder hands the recurrent unit (all left view, 1/4 .. 1/32 res).

    net_init: [`[B,h_i,w_i,F]`] initial hidden states; ctx_left: [`[B,h_i,w_i,F]`]
    stereo contexts; mono_ctx `[B,h,w,F/2]`; norm_depth `[B,h,w]`."""

    net_init: list
    ctx_left: list
    mono_ctx: jax.Array
    norm_depth: jax.Array


class DispHead(nn.Module):
    """net0 `[B,h,w,F]` -> disparity update `[B,h,w]` (at least float32)."""

    @nn.compact
    def __call__(self, x):
        from . import ops
        h = jax.nn.relu(Conv(x.shape[-1], 3, padding=1, winograd=True, name="conv1")(x))
        return ops.at_least_f32(Conv(1, 3, padding=1, name="conv2")(h)[..., 0])


class RecurrentUnit(nn.Module):
    """Base of the units: the cue encoders and the delta and mask heads every unit
    shares (`structure_encoder`, `motion_encoder`, `disp_head`, `mask_0`, `mask_2`)."""

    features: int
    mask_channels: int = 144

    def setup_shared(self, structure_prompt: bool):
        """The layers every unit has: the cue encoders (the structure one only with
        `structure_prompt`) and the delta and mask heads."""
        f = self.features
        if structure_prompt:
            self.structure_encoder = PromptEncoder(f // 2, f - 1, winograd=True)
        self.motion_encoder = PromptEncoder(f // 2, f - 1, winograd=True)
        self.disp_head = DispHead()
        self.mask_0 = Conv(f, 3, padding=1, winograd=True)
        self.mask_2 = Conv(self.mask_channels, 1)

    def mask(self, state):
        net0 = state[0]
        return 0.25 * self.mask_2(jax.nn.relu(self.mask_0(net0)))

    def __call__(self, inputs: UnitInputs, disp, corr):
        ctx = self.context(inputs)
        state, delta = self.step(self.initial_state(inputs), ctx, disp, corr)
        return self.mask(state), delta


def build_recurrent_unit(cfg) -> RecurrentUnit:
    """The unit `cfg.recurrent_unit` names (the same object serves init and forward)."""
    if cfg.recurrent_unit == "pru":
        from .pru import PRUUnit
        return PRUUnit(cfg.features, cfg.mask_channels, structure_prompt=cfg.structure_prompt,
                       motion_prompt=cfg.motion_prompt, prompt_block=cfg.prompt_block)
    if cfg.recurrent_unit == "convgru":
        from .convgru import ConvGRUUnit
        return ConvGRUUnit(cfg.features, cfg.mask_channels, structure_prompt=cfg.structure_prompt)
    raise ValueError(f"unknown recurrent_unit {cfg.recurrent_unit!r}")


def refine(unit: RecurrentUnit, params, inputs: UnitInputs, volume: CostVolume, disp0, iters,
           *, train: bool = False, stop_disp_grad: bool = True, remat: bool = False,
           unroll: bool = False, tol: Optional[float] = None) -> dict[str, Any]:
    """Run the unit from `disp0` `[B,h,w]`.

    tol None: `jax.lax.scan` over a static `iters`; returns disp_iters / delta_iters
    `[iters,B,h,w]` (+ disp_up_iters `[iters,B,H,W]` in training). tol a number: a
    `jax.lax.while_loop` that stops each image once its mean |delta| in full-res px
    (4 x the 1/4-res update) falls below tol, or at `iters` (which may be traced);
    an image that stopped keeps its disparity and state. Returns iters_used `[B]`.
    Both return the last state, disparity and mask.
    """
    variables = {"params": params}
    ctx = unit.apply(variables, inputs, method="context")
    state0 = unit.apply(variables, inputs, method="initial_state")

    def one(state, disp):
        if stop_disp_grad:
            disp = jax.lax.stop_gradient(disp)
        corr = volume.lookup(disp)
        state, delta = unit.apply(variables, state, ctx, disp, corr, method="step")
        return state, disp + delta, delta

    if tol is None:
        def body(carry, _):
            state, disp, delta = one(*carry)
            ys = {"disp": disp, "delta": delta}
            if train:
                ys["disp_up"] = convex_upsample(disp, unit.apply(variables, state, method="mask"))
            return (state, disp), ys

        if remat:
            body = jax.checkpoint(body)
        (state, disp), ys = jax.lax.scan(body, (state0, disp0), None, length=int(iters),
                                         unroll=bool(unroll))
        out = {"disp_iters": ys["disp"], "delta_iters": ys["delta"]}
        if train:
            out["disp_up_iters"] = ys["disp_up"]
    else:
        if train:
            raise ValueError("tol (adaptive iterations) is an inference option; train with a fixed iters")
        b = disp0.shape[0]

        def cond(c):
            k, _, _, done, _ = c
            return (k < iters) & ~jnp.all(done)

        def body(c):
            k, state, disp, done, used = c
            new_state, new_disp, delta = one(state, disp)
            keep = done[:, None, None]
            state = jax.tree_util.tree_map(
                lambda o, n: jnp.where(done.reshape((b,) + (1,) * (n.ndim - 1)), o, n), state, new_state)
            disp = jnp.where(keep, disp, new_disp)
            used = used + (~done).astype(jnp.int32)
            done = done | (jnp.mean(jnp.abs(4.0 * delta), axis=(1, 2)) < tol)
            return k + 1, state, disp, done, used

        init = (jnp.int32(0), state0, disp0, jnp.zeros((b,), bool), jnp.zeros((b,), jnp.int32))
        _, state, disp, _, used = jax.lax.while_loop(cond, body, init)
        out = {"iters_used": used}
    out.update(state=state, disp_last=disp, mask_last=unit.apply(variables, state, method="mask"))
    return out


def first_step_internals(unit: RecurrentUnit, params, inputs: UnitInputs, volume: CostVolume, disp0):
    """Iteration 0's lookup, cues and new hidden states (for inspection)."""
    variables = {"params": params}
    ctx = unit.apply(variables, inputs, method="context")
    state0 = unit.apply(variables, inputs, method="initial_state")
    corr = volume.lookup(disp0)
    state, delta, aux = unit.apply(variables, state0, ctx, disp0, corr, aux=True, method="step")
    return dict(aux, corr=corr, state=state, delta=delta)
