"""The training state and the jit-compiled step (loss, clip, AdamW).

Parameters are split three ways by path:

* frozen: the ``freeze`` prefixes (the original freezes ``fnet/pretrained`` and
  ``fnet/mono_head``); no gradient, no optimizer state;
* gradless: trainable tensors that structurally never receive a gradient (unused
  heads, ``conf_*`` behind the detached disparity, anything behind the forward's
  stop-gradients; declared below). torch's AdamW skips tensors whose ``.grad`` is
  None, weight decay included, so they are held constant here as well;
* trainable: the rest, the only leaves that go through ``value_and_grad`` and optax.

The optimizer is torch's ``clip_grad_norm_(1.0)`` followed by ``AdamW`` (decoupled
weight decay ``p -= lr*wd*p`` plus ``p -= lr*mhat/(sqrt(vhat)+eps)``), which is what
``optax.adamw`` computes, with torch's learning rate schedule.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import traverse_util

from ps_jax.config import resolve_unroll
from ps_jax.init import path_name
from ps_jax.loss import relative_depth_loss, sequence_loss
from ps_jax.model import forward
from train.schedule import one_cycle

__all__ = ["StepConfig", "TrainState", "partition", "merge", "gradless_paths", "make_optimizer",
           "init_state", "make_step", "loss_fn", "all_finite", "nonfinite_leaves"]

ORIGINAL_FREEZE = ("fnet/pretrained", "fnet/mono_head")



@dataclasses.dataclass(frozen=True)
class StepConfig:
    """Everything the step needs besides the model config (hashable: a jit static)."""

    lr: float = 2e-4
    total_steps: int = 200_000
    pct_start: float = 0.01
    constant_lr: bool = False  # True: lr fixed (the golden fixture's one step)
    weight_decay: float = 0.01
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    clip: float = 1.0
    iters: int = 16  # refinement iterations in the training forward
    stop_disp_grad: bool = True  # the original's detach of the disparity each iteration
    max_disp: int | None = None  # loss mask bound; None = the model's max_disp
    freeze: tuple = ORIGINAL_FREEZE
    mono_loss: float = 0.0  # weight of relative_depth_loss on the mono head (0: the original's loss)
    edge_loss: float = 0.0  # extra weight of the pixels near a disparity jump in the sequence loss (0: the original's)
    edge_radius: int = 8  # how near, px
    unroll: bool | None = None  # unroll the refinement scan; None = on CPU only (config.resolve_unroll)


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class TrainState:
    """step int32 [], params (trainable leaves only), opt_state, rng (uint32 key data [2])."""

    step: Any
    params: Any
    opt_state: Any
    rng: Any


def _key(path) -> str:
    return "/".join(path)


def _matches(path: str, prefixes: Sequence[str]) -> bool:
    return any(path == p or path.startswith(p if p.endswith(("/", "_")) else p + "/") for p in prefixes)


def partition(params, names):
    """Split a nested param dict -> (leaves whose path is in ``names``, the rest)."""
    flat = traverse_util.flatten_dict(params)
    names = set(names)
    inside = traverse_util.unflatten_dict({p: v for p, v in flat.items() if _key(p) in names})
    rest = traverse_util.unflatten_dict({p: v for p, v in flat.items() if _key(p) not in names})
    return inside, rest


def merge(*trees):
    """Union of disjoint nested dicts."""
    flat = {}
    for t in trees:
        flat.update(traverse_util.flatten_dict(t))
    return traverse_util.unflatten_dict(flat)


def loss_fn(params, cfg, batch, iters, stop_disp_grad=True, max_disp=None, mono_loss=0.0, edge_loss=0.0,
            edge_radius=8):
    """Full params + batch {left, right [B,H,W,3] 0..255; disp, valid [B,H,W]} ->
    (loss [], metrics dict of [] and terms [iters+1]). edge_loss > 0 weights the pixels
    within edge_radius px of a disparity jump 1 + edge_loss (`sequence_loss`). mono_loss > 0 adds that
    weight times `relative_depth_loss` of the mono head's depth (metric "mono") and
    reports the share of its pixels above 0 ("mono_live")."""
    out = forward(params, cfg, batch["left"], batch["right"], iters, train=True, stop_disp_grad=stop_disp_grad)
    f32 = lambda x: x.astype(jnp.float32)  # bf16 compute: the loss is taken in float32
    md = cfg.max_disp if max_disp is None else max_disp
    loss, metrics = sequence_loss(f32(out["init_disp_up"]), f32(out["disp_up_iters"]), batch["disp"],
                                  batch["valid"], md, edge_loss, edge_radius)
    if mono_loss:
        mono = relative_depth_loss(f32(out["mono_depth"]), batch["disp"], batch["valid"], md)
        live = jnp.mean((out["mono_depth"] > 0).astype(jnp.float32))  # 0: a dead final ReLU, no gradient
        loss, metrics = loss + mono_loss * mono, dict(metrics, mono=mono, mono_live=live)
    return loss, metrics


# Leaves that never receive a gradient, declared from the model definition (and
# checked against the original's `.grad is None` list in tests/test_train_step.py):
# behind the forward's stop_gradient (the original runs them under no_grad) ...
NO_GRAD = ("fnet/pretrained", "fnet/mono_head")
# ... never used by the training forward (refinenet4 and the coarsest PRU get a single
# input, the stereo head returns its paths) ...
UNUSED = ("fnet/stereo_head/scratch/output_conv1", "fnet/stereo_head/scratch/output_conv2_0",
          "fnet/stereo_head/scratch/output_conv2_2", "fnet/stereo_head/scratch/refinenet4/resConfUnit1",
          "update_block/stereo_pru_3/resConfUnit1")
# ... and reached only through the disparity the original detaches at every iteration.
DETACHED = ("conf_0", "conf_1")
# With the backbone attached (cfg.detach_backbone False) NO_GRAD gives way to the few
# backbone leaves the forward never reads (no masking; the mono head's refinenet4 gets
# a single input).
BACKBONE_UNUSED = ("fnet/pretrained/mask_token", "fnet/mono_head/scratch/refinenet4/resConfUnit1")


def gradless_paths(cfg, stop_disp_grad=True, freeze=()):
    """Paths ('a/b/kernel') of non-frozen leaves of ``cfg``'s model that never receive
    a gradient: NO_GRAD (BACKBONE_UNUSED when the backbone is attached), UNUSED, and
    DETACHED when ``stop_disp_grad``."""
    backbone = NO_GRAD if getattr(cfg, "detach_backbone", True) else BACKBONE_UNUSED
    prefixes = backbone + UNUSED + (DETACHED if stop_disp_grad else ())
    paths = map(_key, traverse_util.flatten_dict(_abstract_params(cfg)))
    return frozenset(p for p in paths if _matches(p, prefixes) and not _matches(p, freeze))


def _abstract_params(cfg):
    from ps_jax.convert import reference_shapes
    return reference_shapes(cfg)


def trainable_paths(params, cfg, sc: StepConfig):
    """Paths of the leaves optimised under ``sc`` (not frozen, not gradless)."""
    dead = gradless_paths(cfg, sc.stop_disp_grad, sc.freeze)
    return frozenset(p for p in map(_key, traverse_util.flatten_dict(params))
                     if not _matches(p, sc.freeze) and p not in dead)


def _torch_clip(max_norm):
    """torch's clip_grad_norm_: g * min(1, max_norm / (norm + 1e-6))."""

    def update(updates, state, params=None):
        norm = optax.tree.norm(updates)
        scale = jnp.minimum(1.0, max_norm / (norm + 1e-6))
        return jax.tree_util.tree_map(lambda g: g * scale, updates), state

    return optax.GradientTransformation(lambda p: optax.EmptyState(), update)


def schedule(sc: StepConfig):
    if sc.constant_lr:
        return lambda step: jnp.float32(sc.lr)
    return one_cycle(sc.lr, sc.total_steps, sc.pct_start)


def make_optimizer(sc: StepConfig):
    """clip (torch semantics) then AdamW with the one-cycle schedule."""
    return optax.chain(
        _torch_clip(sc.clip),
        optax.adamw(schedule(sc), b1=sc.b1, b2=sc.b2, eps=sc.eps, weight_decay=sc.weight_decay),
    )


def init_state(params, cfg, sc: StepConfig, seed=0):
    """Full params -> (TrainState over the trainable leaves, constant leaves dict)."""
    train, const = partition(params, trainable_paths(params, cfg, sc))
    # clip + AdamW start from zeros (moments, count): made on the host, not by optax's
    # eager init, which compiles one small zeros program per leaf shape (checked in tests)
    opt_state = jax.tree_util.tree_map(lambda s: jax.device_put(np.zeros(s.shape, s.dtype)),
                                       jax.eval_shape(make_optimizer(sc).init, train))
    rng = jax.random.key_data(jax.random.PRNGKey(seed))
    return TrainState(jax.device_put(np.zeros((), np.int32)), train, opt_state, rng), const


def _leaf_finite(x):
    """[] bool: every element of ``x`` is finite (True for integer and bool leaves)."""
    return jnp.all(jnp.isfinite(x)) if jnp.issubdtype(jnp.result_type(x), jnp.inexact) else jnp.bool_(True)


def all_finite(tree):
    """True [] (a traced bool) when every element of every leaf of ``tree`` is finite."""
    leaves = [_leaf_finite(x) for x in jax.tree_util.tree_leaves(tree)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)


@jax.jit
def _finite_flags(leaves):
    """One program over every leaf (not one per leaf shape): [] bool per leaf."""
    return [_leaf_finite(x) for x in leaves]


def nonfinite_leaves(tree):
    """Paths ('a/b/kernel') of the float leaves of ``tree`` holding a NaN or inf (host check)."""
    pairs = jax.tree_util.tree_flatten_with_path(tree)[0]
    if not pairs:
        return []
    flags = jax.device_get(_finite_flags([x for _, x in pairs]))
    return [path_name(kp) for (kp, _), ok in zip(pairs, flags) if not bool(ok)]


def make_step(cfg, sc: StepConfig):
    """-> ``step(state, const, batch) -> (state, metrics)`` (not jitted; see parallel).

    Non-finite guard: when the loss, the gradient norm or any updated parameter is
    NaN/inf, the step keeps the old params and optimizer state (a select inside the
    program, no host round trip) and reports ``metrics['finite'] = 0``; the step
    counter and the RNG still advance, so the data position and the schedule do too.
    """
    opt = make_optimizer(sc)
    sched = schedule(sc)
    cfg = cfg.replace(unroll=cfg.unroll or resolve_unroll(sc.unroll))

    def step(state: TrainState, const, batch):
        def objective(train):
            return loss_fn(merge(train, const), cfg, batch, sc.iters, sc.stop_disp_grad, sc.max_disp, sc.mono_loss,
                           sc.edge_loss, sc.edge_radius)

        (loss, aux), grads = jax.value_and_grad(objective, has_aux=True)(state.params)
        updates, opt_state = opt.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        grad_norm = optax.tree.norm(grads)
        finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm) & all_finite(params)
        keep = lambda new, old: jnp.where(finite, new, old)
        params = jax.tree_util.tree_map(keep, params, state.params)
        opt_state = jax.tree_util.tree_map(keep, opt_state, state.opt_state)
        metrics = {"loss": loss, "lr": sched(state.step), "grad_norm": grad_norm, "finite": finite,
                   "epe": aux["epe"], "1px": aux["1px"], "3px": aux["3px"], "5px": aux["5px"],
                   "terms": aux["terms"], **{k: aux[k] for k in ("mono", "mono_live") if k in aux}}
        rng = jax.random.key_data(jax.random.split(jax.random.wrap_key_data(state.rng))[0])
        return TrainState(state.step + 1, params, opt_state, rng), metrics

    return step
