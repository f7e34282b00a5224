"""The smooth piece of a piecewise-smooth JAX function, for finite-difference checks.

The model's loss is piecewise smooth: ReLU / leaky-ReLU sides, the floor of every
linear-interpolation coordinate (the lookup, the warps), the sort order of each median,
the sign of |norm_depth - norm_disp|. Autodiff gives the derivative of the smooth piece
that holds at the evaluation point; a central difference whose interval [x - eps,
x + eps] contains a switch of one of those decisions measures something else (for one
switch at t0 in (0, eps): half the slope jump times (1 - t0/eps)).

`smooth_piece(fun)(base, args)` evaluates `fun`'s jaxpr at `args` with every
discrete decision taken from the evaluation at `base`: comparisons, floor/ceil/round/
sign, float-to-integer casts, which operand max/min/abs pass on, the element
reduce_max picks (for integers, the value itself) and the permutation of every sort.
Elsewhere it is `fun` itself (stop_gradient passes values on), so it equals `fun`
wherever no decision switches and its finite differences are those of the piece
autodiff differentiates.
"""
from __future__ import annotations

import jax
import jax.extend as jex
import jax.numpy as jnp

_DECISIONS = {"ge", "gt", "le", "lt", "eq", "ne", "floor", "ceil", "round", "sign",
              "argmax", "argmin", "is_finite"}
_CALLS = {"jit", "pjit", "closed_call", "core_call", "remat", "checkpoint",
          "custom_jvp_call", "custom_vjp_call"}


def _read(env, v):
    return v.val if isinstance(v, jex.core.Literal) else env[v]


def _eval(closed, args_base, args_new):
    """Evaluate a ClosedJaxpr twice in lockstep: at the base arguments, and at the new
    ones with the base evaluation's decisions. -> (base outputs, new outputs)."""
    jaxpr = closed.jaxpr
    env_b, env_n = {}, {}
    for v, c in zip(jaxpr.constvars, closed.consts):
        env_b[v] = env_n[v] = c
    for v, a, b in zip(jaxpr.invars, args_base, args_new):
        env_b[v], env_n[v] = a, b
    for eqn in jaxpr.eqns:
        out_b, out_n = _apply(eqn, [_read(env_b, v) for v in eqn.invars],
                              [_read(env_n, v) for v in eqn.invars])
        if not eqn.primitive.multiple_results:
            out_b, out_n = [out_b], [out_n]
        for v, x, y in zip(eqn.outvars, out_b, out_n):
            env_b[v], env_n[v] = x, y
    return [_read(env_b, v) for v in jaxpr.outvars], [_read(env_n, v) for v in jaxpr.outvars]


def _apply(eqn, xb, xn):
    name, prm = eqn.primitive.name, eqn.params

    def bind(args):
        return eqn.primitive.bind(*args, **prm)

    if name in _CALLS:
        inner = next(prm[k] for k in ("jaxpr", "call_jaxpr", "fun_jaxpr") if k in prm)
        return _eval(inner, xb, xn)
    if name == "scan":
        return _scan(eqn, xb, xn)
    if name in ("while", "cond"):
        raise NotImplementedError(f"smooth_piece: {name}")
    if name in _DECISIONS or (name == "convert_element_type"
                              and not jnp.issubdtype(prm["new_dtype"], jnp.inexact)):
        out = bind(xb)
        return out, out
    if name in ("max", "min"):
        out = bind(xb)
        first = (xb[0] >= xb[1]) if name == "max" else (xb[0] <= xb[1])
        return out, jnp.where(first, xn[0], xn[1]).astype(out.dtype)
    if name == "abs":
        return bind(xb), jnp.where(xb[0] >= 0, xn[0], -xn[0])
    if name in ("reduce_max", "reduce_min"):
        out = bind(xb)
        if not jnp.issubdtype(out.dtype, jnp.inexact):  # an integer extreme is a decision
            return out, out
        axes = prm["axes"]
        hit = xb[0] == jnp.expand_dims(out, axes)
        return out, jnp.sum(jnp.where(hit, xn[0], 0), axes) / jnp.sum(hit, axes)
    if name == "sort":
        dim = prm["dimension"]
        iota = jax.lax.broadcasted_iota(jnp.int32, xb[0].shape, dim)
        res = jax.lax.sort(tuple(xb) + (iota,), dimension=dim, is_stable=True,
                           num_keys=prm["num_keys"])
        return list(res[:-1]), [jnp.take_along_axis(x, res[-1], axis=dim) for x in xn]
    return bind(xb), bind(xn)


def _scan(eqn, xb, xn):
    prm = eqn.params
    nc, nk, length = prm["num_consts"], prm["num_carry"], prm["length"]
    cb, cn = list(xb[:nc]), list(xn[:nc])
    kb, kn = list(xb[nc:nc + nk]), list(xn[nc:nc + nk])
    sb, sn = xb[nc + nk:], xn[nc + nk:]
    ys_b, ys_n = [], []
    steps = range(length - 1, -1, -1) if prm["reverse"] else range(length)
    for i in steps:
        ob, on = _eval(prm["jaxpr"], cb + kb + [s[i] for s in sb], cn + kn + [s[i] for s in sn])
        kb, kn = ob[:nk], on[:nk]
        ys_b.append(ob[nk:])
        ys_n.append(on[nk:])
    if prm["reverse"]:
        ys_b, ys_n = ys_b[::-1], ys_n[::-1]
    ny = len(eqn.outvars) - nk
    return (kb + [jnp.stack([y[j] for y in ys_b]) for j in range(ny)],
            kn + [jnp.stack([y[j] for y in ys_n]) for j in range(ny)])


def smooth_piece(fun):
    """`fun` (positional pytree args -> pytree) -> `piece(base, args)`: `fun(*args)`
    with every decision taken at `fun(*base)` (base, args: tuples of the same
    structure). Jit it with base as an argument (a base closed over as a constant
    would be folded by the compiler)."""

    def piece(base, args):
        flat_base, tree = jax.tree_util.tree_flatten(tuple(base))
        flat, t = jax.tree_util.tree_flatten(tuple(args))
        if t != tree:
            raise ValueError("smooth_piece: args do not match the base's structure")
        closed = jax.make_jaxpr(fun)(*base)
        out_tree = jax.tree_util.tree_structure(jax.eval_shape(fun, *base))
        return jax.tree_util.tree_unflatten(out_tree, _eval(closed, flat_base, flat)[1])

    return piece
