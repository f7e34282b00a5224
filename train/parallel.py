"""Data parallelism with ``jax.jit`` over a one-axis device mesh.

The mesh has a single axis ``'data'`` over every device of every host. The batch
is split along its first axis over ``'data'``; parameters and optimizer state are
replicated, or with ``fsdp_min_size`` the large leaves are split over ``'data'``
too (XLA inserts the gathers). Each host builds only its own slice of the global
batch and hands it over with ``jax.make_array_from_process_local_data``.
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import AxisType, NamedSharding, PartitionSpec as P

__all__ = ["maybe_initialize", "make_mesh", "batch_sharding", "replicated", "tree_shardings", "put",
           "shard_batch", "compile_step"]

BATCH_KEYS = ("left", "right", "disp", "valid")


def maybe_initialize(force=False):
    """``jax.distributed.initialize()`` when asked to or when a coordinator is set in
    the environment (``JAX_COORDINATOR_ADDRESS``, or a cluster jax detects itself
    such as SLURM / Cloud TPU with ``JAX_DISTRIBUTED=1``). Returns True if called."""
    if force or os.environ.get("JAX_COORDINATOR_ADDRESS") or os.environ.get("JAX_DISTRIBUTED") == "1":
        jax.distributed.initialize()
        return True
    return False


def make_mesh(num_devices=None):
    """Mesh of shape [n] with the axis 'data' (classic Auto sharding propagation)."""
    n = jax.device_count() if num_devices is None else int(num_devices)
    return jax.make_mesh((n,), ("data",), axis_types=(AxisType.Auto,), devices=jax.devices()[:n])


def batch_sharding(mesh):
    """Leading (batch) axis split over 'data'."""
    return NamedSharding(mesh, P("data"))


def replicated(mesh):
    return NamedSharding(mesh, P())


def _leaf_spec(x, n, fsdp_min_size):
    shape = np.shape(x)
    if fsdp_min_size is None or n == 1 or int(np.prod(shape, dtype=np.int64)) < fsdp_min_size:
        return P()
    # split the largest axis that divides evenly (kernels: usually the output channels)
    for ax in sorted(range(len(shape)), key=lambda a: -shape[a]):
        if shape[ax] % n == 0:
            return P(*([None] * ax + ["data"]))
    return P()


def tree_shardings(tree, mesh, fsdp_min_size=None):
    """NamedSharding per leaf: replicated, or FSDP-split if at least ``fsdp_min_size`` elements."""
    n = mesh.shape["data"]
    return jax.tree_util.tree_map(lambda x: NamedSharding(mesh, _leaf_spec(x, n, fsdp_min_size)), tree)


def put(tree, shardings):
    """Host values (identical on every host) -> global arrays with the given shardings."""

    def one(x, s):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, s, lambda idx: x[idx])

    return jax.tree_util.tree_map(one, tree, shardings)


def shard_batch(local, mesh):
    """This host's batch slice {key: [b, ...]} -> global arrays [b * hosts, ...] on 'data'."""
    s = batch_sharding(mesh)
    out = {}
    for k in BATCH_KEYS:
        x = np.asarray(local[k], np.float32)
        shape = (x.shape[0] * jax.process_count(),) + x.shape[1:]
        out[k] = jax.make_array_from_process_local_data(s, x, shape)
    return out


def compile_step(step_fn, mesh, state, const, fsdp_min_size=None):
    """jit ``step_fn(state, const, batch) -> (state, metrics)`` with explicit shardings.

    Returns (jitted step, state shardings, const shardings). The state is donated.
    """
    state_sh = tree_shardings(state, mesh, fsdp_min_size)
    const_sh = tree_shardings(const, mesh, fsdp_min_size)
    batch_sh = {k: batch_sharding(mesh) for k in BATCH_KEYS}
    fn = jax.jit(step_fn, in_shardings=(state_sh, const_sh, batch_sh),
                 out_shardings=(state_sh, replicated(mesh)), donate_argnums=(0,))
    return fn, state_sh, const_sh
