"""The training state and the jit-compiled step (loss, clip, AdamW).

Parameters are split three ways by path:

* frozen: the ``freeze`` prefixes (the original freezes ``fnet/pretrained`` and
  ``fnet/mono_head``); no gradient, no optimizer state;
* gradless: trainable tensors that structurally never receive a gradient (unused
  heads, ``conf_*`` behind the detached disparity, anything behind the forward's
  stop-gradients). torch's AdamW skips tensors whose ``.grad`` is None, weight decay
  included, so they are held constant here as well;
* trainable: the rest, the only leaves that go through ``value_and_grad`` and optax.

The optimizer is torch's ``clip_grad_norm_(1.0)`` followed by ``AdamW`` (decoupled
weight decay ``p -= lr*wd*p`` plus ``p -= lr*mhat/(sqrt(vhat)+eps)``), which is what
``optax.adamw`` computes, with torch's learning rate schedule.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import optax

from ps_jax import checkpoint as ck
from ps_jax.loss import sequence_loss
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
    unroll: bool | None = None  # unroll the refinement scan; None = on CPU only (PromptStereoConfig.unroll)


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
    flat = ck.flatten(params)
    names = set(names)
    inside = ck.unflatten({p: v for p, v in flat.items() if _key(p) in names})
    rest = ck.unflatten({p: v for p, v in flat.items() if _key(p) not in names})
    return inside, rest


def merge(*trees):
    """Union of disjoint nested dicts."""
    flat = {}
    for t in trees:
        flat.update(ck.flatten(t))
    return ck.unflatten(flat)


def loss_fn(params, cfg, batch, iters, stop_disp_grad=True, max_disp=None, unroll=False):
    """Full params + batch {left, right [B,H,W,3] 0..255; disp, valid [B,H,W]} ->
    (loss [], metrics dict of [] and terms [iters+1])."""
    if unroll:
        cfg = cfg.replace(unroll=True)
    out = forward(params, cfg, batch["left"], batch["right"], iters, train=True, stop_disp_grad=stop_disp_grad)
    f32 = lambda x: x.astype(jnp.float32)  # bf16 compute: the loss is taken in float32
    md = cfg.max_disp if max_disp is None else max_disp
    return sequence_loss(f32(out["init_disp_up"]), f32(out["disp_up_iters"]), batch["disp"], batch["valid"], md)


def _jaxpr_of(p):
    return p.jaxpr if hasattr(p, "jaxpr") and hasattr(p, "consts") else p


def _taint(jaxpr, tainted_in):
    """Which outputs of ``jaxpr`` depend on the inputs flagged in ``tainted_in``."""
    t = {v: f for v, f in zip(jaxpr.invars, tainted_in)}
    dep = lambda v: bool(t.get(v, False)) if not hasattr(v, "val") else False
    for eqn in jaxpr.eqns:
        ins = [dep(v) for v in eqn.invars]
        name, prm = eqn.primitive.name, eqn.params
        if name == "scan":
            nc, nk = prm["num_consts"], prm["num_carry"]
            body = _jaxpr_of(prm["jaxpr"])
            carry = ins[nc:nc + nk]
            while True:  # fixpoint: a carry becomes dependent after some iterations
                out = _taint(body, ins[:nc] + carry + ins[nc + nk:])
                new = [a or b for a, b in zip(carry, out[:nk])]
                if new == carry:
                    break
                carry = new
            outs = carry + out[nk:]
        elif name == "cond":
            branches = [_taint(_jaxpr_of(b), ins[1:]) for b in prm["branches"]]
            outs = [ins[0] or any(col) for col in zip(*branches)]
        else:
            subs = [_jaxpr_of(prm[k]) for k in ("jaxpr", "call_jaxpr", "fun_jaxpr") if k in prm]
            if name != "while" and len(subs) == 1 and len(subs[0].invars) == len(ins):
                outs = _taint(subs[0], ins)  # pjit, remat, custom_jvp/vjp: same inputs
            else:  # anything else: conservatively depends on all of its inputs
                outs = [any(ins)] * len(eqn.outvars)
        for v, f in zip(eqn.outvars, outs):
            t[v] = f
    return [dep(v) for v in jaxpr.outvars]


@functools.lru_cache(maxsize=None)
def _gradless_cached(cfg, stop_disp_grad):
    params = _abstract_params(cfg)
    img = jax.ShapeDtypeStruct((1, 64, 128, 3), jnp.float32)
    mp = jax.ShapeDtypeStruct((1, 64, 128), jnp.float32)
    batch = {"left": img, "right": img, "disp": mp, "valid": mp}
    # two iterations: enough for every cross-iteration path of the scan
    grad = jax.grad(lambda p, b: loss_fn(p, cfg, b, 2, stop_disp_grad)[0])
    jaxpr = jax.make_jaxpr(grad)(params, batch).jaxpr
    deps = _taint(jaxpr, [True] * len(jaxpr.invars))
    paths = [_key(tuple(getattr(k, "key", k) for k in kp)) for kp, _ in
             jax.tree_util.tree_flatten_with_path(params)[0]]
    # a gradient that depends on no input (params or data) is a structural zero
    return frozenset(p for p, d in zip(paths, deps) if not d)


def _abstract_params(cfg):
    from ps_jax.convert import reference_shapes
    return reference_shapes(cfg)


def gradless_paths(cfg, stop_disp_grad=True, freeze=()):
    """Paths ('a/b/kernel') of non-frozen leaves that never receive a gradient.

    Found by tracing the gradient (no compute) and keeping the outputs that depend on
    no input (params or data); a few seconds, cached per (cfg, stop_disp_grad).
    """
    cfg = cfg.replace(dtype="float32", remat=False)
    dead = _gradless_cached(cfg, bool(stop_disp_grad))
    return frozenset(p for p in dead if not _matches(p, freeze))


def trainable_paths(params, cfg, sc: StepConfig):
    """Paths of the leaves optimised under ``sc`` (not frozen, not gradless)."""
    dead = gradless_paths(cfg, sc.stop_disp_grad, sc.freeze)
    return frozenset(p for p in map(_key, ck.flatten(params)) if not _matches(p, sc.freeze) and p not in dead)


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
    opt_state = make_optimizer(sc).init(train)
    rng = jax.random.key_data(jax.random.PRNGKey(seed))
    return TrainState(jnp.zeros((), jnp.int32), train, opt_state, rng), const


def all_finite(tree):
    """True [] (a traced bool) when every element of every leaf of ``tree`` is finite."""
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(jnp.result_type(x), jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)


def nonfinite_leaves(tree):
    """Paths ('a/b/kernel') of the float leaves of ``tree`` holding a NaN or inf (host check)."""
    out = []
    for kp, x in jax.tree_util.tree_flatten_with_path(tree)[0]:
        if jnp.issubdtype(jnp.result_type(x), jnp.inexact) and not bool(jnp.all(jnp.isfinite(x))):
            out.append("/".join(str(getattr(k, "key", getattr(k, "idx", getattr(k, "name", k)))) for k in kp))
    return out


def make_step(cfg, sc: StepConfig):
    """-> ``step(state, const, batch) -> (state, metrics)`` (not jitted; see parallel).

    Non-finite guard: when the loss, the gradient norm or any updated parameter is
    NaN/inf, the step keeps the old params and optimizer state (a select inside the
    program, no host round trip) and reports ``metrics['finite'] = 0``; the step
    counter and the RNG still advance, so the data position and the schedule do too.
    """
    opt = make_optimizer(sc)
    sched = schedule(sc)
    unroll = jax.default_backend() == "cpu" if sc.unroll is None else sc.unroll

    def step(state: TrainState, const, batch):
        def objective(train):
            return loss_fn(merge(train, const), cfg, batch, sc.iters, sc.stop_disp_grad, sc.max_disp, unroll)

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
                   "terms": aux["terms"]}
        rng = jax.random.key_data(jax.random.split(jax.random.wrap_key_data(state.rng))[0])
        return TrainState(state.step + 1, params, opt_state, rng), metrics

    return step
