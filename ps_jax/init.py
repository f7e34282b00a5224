"""Fresh parameters drawn on the host, with no init program to compile.

Flax's `Module.init` draws every tensor with its own RNG call. Jitted, XLA:CPU
compiles a few kernels per call (about 150 s for the tiny preset's 486 tensors);
eager, it runs the whole forward op by op (over 2 minutes). Here the layers'
initializers are `Init` records: `host_init` traces the Flax init once under
`jax.eval_shape` (shapes only, nothing computed), learns which record made each
leaf, and samples the values in numpy (well under a second for the tiny preset).

Each leaf has its own stream, seeded by (seed words, crc32 of its path), so a value
does not depend on the other leaves; the distributions are the ones the layers
declare (PyTorch's defaults, DINOv2's tokens).
"""
from __future__ import annotations

import contextvars
import dataclasses
import math
import zlib
from typing import Any, Callable, Dict, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import errors as flax_errors

_RECORDING: contextvars.ContextVar = contextvars.ContextVar("ps_jax_init_recording", default=None)
_TRUNC_STD = 0.87962566103423978  # std of N(0, 1) truncated to [-2, 2] (as jax's truncated_normal)


@dataclasses.dataclass(frozen=True)
class Init:
    """A parameter initializer Flax can call and the host can sample.

    kind: "uniform" (U(-scale, scale)), "normal" (N(0, scale^2)), "truncated_normal"
    (std `scale`, cut at 2 std, as jax's initializer) or "constant" (every element
    `scale`).
    """

    kind: str
    scale: float

    def __call__(self, key, shape, dtype=jnp.float32):
        rec = _RECORDING.get()
        if rec is not None:  # under host_init's trace: the value is drawn later on the host
            out = jnp.zeros(shape, dtype)
            rec[id(out)] = (out, self)
            return out
        if self.kind == "constant":
            return jnp.full(shape, self.scale, dtype)
        if self.kind == "uniform":
            return jax.random.uniform(key, shape, dtype, -self.scale, self.scale)
        if self.kind == "normal":
            return self.scale * jax.random.normal(key, shape, dtype)
        if self.kind == "truncated_normal":
            return self.scale / _TRUNC_STD * jax.random.truncated_normal(key, -2.0, 2.0, shape, dtype)
        raise ValueError(f"unknown initializer kind {self.kind!r}")

    def sample(self, rng: np.random.Generator, shape: Sequence[int]) -> np.ndarray:
        """A float32 numpy array of `shape` from this distribution."""
        shape = tuple(shape)
        if self.kind == "constant":
            return np.full(shape, self.scale, np.float32)
        if self.kind == "uniform":
            return ((2 * rng.random(shape, dtype=np.float32) - 1) * np.float32(self.scale)).astype(np.float32)
        if self.kind == "normal":
            return rng.standard_normal(shape, dtype=np.float32) * np.float32(self.scale)
        if self.kind == "truncated_normal":
            x = rng.standard_normal(shape, dtype=np.float32)
            out = np.abs(x) > 2
            while out.any():  # redraw what falls outside [-2, 2]: 4.6 % per round
                x[out] = rng.standard_normal(int(out.sum()), dtype=np.float32)
                out = np.abs(x) > 2
            return x * np.float32(self.scale / _TRUNC_STD)
        raise ValueError(f"unknown initializer kind {self.kind!r}")


zeros = Init("constant", 0.0)
ones = Init("constant", 1.0)


def normal(std: float) -> Init:
    return Init("normal", float(std))


def truncated_normal(std: float) -> Init:
    return Init("truncated_normal", float(std))


def torch_uniform(fan_in: int) -> Init:
    """PyTorch's default Conv/Linear init: U(-1/sqrt(fan_in), 1/sqrt(fan_in))."""
    return Init("uniform", 1.0 / math.sqrt(max(int(fan_in), 1)))


def seed_words(key) -> list:
    """An int seed or a concrete jax PRNG key -> the words seeding every leaf's stream
    (a seed s and `jax.random.PRNGKey(s)` give the same words)."""
    if isinstance(key, (int, np.integer)):
        key = jax.random.PRNGKey(int(key))
    if isinstance(key, jax.core.Tracer):
        raise TypeError("fresh parameters are drawn on the host: call init_params outside jax.jit / "
                        "jax.grad (it compiles nothing, so jitting it gains nothing)")
    dtype = getattr(key, "dtype", None)
    if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return [int(w) for w in np.asarray(key, np.uint32).ravel()]


def path_name(path) -> str:
    """A jax key path -> 'a/b/kernel'."""
    return "/".join(str(getattr(k, "key", getattr(k, "idx", getattr(k, "name", k)))) for k in path)


def trace_init(flax_init: Callable[[Any], Any]):
    """`flax_init(rng) -> params tree` traced once under `jax.eval_shape` (nothing
    computed) -> (tree of ShapeDtypeStructs, {leaf path: its `Init`}).

    A leaf made by any other initializer is a TypeError naming it, not a silent zero.
    """
    specs = {}

    def traced(rng):
        token = _RECORDING.set({})
        try:
            tree = flax_init(rng)
            rec = _RECORDING.get()
        finally:
            _RECORDING.reset(token)
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
            name, made = path_name(path), rec.get(id(leaf))
            if made is None or made[0] is not leaf:
                raise TypeError(f"parameter {name} was not made by a ps_jax.init initializer")
            specs[name] = made[1]
        return tree

    return jax.eval_shape(traced, jax.random.PRNGKey(0)), specs


def draw(shapes, specs: Dict[str, Init], key) -> Any:
    """Sample every leaf of `shapes` from its `Init` in numpy -> the tree of jax arrays.
    `key`: an int seed or a concrete PRNG key."""
    words = seed_words(key)

    def one(path, s):
        name = path_name(path)
        rng = np.random.default_rng(words + [zlib.crc32(name.encode())])
        return jax.device_put(specs[name].sample(rng, s.shape).astype(s.dtype))

    return jax.tree_util.tree_map_with_path(one, shapes)


def host_init(flax_init: Callable[[Any], Any], key) -> Any:
    """`flax_init(rng) -> params tree` evaluated with values sampled in numpy: the
    same tree with float32 jax arrays (`trace_init`, then `draw`)."""
    seed_words(key)  # a traced key fails before the trace
    return draw(*trace_init(flax_init), key)


def param(module, name: str, init: Init, shape: Sequence[int]):
    """`module.param(name, init, shape)` without Flax's shape probe on every apply.

    When the parameter exists, Flax checks its shape by tracing the initializer under
    `jax.eval_shape`: one jit trace per parameter each time the model is traced (about
    460 for the tiny preset, most of the seconds a trace took). The shape is declared
    here, so the check is a comparison, raising Flax's own error.
    """
    shape = tuple(int(s) for s in shape)
    if module.has_variable("params", name):
        value = module.get_variable("params", name)
        if tuple(np.shape(value)) != shape:
            raise flax_errors.ScopeParamShapeError(name, module.scope.path_text, np.shape(value), shape)
        return value
    return module.param(name, init, shape)
